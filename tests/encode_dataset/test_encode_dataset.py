"""kepler-encode-dataset on a converted RH20T shard and on a plain LeRobot dataset: what it writes, what it keeps."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from lerobot_kepler.spec import features as kf
from lerobot_kepler.encode_dataset.write import ENCODING_FILE
from lerobot_kepler.spec.packet import motor_grid
from lerobot_kepler.latent_step import KeplerLatentProcessorStep
from lerobot_kepler.spec.robots import get_robot

from .. import tolerances as tol

ENV = "observation.environment_state"
SHARD = "rh20t_cfg1"
FRANKA_CAMERA = "observation.images.wrist"


def _table(root: Path) -> pa.Table:
    return pa.concat_tables([pq.read_table(p) for p in sorted((root / "data").glob("*/*.parquet"))])


def _column(root: Path, key: str) -> torch.Tensor:
    return torch.from_numpy(np.stack(_table(root).column(key).to_numpy(zero_copy_only=False)).astype(np.float32))


def _frames(dataset, camera: str) -> torch.Tensor:
    """Every row's frame as LeRobot's reader decodes it: [N, 3, H, W] float in [0, 1]."""
    return torch.stack([dataset[i][camera] for i in range(len(dataset))])


def _files(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def _assert_rest_unchanged(source: Path, out: Path, dropped: tuple[str, ...] = ()):
    """Every source column equal value for value (same Arrow type), every other file byte for byte."""
    before, after = _table(source), _table(out)
    assert after.num_rows == before.num_rows
    for name in before.column_names:
        assert after.column(name).equals(before.column(name)), name
    src_files, out_files = _files(source), _files(out)
    kept = {k for k in src_files if not k.startswith(("data/", "meta/info.json", "meta/stats.json"))}
    kept = {k for k in kept if not any(k.startswith(f"videos/{cam}/") for cam in dropped)}
    assert {k: out_files.get(k) for k in kept} == {k: src_files[k] for k in kept}  # videos copied, not re-encoded
    src_info, out_info = (json.loads((r / "meta" / "info.json").read_text()) for r in (source, out))
    assert {k: v for k, v in out_info["features"].items() if k != ENV} == {k: v for k, v in src_info["features"].items() if k not in dropped}
    src_stats, out_stats = (json.loads((r / "meta" / "stats.json").read_text()) for r in (source, out))
    assert {k: v for k, v in out_stats.items() if k != ENV} == {k: v for k, v in src_stats.items() if k not in dropped}


def _assert_stats_describe(out: Path, column: torch.Tensor):
    """Means of N float32 values summed in other orders; the std's variance is a mean of N squared
    deviations, whose error (relative to max|x|^2) the square root divides by 2 std."""
    stats = json.loads((out / "meta" / "stats.json").read_text())[ENV]
    n, scale, std = len(column), column.abs().max().item(), column.std(0, unbiased=False).numpy()
    np.testing.assert_allclose(stats["mean"], column.mean(0).numpy(), rtol=0, atol=tol.reordered(n, scale, np.float32))
    np.testing.assert_allclose(stats["std"], std, rtol=0, atol=tol.reordered(2 * n + 1, scale * scale / std.min(), np.float32))
    np.testing.assert_array_equal(stats["min"], column.min(0).values.numpy())


def test_converted_shard_gains_z_v_beside_everything_it_had(converted_root, cfg1_encoded, encoder, encoder_dir, open_dataset):
    source, out = open_dataset(converted_root / SHARD), open_dataset(cfg1_encoded)
    assert (len(out), out.meta.total_episodes, out.meta.total_tasks) == (len(source), source.meta.total_episodes, source.meta.total_tasks)
    assert out.features[ENV]["dtype"] == "float32" and tuple(out.features[ENV]["shape"]) == (encoder.config.dim,)
    column = _column(cfg1_encoded, ENV)
    with torch.no_grad():
        expected = encoder.encode_images(_frames(source, kf.IMAGE))
    # the reader's frames and the tool's decode agree: the latents differ by the batches only (32 rows a call)
    torch.testing.assert_close(column, expected, rtol=0, atol=tol.encoder_outputs(expected.abs().max(), encoder))
    assert (column.std(0) > 0).all()  # one latent per frame, not a constant
    torch.testing.assert_close(out[5][ENV], column[5])  # LeRobot's reader serves the column
    _assert_rest_unchanged(converted_root / SHARD, cfg1_encoded)
    _assert_stats_describe(cfg1_encoded, column)
    record = json.loads((cfg1_encoded / ENCODING_FILE).read_text())
    assert record["encoder"] == str(encoder_dir) and record["latent"] == "z_v" and record["camera"] == kf.IMAGE
    assert record["weights_sha256"] == hashlib.sha256((encoder_dir / "model.safetensors").read_bytes()).hexdigest()


def test_drop_cameras_leaves_no_video_to_read(converted_root, cfg1_latent_only, cfg1_encoded, open_dataset):
    out = open_dataset(cfg1_latent_only)
    assert out.meta.video_keys == [] and not (cfg1_latent_only / "videos").exists()
    assert kf.IMAGE not in out[0]
    torch.testing.assert_close(_column(cfg1_latent_only, ENV), _column(cfg1_encoded, ENV), atol=0, rtol=0)
    _assert_rest_unchanged(converted_root / SHARD, cfg1_latent_only, dropped=(kf.IMAGE,))


def test_plain_lerobot_dataset_with_a_named_camera(franka_root, encoder, encoder_dir, encode, open_dataset, tmp_path):
    out = tmp_path / "franka_zv"
    encode("--dataset", franka_root, "--encoder", encoder_dir, "--out", out, "--camera", FRANKA_CAMERA)
    column = _column(out, ENV)
    with torch.no_grad():
        expected = encoder.encode_images(_frames(open_dataset(franka_root), FRANKA_CAMERA))
    torch.testing.assert_close(column, expected, rtol=0, atol=tol.encoder_outputs(expected.abs().max(), encoder))
    _assert_rest_unchanged(franka_root, out)
    _assert_stats_describe(out, column)


def test_z_and_z_state_read_the_state_streams_through_the_robot_schema(franka_root, encoder, encoder_dir, encode, open_dataset, tmp_path):
    """franka has joint velocities and no F/T sensor: z sees the frame and the motor grid, z_state the grid only."""
    for latent in ("z", "z_state"):
        encode("--dataset", franka_root, "--encoder", encoder_dir, "--out", tmp_path / latent, "--latent", latent,
               "--camera", FRANKA_CAMERA, "--as", "observation.kepler_z", "--drop-cameras")
    source = open_dataset(franka_root)
    state, velocity = _column(franka_root, kf.STATE), _column(franka_root, kf.JOINT_VELOCITY)
    motor, motor_mask = motor_grid(state, velocity, get_robot("franka"))
    packet = {"rgb": _frames(source, FRANKA_CAMERA), "motor": motor[:, None], "motor_mask": motor_mask}  # no ee stream
    with torch.no_grad():
        z, z_state = encoder.encode(packet), encoder.encode(packet, hide=("v",))
        z_v = encoder.encode_images(packet["rgb"])
    torch.testing.assert_close(_column(tmp_path / "z", "observation.kepler_z"), z, rtol=0,
                               atol=tol.encoder_outputs(z.abs().max(), encoder))
    # z_state sees no frame (its masked tokens get exactly zero attention): the fuser's rounding only
    fuser_rounding = tol.encoder_outputs(z.abs().max(), encoder, images=False)
    torch.testing.assert_close(_column(tmp_path / "z_state", "observation.kepler_z"), z_state, rtol=0, atol=fuser_rounding)
    # the same tokens under other masks: they differ by more than the fuser's rounding could
    assert (z - z_v).abs().max() > fuser_rounding and (z_state - z).abs().max() > fuser_rounding
    assert json.loads((tmp_path / "z_state" / ENCODING_FILE).read_text())["camera"] is None  # z_state decodes no video


def test_run_time_step_gives_the_dataset_column(converted_root, cfg1_encoded, encoder_dir, open_dataset):
    """The deployment path: the kepler_latent step on a raw frame writes the vector the policy trained on."""
    source, column = open_dataset(converted_root / SHARD), _column(cfg1_encoded, ENV)
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir), output_key=ENV)
    for row in (0, len(source) // 2, len(source) - 1):
        observation = {k: v for k, v in source[row].items() if k.startswith("observation.")}
        torch.testing.assert_close(step.observation(observation)[ENV], column[row], rtol=0,  # one frame against batches of 32
                                   atol=tol.encoder_outputs(column.abs().max(), step.encoder))


def test_existing_feature_is_replaced_only_with_overwrite(cfg1_encoded, encode, tmp_path, open_dataset):
    """cfg1_encoded already has observation.environment_state: re-encoding it with another encoder needs --overwrite,
    which also replaces an existing --out."""
    from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
    from lerobot_kepler.encode_dataset.cli import main

    torch.manual_seed(1)
    other = KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64)).eval()
    other_dir = other.save_pretrained(tmp_path / "other_encoder")
    out = tmp_path / "reencoded"
    (out / "stale").mkdir(parents=True)
    assert main(["--dataset", str(cfg1_encoded), "--encoder", str(other_dir), "--out", str(tmp_path / "fresh")]) == 2
    encode("--dataset", cfg1_encoded, "--encoder", other_dir, "--out", out, "--overwrite")
    assert not (out / "stale").exists()
    with torch.no_grad():
        expected = other.encode_images(_frames(open_dataset(cfg1_encoded), kf.IMAGE))
    torch.testing.assert_close(_column(out, ENV), expected, rtol=0, atol=tol.encoder_outputs(expected.abs().max(), other))
    assert _column(out, ENV).shape == _column(cfg1_encoded, ENV).shape
