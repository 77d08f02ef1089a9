"""kepler-encode-dataset --tokens / --patch-grid K: the token export as dataset columns that LeRobot reads,
whose pool is the z_v column, and which the `kepler_latent` step gives live for the same frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from lerobot_kepler.encode_dataset import store
from lerobot_kepler.encode_dataset.cli import main
from lerobot_kepler.encode_dataset.write import ENCODING_FILE
from lerobot_kepler.latent_step import KeplerLatentProcessorStep
from lerobot_kepler.spec import features as kf

from .. import tolerances as tol
from .conftest import FRANKA_CAMERA, PATCH_GRID, SHARD

ENV = "observation.environment_state"


def _column(root: Path, key: str) -> torch.Tensor:
    """A column of every data file, [N, *shape] float32 (LeRobot stores an [M, d] feature as nested lists)."""
    table = pa.concat_tables([pq.read_table(p, columns=[key]) for p in sorted((root / "data").glob("*/*.parquet"))])
    rows = table.column(key).to_pylist()
    return torch.tensor(np.asarray(rows, dtype=np.float32))


def test_token_columns_are_declared_and_read_back_by_lerobot(cfg1_tokens, encoder, open_dataset):
    out = open_dataset(cfg1_tokens)
    cfg = encoder.config
    expected = kf.token_features(tokens=(cfg.num_queries, cfg.dim), patch_grid=(PATCH_GRID, cfg.vision_dim))
    assert set(expected) == {kf.KEPLER_TOKENS, kf.KEPLER_PATCH_GRID}
    for name, spec in expected.items():
        read = out.meta.features[name]
        assert (read["dtype"], tuple(read["shape"]), read["names"]) == (spec["dtype"], spec["shape"], spec["names"]), name
        assert out[3][name].shape == spec["shape"] and out[3][name].dtype == torch.float32  # the reader serves it
        torch.testing.assert_close(out[3][name], _column(cfg1_tokens, name)[3], rtol=0, atol=0)
        # stats per channel over every row and token, as LeRobot's writer gives a 2-D feature: the normaliser
        # broadcasts them over the M tokens (k*k cells)
        column = _column(cfg1_tokens, name).flatten(0, 1)
        np.testing.assert_allclose(out.meta.stats[name]["mean"], column.mean(0).numpy(), rtol=0,
                                   atol=tol.reordered(len(column), column.abs().max().item(), np.float32))
    assert tuple(out.meta.features[ENV]["shape"]) == (cfg.dim,)  # the latent column is still written
    assert out.meta.video_keys == [] and not (cfg1_tokens / "videos").exists()  # --drop-cameras
    record = json.loads((cfg1_tokens / ENCODING_FILE).read_text())
    assert (record["tokens"], record["patch_grid"]) == (True, PATCH_GRID)


def test_pooling_the_token_column_over_m_is_the_z_v_column(cfg1_tokens, cfg1_encoded):
    """eq. (7): z_v is the mean of the M tokens. Both runs encode the same 32-row batches with the same kernels,
    so the pool of one run's tokens is the other run's z_v (written without --tokens) bit for bit."""
    tokens = _column(cfg1_tokens, kf.KEPLER_TOKENS)
    assert torch.equal(tokens.mean(1), _column(cfg1_encoded, ENV))
    assert torch.equal(tokens.mean(1), _column(cfg1_tokens, ENV))
    assert (tokens.std(1) > 0).all()  # M distinct queries, not one vector repeated


def test_the_live_step_gives_the_dataset_token_columns(converted_root, cfg1_tokens, encoder_dir, open_dataset):
    """The deployment path: `kepler_latent` with tokens_key and patch_grid on the reader's decoded frame gives
    what the policy trained on (one frame against batches of 32: kernels sum in other orders)."""
    source = open_dataset(converted_root / SHARD)
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir), output_key=ENV, tokens_key=kf.KEPLER_TOKENS,
                                     patch_grid=PATCH_GRID)
    columns = {key: _column(cfg1_tokens, key) for key in (ENV, kf.KEPLER_TOKENS, kf.KEPLER_PATCH_GRID)}
    fused = tol.encoder_outputs(columns[kf.KEPLER_TOKENS].abs().max(), step.encoder)
    for row in (0, len(source) // 2, len(source) - 1):
        observation = {k: v for k, v in source[row].items() if k.startswith("observation.")}
        with torch.no_grad():  # the patch grid averages backbone tokens: within their bound, at their scale
            patches = step.encoder.backbone(observation[kf.IMAGE][None]).abs().max()
        out = step.observation(observation)
        torch.testing.assert_close(out[kf.KEPLER_TOKENS], columns[kf.KEPLER_TOKENS][row], rtol=0, atol=fused)
        torch.testing.assert_close(out[ENV], columns[ENV][row], rtol=0, atol=fused)
        torch.testing.assert_close(out[kf.KEPLER_PATCH_GRID], columns[kf.KEPLER_PATCH_GRID][row], rtol=0,
                                   atol=tol.backbone_outputs(patches, step.encoder.backbone))


def test_tokens_beside_z_state_decode_the_camera(franka_root, encoder, encode, open_dataset, encoder_dir, tmp_path):
    """z_state reads no frame, but the tokens are of the vision-only pass: --tokens picks the camera."""
    out = tmp_path / "franka_state_tokens"
    encode("--dataset", franka_root, "--encoder", encoder_dir, "--out", out, "--latent", "z_state", "--tokens",
           "--camera", FRANKA_CAMERA, "--as", "observation.kepler_z")
    source = open_dataset(franka_root)
    frames = torch.stack([source[i][FRANKA_CAMERA] for i in range(len(source))])
    with torch.no_grad():
        expected = encoder.encode_tokens(frames)
    tokens = _column(out, kf.KEPLER_TOKENS)
    torch.testing.assert_close(tokens, expected, rtol=0, atol=tol.encoder_outputs(expected.abs().max(), encoder))
    assert not torch.allclose(tokens.mean(1), _column(out, "observation.kepler_z"), rtol=0,
                              atol=tol.encoder_outputs(expected.abs().max(), encoder))  # the latent is z_state's
    assert json.loads((out / ENCODING_FILE).read_text())["camera"] == FRANKA_CAMERA


def _error(capsys, argv) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_an_existing_token_column_is_replaced_only_with_overwrite(franka_root, encoder_dir, encode, tmp_path, capsys):
    first = tmp_path / "first"
    encode("--dataset", franka_root, "--encoder", encoder_dir, "--out", first, "--camera", FRANKA_CAMERA, "--tokens")
    capsys.readouterr()  # its progress bars
    argv = ["--dataset", first, "--encoder", encoder_dir, "--camera", FRANKA_CAMERA, "--out", tmp_path / "again"]
    assert "--tokens writes" in _error(capsys, argv + ["--tokens", "--as", kf.KEPLER_TOKENS])
    argv += ["--as", "observation.z_v", "--tokens"]
    assert f"--tokens: {first} already has {kf.KEPLER_TOKENS}; pass --overwrite" in _error(capsys, argv)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first"]  # refused before any work
    encode(*argv, "--overwrite")
    info = json.loads((tmp_path / "again" / "meta" / "info.json").read_text())
    assert kf.KEPLER_TOKENS in info["features"] and ENV in info["features"]  # replaced; the first latent kept
    torch.testing.assert_close(_column(tmp_path / "again", kf.KEPLER_TOKENS), _column(first, kf.KEPLER_TOKENS), rtol=0, atol=0)


# The first run stops (Ctrl-C) right after its 2nd part of 4-row batches is on disk.
STOP_AFTER_PARTS = 2


def test_an_interrupted_token_run_resumes_and_refuses_other_token_options(converted_root, cfg1_tokens, encoder,
                                                                           encoder_dir, open_dataset, monkeypatch,
                                                                           tmp_path, capsys):
    out = tmp_path / "resumed"
    args = ["--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", out, "--batch-size", 4,
            "--tokens", "--patch-grid", PATCH_GRID, "--drop-cameras"]
    write = store.LatentStore.write

    def write_then_stop(self, *a, **kw):
        write(self, *a, **kw)
        if self._parts == STOP_AFTER_PARTS:
            raise KeyboardInterrupt

    monkeypatch.setattr(store.LatentStore, "write", write_then_stop)
    assert main([str(a) for a in args]) == 130 and not out.exists()
    monkeypatch.setattr(store.LatentStore, "write", write)
    assert main([str(a) for a in args[:-4] + ["--drop-cameras"]]) == 2  # the kept parts hold tokens: not mixed in
    assert "tokens" in capsys.readouterr().err
    assert main([str(a) for a in args]) == 0
    assert f"resuming: {STOP_AFTER_PARTS * 4} of" in capsys.readouterr().err
    source = open_dataset(converted_root / SHARD)
    with torch.no_grad():  # the scale of the backbone tokens the patch grid averages
        patches = encoder.backbone(torch.stack([source[i][kf.IMAGE] for i in range(len(source))])).abs().max()
    for key in (ENV, kf.KEPLER_TOKENS, kf.KEPLER_PATCH_GRID):
        reference = _column(cfg1_tokens, key)  # batches of 32 against these batches of 4
        bound = (tol.backbone_outputs(patches, encoder.backbone) if key == kf.KEPLER_PATCH_GRID
                 else tol.encoder_outputs(reference.abs().max(), encoder))
        torch.testing.assert_close(_column(out, key), reference, rtol=0, atol=bound)
