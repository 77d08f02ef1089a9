"""The converter's streaming encoder writes every fed frame, and each episode's image statistics are
what LeRobot's default path computes from the same frames written as PNGs (`compute_episode_stats`),
also where the default path downsamples (frames of 300 px and more) and subsamples (over 100 frames)."""

from __future__ import annotations

import json

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lerobot_kepler.spec.features import IMAGE

H, W = 16, 304  # W >= 300: the default path downsamples (by 2)
FEATURE = {"dtype": "video", "shape": (H, W, 3), "names": ["height", "width", "channels"]}


def _frames(n: int, seed: int) -> np.ndarray:
    """[n, H, W, 3] uint8: a moving gradient plus noise, so every statistic varies per episode."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0, 200, W)[None, :, None] + np.arange(3)[None, None, :] * 20
    return np.stack([np.clip(ramp + 2 * t + rng.normal(0, 8, (H, W, 3)), 0, 255).astype(np.uint8) for t in range(n)])


def test_streamed_stats_are_the_default_paths(tmp_path):
    from lerobot.datasets.compute_stats import compute_episode_stats
    from lerobot.datasets.image_writer import write_image

    from converters.rh20t.streaming import ConverterDataset
    from converters.rh20t.video import create_kwargs

    episodes = [_frames(30, seed=0), _frames(130, seed=1)]  # 130 > 100: the default path samples 100
    root = tmp_path / "ds"
    dataset = ConverterDataset.create("local/streaming", 10, {IMAGE: FEATURE}, root=root, video_backend="pyav",
                                      **create_kwargs("fast"))
    for frames in episodes:
        dataset.add_episode({IMAGE: f, "task": "t"} for f in frames)
    dataset.finalize()

    (video,) = (root / "videos").rglob("*.mp4")
    with av.open(str(video)) as container:
        assert sum(1 for _ in container.decode(video=0)) == sum(len(f) for f in episodes)
    stored = pa.concat_tables(pq.read_table(p) for p in sorted((root / "meta/episodes").rglob("*.parquet"))).to_pylist()
    for e, frames in enumerate(episodes):
        pngs = []
        for i, frame in enumerate(frames):
            pngs.append(tmp_path / f"png{e}" / f"{i:04d}.png")
            pngs[-1].parent.mkdir(exist_ok=True)
            write_image(frame, pngs[-1])
        want = compute_episode_stats({IMAGE: [str(p) for p in pngs]}, {IMAGE: FEATURE})[IMAGE]
        (row,) = (r for r in stored if r["episode_index"] == e)
        for stat, value in want.items():
            got = np.asarray(row[f"stats/{IMAGE}/{stat}"]).astype(value.dtype)  # stored as float64 lists
            np.testing.assert_array_equal(got, value, err_msg=f"episode {e}: {stat}")
        assert row[f"stats/{IMAGE}/count"] == [min(len(frames), 100)]


def test_episodes_skip_the_noop_embedding_and_write_the_same_rows():
    """Without an image feature LeRobot's `embed_images` returns the table it was given (one `datasets` map
    step per row later), and the rows' fingerprint hash is read by nothing: `lean_episode_rows` skips both
    then, and only then, while writing only, and the episode's arrow table is the same."""
    import datasets
    import datasets.arrow_dataset as hf_dataset
    import lerobot.datasets.dataset_writer as lerobot_writer
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    from converters.rh20t.streaming import lean_episode_rows, needs_embedding

    originals = lerobot_writer.embed_images, hf_dataset.generate_fingerprint
    state = {"dtype": "float32", "shape": (13, 13), "names": None}  # a 2-D feature, as the converter's ee window
    features = {IMAGE: FEATURE, "observation.ee_window": state}
    rows = {"observation.ee_window": np.random.default_rng(0).normal(size=(5, 13, 13)).astype(np.float32)}
    hf = get_hf_features_from_features(features)
    lerobots = originals[0](datasets.Dataset.from_dict(rows, features=hf, split="train")).with_format("arrow")[:]
    assert not needs_embedding(features)
    with lean_episode_rows(needs_embedding(features)):
        episode = datasets.Dataset.from_dict(rows, features=hf, split="train")
        assert lerobot_writer.embed_images(episode) is episode  # the map step is gone
        lean = episode.with_format("arrow")[:]
    assert (lerobot_writer.embed_images, hf_dataset.generate_fingerprint) == originals  # while writing only
    assert lean.equals(lerobots) and lean.schema.equals(lerobots.schema)  # the same rows and types
    # and the same features in the schema's metadata; the embed map's output fingerprint is not written
    written, lerobot_written = (json.loads(t.schema.metadata[b"huggingface"]) for t in (lean, lerobots))
    assert written == {"info": lerobot_written["info"]}
    still = {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]}
    assert needs_embedding({**features, "observation.images.still": still})
    with lean_episode_rows(needs_embedding({**features, "observation.images.still": still})):
        assert (lerobot_writer.embed_images, hf_dataset.generate_fingerprint) == originals  # an image is still embedded


def test_an_episodes_crf_reaches_its_video_only(tmp_path):
    """`add_episode(..., crf=)` encodes that episode at that CRF (x264 writes its settings into the stream),
    the next one at the setting's own."""
    from converters.rh20t.streaming import ConverterDataset
    from converters.rh20t.video import create_kwargs

    root = tmp_path / "ds"
    dataset = ConverterDataset.create("local/crf", 10, {IMAGE: FEATURE}, root=root, video_backend="pyav",
                                      **create_kwargs("fast"))
    own = create_kwargs("fast")["rgb_encoder"].crf
    for crf in (own + 5, None):
        dataset.add_episode(({IMAGE: f, "task": "t"} for f in _frames(6, seed=2)), crf=crf)
    dataset.finalize()
    (video,) = (root / "videos").rglob("*.mp4")
    data = video.read_bytes()
    assert data.count(b" crf=") == 2 and f" crf={own + 5}.0".encode() in data and f" crf={own}.0".encode() in data


def test_episode_videos_join_their_file_once_and_read_back_at_their_timestamps(tmp_path):
    """The episodes' joins are queued and made in one re-mux at `finalize`: before it the file holds the first
    episode only, while LeRobot already reads the queued episodes' bytes as the file's size (so it starts a new
    file where it would have); after it, every episode's frames decode at its own timestamps."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.rh20t.streaming import ConverterDataset
    from converters.rh20t.video import create_kwargs, psnr_db

    root = tmp_path / "ds"
    dataset = ConverterDataset.create("local/joins", 10, {IMAGE: FEATURE}, root=root, video_backend="pyav",
                                      **create_kwargs("fast"))
    episodes = [_frames(n, seed=10 + n) for n in (7, 12, 9)]
    for frames in episodes:
        dataset.add_episode({IMAGE: f, "task": "t"} for f in frames)
    (video,) = (root / "videos").rglob("*.mp4")
    with av.open(str(video)) as container:
        assert container.streams.video[0].frames == len(episodes[0])  # the rest are queued
    queued = dataset._joins.queued[video]
    assert len(queued) == 2 and dataset._joins._size_in_mb(video) * 1024**2 == sum(
        p.stat().st_size for p in (video, *queued))
    dataset.finalize()
    assert not list(root.glob(".queued_*"))
    with av.open(str(video)) as container:
        assert sum(1 for _ in container.decode(video=0)) == sum(map(len, episodes))
    readback = LeRobotDataset("local/joins", root=root, video_backend="pyav")
    got = np.stack([(readback[i][IMAGE].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for i in range(len(readback))])
    assert psnr_db(got, np.concatenate(episodes)) > 30.0  # each frame is its own: a shifted one would be far off
