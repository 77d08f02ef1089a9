"""One writer per folder: a second writer is refused naming the holder, a dead holder's lock is taken
over with a warning, and readers never wait."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys

import pytest

from lerobot_kepler.data.outputs import LOCK_FILE, FolderBusyError, writer_lock


def test_a_second_writer_is_refused_naming_the_holder(holder, tmp_path):
    proc = holder(tmp_path / "out")
    with pytest.raises(FolderBusyError) as err:
        with writer_lock(tmp_path / "out", "second"):
            pass
    message = str(err.value)
    assert f"pid {proc.pid} on {socket.gethostname()}" in message and "holder-test" in message
    assert str(tmp_path / "out" / LOCK_FILE) in message and "\n" not in message


def test_a_killed_holders_lock_is_taken_over_with_a_warning(holder, tmp_path, caplog):
    proc = holder(tmp_path / "out")
    os.kill(proc.pid, signal.SIGKILL)  # no cleanup: the lock file stays, naming the dead holder
    proc.wait()
    assert json.loads((tmp_path / "out" / LOCK_FILE).read_text())["pid"] == proc.pid
    with caplog.at_level(logging.WARNING):
        with writer_lock(tmp_path / "out", "second"):
            assert json.loads((tmp_path / "out" / LOCK_FILE).read_text())["pid"] == os.getpid()
    warning = " ".join(r.getMessage() for r in caplog.records)
    assert "taking over the lock" in warning and f"pid {proc.pid}" in warning
    assert not (tmp_path / "out" / LOCK_FILE).exists()  # released: removed


def test_a_writer_refused_before_writing_leaves_no_folder(tmp_path):
    with writer_lock(tmp_path / "new", "first"):
        pass
    assert not (tmp_path / "new").exists()
    (tmp_path / "kept").mkdir()
    with writer_lock(tmp_path / "kept", "first"):
        pass
    assert (tmp_path / "kept").is_dir()


def test_two_writers_racing_for_one_folder_never_both_hold_it(tmp_path):
    # 6 processes try at once; each that wins holds the lock 0.3 s. Holding is recorded in a shared
    # file: two simultaneous holders would show as overlapping intervals.
    code = """
import sys, time
from lerobot_kepler.data.outputs import FolderBusyError, writer_lock
try:
    with writer_lock(sys.argv[1], "racer"):
        start = time.monotonic()
        time.sleep(0.3)
        print(start, time.monotonic())
except FolderBusyError:
    print("busy")
"""
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "out")], stdout=subprocess.PIPE, text=True) for _ in range(6)]
    outs = [p.communicate(timeout=120)[0].strip() for p in procs]
    spans = sorted(tuple(map(float, o.split())) for o in outs if o != "busy")
    assert spans and any(o == "busy" for o in outs)
    for (_, end), (start, _) in zip(spans, spans[1:]):
        assert start >= end


TOOLS = [
    ("lerobot_kepler.training.cli", "kepler-train", "{tmp}/run", ["--dataset", "{data}", "--out", "{tmp}/run", "--tiny", "--epochs", "1", "--no-progress"]),
    ("lerobot_kepler.training.cache.cli", "kepler-cache", "{tmp}/cache", ["--dataset", "{data}", "--cache", "{tmp}/cache", "--tiny"]),
    ("lerobot_kepler.pretraining.cli", "kepler-pretrain-backbone", "{tmp}/vit", ["--dataset", "{data}", "--out", "{tmp}/vit", "--tiny", "--epochs", "1", "--no-progress"]),
    ("lerobot_kepler.encode_dataset.cli", "kepler-encode-dataset", "{tmp}/.enc.kepler-encode", ["--dataset", "{data}", "--encoder", "{encoder}", "--out", "{tmp}/enc"]),
    ("converters.rh20t.__main__", "kepler-convert-rh20t", "{tmp}/conv", ["--src", "{src}", "--out", "{tmp}/conv", "--configs", "3"]),
]


@pytest.mark.parametrize("module, prog, locked, args", TOOLS, ids=[t[1] for t in TOOLS])
def test_each_tool_refuses_a_folder_another_writer_holds(main_of, holder, converted_copy, rh20t_root, tiny_encoder, tmp_path,
                                                         refused, tree, module, prog, locked, args):
    fill = {"tmp": tmp_path, "data": converted_copy(tmp_path) / "rh20t_cfg3", "encoder": tiny_encoder, "src": rh20t_root}
    folder = type(tmp_path)(locked.format(**fill))
    proc = holder(folder)
    before = tree(folder)
    result = main_of(module)(*[a.format(**fill) for a in args])
    refused(result, prog, folder, f"pid {proc.pid}", "is writing this folder")
    assert tree(folder) == before


def test_a_complete_cache_is_read_while_a_writer_holds_its_lock(holder, converted_copy, tmp_path):
    """Readers stay allowed: a run sharing a finished cache neither waits for nor is refused by its writer."""
    from lerobot_kepler.model.backbone import FrozenViTBackbone
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache import cache_features, open_dataset

    data = converted_copy(tmp_path) / "rh20t_cfg3"
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    cache = cache_features([data], tmp_path / "cache", backbone, progress=False)
    holder(cache)
    assert cache_features([data], cache, backbone, progress=False) == cache
    fields, tokens = open_dataset(cache, "rh20t_cfg3")
    assert len(fields["episode_index"]) == sum(len(t) for t in tokens)
