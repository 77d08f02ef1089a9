"""SIGReg anchors (the sliced Epps-Pulley statistic of LeJEPA) and its 2-process equivalence."""

from __future__ import annotations

import torch
from safetensors.torch import load_file, save_file

from lerobot_kepler.losses.sigreg import GAUSSIAN_EXPECTATION, SlicedEppsPulley

from .. import tolerances as tol


def _gaussian(n, d, seed):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed))


def test_exact_gaussian_samples_give_the_bias_anchor():
    sigreg = SlicedEppsPulley(num_slices=256)
    values = torch.stack([sigreg(_gaussian(512, 64, seed), step=seed) for seed in range(8)])
    assert abs(values.mean().item() - GAUSSIAN_EXPECTATION) < 0.15, values


def test_collapsed_inputs_give_far_more_and_grow_with_n():
    sigreg = SlicedEppsPulley(num_slices=256)
    small = sigreg(0.01 * _gaussian(256, 64, 0), step=0).item()
    large = sigreg(0.01 * _gaussian(512, 64, 1), step=0).item()
    assert large > 100 * GAUSSIAN_EXPECTATION
    assert 1.8 < large / small < 2.2  # linear in N


def test_wrong_scale_and_shift_are_penalised_and_valid_rows_select():
    sigreg = SlicedEppsPulley(num_slices=128)
    x = _gaussian(512, 32, 3)
    assert sigreg(3.0 * x, step=0) > 10 * sigreg(x, step=0)
    assert sigreg(x + 2.0, step=0) > 10 * sigreg(x, step=0)
    junk = torch.cat([x, torch.full((64, 32), 50.0)])
    keep = torch.arange(576) < 512
    assert torch.equal(sigreg(junk, step=0, valid=keep), sigreg(x, step=0))  # the same rows, the same computation


def test_slices_are_redrawn_per_step_and_reproducible():
    sigreg = SlicedEppsPulley(num_slices=16)
    x = torch.randn(128, 8) * torch.linspace(0.5, 2, 8)
    assert sigreg(x, step=1) == sigreg(x, step=1)
    assert sigreg(x, step=1) != sigreg(x, step=2)


_RANK_CODE = """
import torch, torch.distributed as dist
from safetensors.torch import load_file, save_file
from lerobot_kepler.losses.sigreg import SlicedEppsPulley
dist.init_process_group("gloo")
rank, world = dist.get_rank(), dist.get_world_size()
data = load_file(OUT + "/input.safetensors")
shard = data["x"].chunk(world)[rank].clone().requires_grad_(True)
value = SlicedEppsPulley(num_slices=64)(shard, step=7, valid=data["valid"].chunk(world)[rank])
value.backward()
save_file({"value": value.detach().reshape(1), "grad": shard.grad}, OUT + f"/rank{rank}.safetensors")
dist.destroy_process_group()
"""


def test_two_gloo_processes_equal_one_process_on_the_concatenated_batch(run_two_ranks, tmp_path):
    x = torch.randn(96, 16) * 0.5 + 0.3
    valid = torch.rand(96, generator=torch.Generator().manual_seed(0)) > 0.3  # uneven counts per rank
    (tmp_path / "ranks").mkdir()
    save_file({"x": x, "valid": valid}, str(tmp_path / "ranks" / "input.safetensors"))
    out = run_two_ranks(_RANK_CODE)

    whole = x.clone().requires_grad_(True)
    sigreg = SlicedEppsPulley(num_slices=64)
    expected = sigreg(whole, step=7, valid=valid)
    expected.backward()
    ranks = [load_file(str(out / f"rank{r}.safetensors")) for r in range(2)]
    # Only the [S, T] sums over the n valid rows of cos and sin (each <= 1) are regrouped across ranks: by at most
    # `reordered(n, n)`, plus what each row's terms may move by with other batch sizes (a projection on D coordinates
    # summed in another order, times t; cos and sin by other kernels). The statistic n sum_t w_t ((c / n - phi)^2 +
    # (s / n)^2), with |c / n - phi| <= 2 and |s / n| <= 1, moves by 6 sum_t w_t that; a row's gradient takes those
    # sums / n through terms of at most (2 + 1) 2 w_t t, and sums S T of them.
    n, w, t = int(valid.sum()), sigreg.weights, sigreg.t
    size = n * (1 + t.max().item() * x.norm(dim=1).max().item())
    sums = tol.reordered(n + x.shape[1], size, torch.float32) + tol.elementary(n, torch.float32, calls=2)
    value_bound = 6 * w.sum().item() * sums
    for result in ranks:
        torch.testing.assert_close(result["value"], expected.detach().reshape(1), rtol=0, atol=value_bound)
    # DDP averages gradients over ranks; each rank's gradient is the global one times the world size
    ranks_grad = torch.cat([r["grad"] for r in ranks]) / 2
    row = (6 * w * t).sum().item()
    bound = row * sums / n + tol.reordered(sigreg.num_slices * len(t), row, torch.float32)
    torch.testing.assert_close(ranks_grad, whole.grad, rtol=0, atol=bound)
