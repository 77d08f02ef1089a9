"""Multi-crop views: LeJEPA's counts and sizes, and randomness that depends on (seed, epoch, frame) only."""

from __future__ import annotations

import torch

from lerobot_kepler.pretraining.crops import MultiCrop, frame_seeds


def _frames(n=4):
    return torch.randint(0, 256, (n, 3, 32, 32), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))


def _crops():
    return MultiCrop(32, 16, num_global=2, num_local=3, global_scale=(0.3, 1.0), local_scale=(0.05, 0.3))


def test_views_have_the_configured_counts_and_sizes():
    global_views, local_views = _crops()(_frames(), [1, 2, 3, 4])
    assert global_views.shape == (2, 4, 3, 32, 32) and local_views.shape == (3, 4, 3, 16, 16)
    assert global_views.dtype == torch.float32
    assert not torch.equal(global_views[0], global_views[1])  # two different crops of each frame


def test_a_frame_gets_the_same_views_whatever_batch_holds_it():
    frames, seeds = _frames(), frame_seeds(0, epoch=1, num_frames=4)
    together, _ = _crops()(frames, seeds)
    alone, _ = _crops()(frames[2:3], seeds[2:3])  # e.g. on another rank, or after a resume
    assert torch.equal(together[:, 2], alone[:, 0])


def test_seeds_change_with_epoch_and_seed_and_leave_global_rng_alone():
    assert (frame_seeds(0, 0, 8) != frame_seeds(0, 1, 8)).all() and (frame_seeds(0, 0, 8) != frame_seeds(1, 0, 8)).all()
    torch.manual_seed(5)
    expected = torch.rand(1)
    torch.manual_seed(5)
    _crops()(_frames(), [1, 2, 3, 4])
    assert torch.equal(torch.rand(1), expected)
