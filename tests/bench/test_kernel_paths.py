"""`make test-isa` runs the suite under the three kernel paths users' CPUs take (bench/kernel_paths.py): the
caps only lower what a CPU has, so a path that would repeat an earlier one's kernels is recorded, not rerun."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from bench import hardware
from bench.kernel_paths import kernels, onednn_isa, readme_table, summary_line

ROOT = Path(__file__).resolve().parents[2]
SAPPHIRE_RAPIDS = {"avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile"}
ZEN4 = {"avx2", "avx512f", "avx512_vnni", "avx512_bf16"}
ZEN3 = {"avx2"}


def test_onednns_isa_is_the_cpus_best_level_held_to_the_cap():
    assert onednn_isa(SAPPHIRE_RAPIDS, None) == "AVX512_CORE_AMX"
    assert onednn_isa(SAPPHIRE_RAPIDS, "AVX512_CORE_BF16") == "AVX512_CORE_BF16"  # bf16 without AMX tiles
    assert onednn_isa(ZEN4, None) == onednn_isa(ZEN4, "AVX512_CORE_BF16") == "AVX512_CORE_BF16"  # the cap is no-op there
    assert onednn_isa(ZEN3, "AVX512_CORE_BF16") == onednn_isa(ZEN3, None) == "AVX2"  # a cap never raises the ISA
    assert onednn_isa(SAPPHIRE_RAPIDS, "AVX2") == "AVX2"


def test_pytests_closing_counts_are_read_from_the_end_of_its_output():
    out = "....F\n=== short test summary info ===\nFAILED tests/a.py::t\n1 failed, 530 passed, 4 skipped, 1 xfailed in 1100.52s (0:18:20)\n"
    assert summary_line(out) == "1 failed, 530 passed, 4 skipped, 1 xfailed"
    assert summary_line("ImportError while loading conftest\n") is None


def test_the_avx2_path_runs_avx2_kernels_in_every_library_on_this_cpu():
    flags = set(hardware.cpu_flags())
    assert kernels("avx2", flags) == {"aten": "AVX2", "onednn": "AVX2", "mkl": "AVX2", "fbgemm": "AVX2"}


def test_the_suite_runs_once_per_distinct_kernel_path_and_the_json_records_each(tmp_path):
    (tmp_path / "test_one.py").write_text("import os\n\ndef test_caps_reach_the_run():\n    assert os.environ.get('ATEN_CPU_CAPABILITY') in (None, 'avx2')\n")
    results = tmp_path / "test_isa"
    done = subprocess.run([sys.executable, "-m", "bench.kernel_paths", "--paths", "native", "avx2", "--results", str(results),
                           "--", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_one.py")], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (written,) = results.iterdir()
    assert written.name == kernels("native", set(hardware.cpu_flags()))["onednn"].lower() + ".json"
    record = json.loads(written.read_text())
    assert record["command"] == "make test-isa" and record["machine"]["cpu_model"] == hardware.cpu_model()
    native, avx2 = record["paths"]["native"], record["paths"]["avx2"]
    assert native["summary"] == "1 passed" and native["caps"] == {}
    if native["kernels"] == avx2["kernels"]:  # an AVX2-only CPU: the caps change nothing
        assert avx2["same_kernels_as"] == "native" and "summary" not in avx2
    else:
        assert avx2["summary"] == "1 passed" and "same_kernels_as" not in avx2


def test_the_readme_table_shows_each_paths_caps_kernels_and_result():
    same = {"aten": "AVX2", "onednn": "AVX2", "mkl": "AVX2", "fbgemm": "AVX2"}
    record = {"command": "make test-isa", "commit": "0123456789ab", "machine": {"cpu_model": "AMD EPYC", "cpus": 2, "torch": "2.11"},
              "paths": {"native": {"caps": {}, "kernels": same, "returncode": 1, "summary": "1 failed, 9 passed", "pytest_s": 90.0},
                        "avx2": {"caps": {"ONEDNN_MAX_CPU_ISA": "AVX2"}, "kernels": same, "same_kernels_as": "native"}}}
    rows = readme_table(record).splitlines()
    assert rows[0] == "`make test-isa` at 0123456 on AMD EPYC (2 cores, torch 2.11):"
    assert rows[4] == "| native | none | AVX2 / AVX2 / AVX2 / AVX2 | 1 failed, 9 passed | 1.5 min |"
    assert rows[5] == "| avx2 | `ONEDNN_MAX_CPU_ISA=AVX2` | AVX2 / AVX2 / AVX2 / AVX2 | not run: the same kernels as native on this CPU |  |"


def test_the_readme_kernel_path_tables_are_the_committed_records_rendered():
    """docs/benchmarks.md holds one block per committed bench/results/test_isa/<kind>.json, between
    `<!-- test-isa: PATH -->` and `<!-- /test-isa -->`, equal to readme_table of that file."""
    import re

    page = (ROOT / "docs" / "benchmarks.md").read_text()
    blocks = dict(re.findall(r"<!-- test-isa: (\S+) -->\n(.*?)\n<!-- /test-isa -->", page, re.S))
    records = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "bench/results/test_isa").glob("*.json"))
    assert sorted(blocks) == records, (sorted(blocks), records)  # one block per committed record, none without one
    for path, body in blocks.items():
        assert body.strip() == readme_table(json.loads((ROOT / path).read_text())).strip(), path
