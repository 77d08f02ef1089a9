"""`kepler-convert-rh20t` with bad input: one-line refusals before any work, finished datasets kept."""

from __future__ import annotations

import json

import pytest

PROG = "kepler-convert-rh20t"
CONVERTER = "converters.rh20t"


def test_another_source_into_a_finished_out_is_refused_and_nothing_changes(cli, converted_copy, other_src, tmp_path, refused, tree):
    out = converted_copy(tmp_path)
    before = tree(out)
    proc = cli(CONVERTER, "--src", other_src, "--out", out)
    refused(proc, PROG, out / "rh20t_cfg1", "--overwrite", "other inputs")
    assert tree(out) == before
    assert not list(out.glob(".*partial"))


def test_overwrite_is_the_flag_that_replaces_it(main_of, converted_copy, other_src, tmp_path):
    out = converted_copy(tmp_path)
    proc = main_of("converters.rh20t.__main__")("--src", other_src, "--out", out, "--configs", 3, "--overwrite")
    assert proc.returncode == 0, proc.stderr[-2000:]
    record = json.loads((out / "rh20t_cfg3" / "meta" / "rh20t_conversion.json").read_text())
    assert [s["scene"] for s in record["scenes"]] == sorted(p.name for p in (other_src / "RH20T_cfg3").glob("task_*"))


def test_a_new_configuration_is_merged_into_report_and_splits(main_of, converted_copy, other_src, tmp_path, tree):
    out = converted_copy(tmp_path)
    (out / "rh20t_cfg3").rename(tmp_path / "cfg3_elsewhere")  # out holds cfg1 only
    cfg1 = tree(out / "rh20t_cfg1")
    old_report = json.loads((out / "conversion_report.json").read_text())
    cfg1_scenes = [s for s in old_report["scenes"] if s["cfg"] == 1]
    proc = main_of("converters.rh20t.__main__")("--src", other_src, "--out", out, "--configs", 3)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert tree(out / "rh20t_cfg1") == cfg1
    report = json.loads((out / "conversion_report.json").read_text())
    assert [s for s in report["scenes"] if s["cfg"] == 1] == cfg1_scenes
    assert set(report["datasets"]) == {"1", "3"}
    splits = (out / "splits.csv").read_text()
    assert "rh20t/cfg1/" in splits and "rh20t/cfg3/" in splits


@pytest.mark.parametrize("args, names", [
    (["--src", "{tmp}/no_such_src"], ["no_such_src"]),
    (["--fps", "0"], ["--fps", "0"]),
    (["--workers", "0"], ["--workers", "0"]),
    (["--workers", "-3"], ["--workers", "-3"]),
    (["--configs", ","], ["--configs", "','"]),
    (["--configs", "2"], ["--configs 2", "no scenes"]),
    (["--configs", "9"], ["--configs", "1..7"]),
])
def test_bad_arguments_stop_before_any_output(main_of, rh20t_root, tmp_path, args, names, refused):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    full = (["--src", str(rh20t_root)] if "--src" not in args else []) + ["--out", str(tmp_path / "out"), *args]
    if "--configs" in args and args[-1] == "2":  # a source without cfg2: rh20t_root has all seven
        full[full.index("--src") + 1] = str(rh20t_root / "RH20T_cfg1")
    proc = main_of("converters.rh20t.__main__")(*full)
    refused(proc, PROG, *names)
    assert not (tmp_path / "out").exists()  # nothing written: no .partial folder either


def test_an_empty_source_is_an_error(main_of, tmp_path, refused):
    (tmp_path / "src").mkdir()
    proc = main_of("converters.rh20t.__main__")("--src", tmp_path / "src", "--out", tmp_path / "out")
    refused(proc, PROG, tmp_path / "src", "no RH20T scene folders")
    assert not (tmp_path / "out").exists()


def test_out_that_is_a_file_is_refused(main_of, rh20t_root, tmp_path, refused):
    (tmp_path / "taken").write_text("not a folder")
    proc = main_of("converters.rh20t.__main__")("--src", rh20t_root, "--out", tmp_path / "taken" / "out")
    refused(proc, PROG, tmp_path / "taken")
    assert (tmp_path / "taken").read_text() == "not a folder"


def test_read_only_out_is_refused_up_front(main_of, rh20t_root, tmp_path, immutable, refused):
    out = tmp_path / "ro"
    out.mkdir()
    immutable(out)
    proc = main_of("converters.rh20t.__main__")("--src", rh20t_root, "--out", out)
    refused(proc, PROG, out, "not writable")


def test_skipped_scenes_are_named_on_the_console_with_reason_and_file(cli, rh20t_root, converted_copy, tmp_path, tree):
    # Rerunning over a finished conversion converts nothing new, yet names every skipped scene again.
    out = converted_copy(tmp_path)
    before = tree(out / "rh20t_cfg3")
    proc = cli(CONVERTER, "--src", rh20t_root, "--out", out, "--configs", 3)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "conversion_report.json").read_text())
    skipped = [s for s in report["scenes"] if s["cfg"] == 3 and s["status"] != "converted"]
    assert skipped
    for scene in skipped:
        line = next(ln for ln in proc.stderr.splitlines() if ln.startswith(f"skipped {scene['scene']}:"))
        assert scene["reason"] in line and scene["detail"] in line and str(rh20t_root) in line
    assert tree(out / "rh20t_cfg3") == before


def test_nothing_converted_exits_non_zero(cli, rh20t_root, tmp_path, refused):
    # A source holding only a human demonstration: skipped, so no dataset at all.
    human = next(p for p in (rh20t_root / "RH20T_cfg3").iterdir() if p.name.endswith("_human"))
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / human.name).symlink_to(human)
    proc = cli(CONVERTER, "--src", tmp_path / "src", "--out", tmp_path / "out")
    refused(proc, PROG, "nothing converted", status=1)
    assert f"skipped {human.name}: human_demonstration" in proc.stderr
    assert not (tmp_path / "out" / "rh20t_cfg3").exists()
