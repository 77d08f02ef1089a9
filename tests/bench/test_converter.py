"""bench/converter.py's bookkeeping: the CPU kind its goals are reported per, the scene lengths of a corpus,
and the benchmarks page's goal rows (docs/render.py's `converter-goals`): numbers for the measured kind only,
each missed goal with its shortfall."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from bench import converter

ROOT = Path(__file__).resolve().parents[2]


def test_the_cpu_kind_follows_the_vector_flags():
    assert converter.cpu_kind(["amx_bf16", "amx_tile", "avx512_bf16", "avx512f"]) == "AMX"
    assert converter.cpu_kind(["avx512_bf16", "avx512f", "avx512bw"]) == "AVX-512 BF16"
    assert converter.cpu_kind(["avx512f"]) == "AVX-512"
    assert converter.cpu_kind([]) == "AVX2"  # lscpu lists avx2 among its flags, which cpu() does not keep


def test_scene_lengths_are_the_corpus_frames_or_seeded_draws_within_their_range():
    assert converter.scene_lengths({"scenes": 3, "frames": 50, "seed": 0}) == [50, 50, 50]
    varied = converter.CORPORA["camera_varied"]
    lengths = converter.scene_lengths(varied)
    assert len(lengths) == varied["scenes"] and all(varied["frames"][0] <= n <= varied["frames"][1] for n in lengths)
    assert lengths == converter.scene_lengths(varied) and len(set(lengths)) > 1  # reproducible, and they vary


def _render():
    spec = importlib.util.spec_from_file_location("docs_render_converter", ROOT / "docs" / "render.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_goal_rows_give_numbers_for_the_measured_kind_only_and_each_miss_by_how_much(tmp_path):
    def corpus(speedup, size, psnr, target, texture):
        return {"speedup": speedup, "size_ratio": size, "psnr_gain_db": psnr, "target_speedup": target,
                "camera_like": texture, "converter": {"video_crf": [24, 25]}}

    record = {"short": corpus(2.5, 1.2, 0.1, 2.0, None), "camera": corpus(4.0, 1.6, 0.5, 5.0, {"noise": 3.0}),
              "max_size_ratio": 1.5,
              "targets_met": {"short_speedup": True, "camera_speedup": False, "camera_size": False, "camera_psnr": True},
              "cpu": {"model": "AMD EPYC", "flags": [], "kind": "AVX2"},
              "loadavg": {"start": [1.0, 1.0, 1.0], "end": [2.0, 1.5, 1.0]},
              "profile": {"corpus": "short", "wall_s": 3.0, "stages": [
                  {"what": "save_episode", "calls": 2, "seconds": 1.5, "fraction": 0.5}]}}
    (tmp_path / "c.json").write_text(json.dumps(record))
    text = _render().render("converter-goals", str(tmp_path / "c.json"))
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines() if line.startswith("| A")}
    assert "not measured on this kind" in rows["AMX"] and "not measured on this kind" in rows["AVX-512 BF16"]
    assert "| AVX2 | camera | 4.0x (>= 5.0x) | 1.6x (<= 1.5x) | +0.5 dB (>= 0) | 24, 25 | no |" in text
    assert "camera: 4.0x against the 5.0x speed goal (20% short)" in text
    assert "camera: 1.6x the reference's size against 1.5x (7% over)" in text
    assert "| save_episode | 2 | 1.5 | 0.5 |" in text
