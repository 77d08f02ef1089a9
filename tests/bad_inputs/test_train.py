"""`kepler-train` / `kepler-cache` with bad input: refused before any work, a finished run never lost."""

from __future__ import annotations

import json
import shutil

import pytest

PROG = "kepler-train"
TRAIN = "lerobot_kepler.training.cli"


def _args(run, data, *extra):
    return ["--dataset", data, "--out", run, "--tiny", "--epochs", 1, "--batch-size", 32, "--no-progress", *extra]


def _dataset_of(run):
    return json.loads((run / "train_config.json").read_text())["datasets"][0]


@pytest.mark.parametrize("flag, value", [("--epochs", 0), ("--batch-size", -4), ("--batch-size", 0), ("--heads", 0),
                                         ("--dim", "64.5"), ("--lr", "-1"), ("--checkpoint-every", 0),
                                         ("--backbone-kwargs", "[1]")])
def test_bad_counts_are_refused_and_the_trained_run_is_untouched(main_of, trained_copy, tmp_path, refused, tree, flag, value):
    run = trained_copy(tmp_path)
    before = tree(run)
    args = _args(run, _dataset_of(run), "--no-resume")
    if flag in args:
        args[args.index(flag) + 1] = value
    else:
        args += [flag, value]
    proc = main_of(TRAIN)(*args)
    refused(proc, PROG, flag)
    assert tree(run) == before


def test_a_retrain_into_a_finished_run_is_refused_without_overwrite(cli, trained_copy, tmp_path, refused, tree):
    run = trained_copy(tmp_path)
    before = tree(run)
    proc = cli(TRAIN, *_args(run, _dataset_of(run), "--no-resume"))
    refused(proc, PROG, run / "pretrained_model", "--overwrite")
    assert tree(run) == before


def test_another_config_into_a_run_with_a_checkpoint_is_refused(main_of, trained_copy, tmp_path, refused, tree):
    run = trained_copy(tmp_path)
    before = tree(run)
    proc = main_of(TRAIN)(*_args(run, _dataset_of(run), "--lr", "0.01"))
    refused(proc, PROG, run / "checkpoint" / "trainer_state.json", "--no-resume")
    assert tree(run) == before


@pytest.mark.parametrize("damage, named", [
    ("drop_state", "trainer_state.json"),
    ("truncate_model", "objective.safetensors"),
    ("garble_state", "trainer_state.json"),
    ("drop_optimizer", "optimizer.safetensors"),
])
def test_a_damaged_checkpoint_is_an_error_naming_the_file(main_of, trained_copy, tmp_path, refused, tree, damage, named):
    run = trained_copy(tmp_path)
    ckpt = run / "checkpoint"
    if damage == "drop_state":
        (ckpt / "trainer_state.json").unlink()
    elif damage == "drop_optimizer":
        (ckpt / "optimizer.safetensors").unlink()
    elif damage == "garble_state":
        (ckpt / "trainer_state.json").write_text('{"epoch": 1, "glob')
    else:
        data = (ckpt / "objective.safetensors").read_bytes()
        (ckpt / "objective.safetensors").write_bytes(data[: len(data) // 2])
    before = tree(run)
    proc = main_of(TRAIN)(*_args(run, _dataset_of(run)))
    refused(proc, PROG, ckpt / named, "--no-resume")
    assert tree(run) == before


def test_rerunning_a_finished_run_keeps_its_encoder_byte_identical(main_of, trained_copy, tmp_path, tree):
    run = trained_copy(tmp_path)
    before = tree(run / "pretrained_model")
    proc = main_of(TRAIN)(*_args(run, _dataset_of(run)))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert tree(run / "pretrained_model") == before


@pytest.mark.parametrize("extra, named", [
    (["--robots", "marsrover"], "marsrover"),  # a robot type without a schema
    (["--budget-like", "marsrover"], "marsrover"),
    (["--backbone", "./weights/missing.safetensors"], "./weights/missing.safetensors"),
    (["--backbone", "weights/deep/missing"], "weights/deep/missing"),
])
def test_unknown_names_and_missing_files_are_refused_before_caching(main_of, converted_copy, tmp_path, refused, extra, named):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of(TRAIN)(*_args(tmp_path / "run", data, *extra))
    refused(proc, PROG, named)
    assert not (tmp_path / "run" / "feature_cache").exists()


def test_a_missing_dataset_is_named(main_of, tmp_path, refused):
    proc = main_of(TRAIN)(*_args(tmp_path / "run", tmp_path / "runs" / "kev01"))
    refused(proc, PROG, tmp_path / "runs" / "kev01")
    assert not (tmp_path / "run").exists()


def test_a_truncated_video_names_the_video_file(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    video = sorted(data.glob("videos/**/*.mp4"))[0]
    payload = video.read_bytes()
    video.write_bytes(payload[: len(payload) // 3])
    proc = main_of(TRAIN)(*_args(tmp_path / "run", data))
    refused(proc, PROG, video)


def test_a_video_shorter_than_its_timestamps_names_the_video_file(main_of, converted_copy, tmp_path, refused):
    import av

    data = converted_copy(tmp_path) / "rh20t_cfg3"
    video = sorted(data.glob("videos/**/*.mp4"))[0]
    with av.open(str(video)) as source:
        stream = source.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in source.decode(stream)]
        rate = stream.average_rate
    with av.open(str(video), "w") as short:  # the first half of the frames only
        out = short.add_stream("libx264", rate=rate)
        out.width, out.height, out.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        for image in frames[: len(frames) // 2]:
            short.mux(out.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        short.mux(out.encode())
    proc = main_of(TRAIN)(*_args(tmp_path / "run", data))
    refused(proc, PROG, video)


def test_a_corrupted_data_parquet_is_named(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    parquet = sorted(data.glob("data/**/*.parquet"))[0]
    parquet.write_bytes(b"PAR1 this is not a parquet file PAR1")
    proc = main_of(TRAIN)(*_args(tmp_path / "run", data))
    refused(proc, PROG, parquet)


def test_a_split_without_held_out_rows_warns_loudly(main_of, converted_copy, tmp_path):
    root = converted_copy(tmp_path)
    splits = root / "splits.csv"
    splits.write_text(splits.read_text().replace(",test,", ",train,"))
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", root / "rh20t_cfg3", "--cache", tmp_path / "cache", "--tiny")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "WARNING" in proc.stderr and "no held-out rows" in proc.stderr and str(root / "rh20t_cfg3") in proc.stderr


def test_cache_counts_are_refused(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "cache", "--tiny",
               "--shard-rows", 0)
    refused(proc, "kepler-cache", "--shard-rows")
    assert not (tmp_path / "cache").exists()


@pytest.mark.slow
def test_overwrite_replaces_a_finished_run(main_of, trained_copy, tmp_path):
    run = trained_copy(tmp_path)
    old = (run / "pretrained_model" / "model.safetensors").read_bytes()
    proc = main_of(TRAIN)(*_args(run, _dataset_of(run), "--no-resume", "--overwrite", "--seed", 3))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (run / "pretrained_model" / "model.safetensors").read_bytes() != old
    assert len((run / "train_log.jsonl").read_text().splitlines()) == 1
    shutil.rmtree(run)


def test_a_dataset_of_a_robot_without_a_schema_is_named(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    info = data / "meta" / "info.json"
    meta = json.loads(info.read_text())
    meta["robot_type"] = "marsrover"
    info.write_text(json.dumps(meta))
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "cache", "--tiny")
    refused(proc, "kepler-cache", data, "marsrover")


def test_cache_device_and_backbone_precision_reach_the_backbone(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "cache", "--tiny",
                                                        "--device", "cpu", "--backbone-precision", "fp32")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "bytes per frame" in proc.stdout
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "other", "--tiny",
                                                        "--device", "tpu")
    refused(proc, "kepler-cache", "--device tpu")
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "other", "--tiny",
                                                        "--device", "cpu", "--executor", "local")
    refused(proc, "kepler-cache", "--device", "--executor")
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", data, "--cache", tmp_path / "other", "--tiny",
                                                        "--backbone-precision", "fp16")
    refused(proc, "kepler-cache", "--backbone-precision", "fp16")
    assert not (tmp_path / "other").exists()
