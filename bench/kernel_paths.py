"""The three CPU kernel paths users' machines run, reproduced on this one by capping torch's kernel libraries, and
`make test-isa`: the test suite under each path, results in bench/results/test_isa/<CPU kind>.json (the kind is
the native path's oneDNN ISA: avx2, avx512_core_bf16, avx512_core_amx, ...), one file per kind of machine run.

| path | caps | whose CPUs run it |
|---|---|---|
| native | none | this machine's own |
| avx512_bf16 | oneDNN at AVX512_CORE_BF16 | bf16 without AMX tiles: AVX-512 BF16 EPYCs (Zen 4/5) |
| avx2 | aten, oneDNN, MKL and fbgemm at AVX2 | older EPYCs and Xeons, most laptops |

A cap only lowers what the CPU has, so on a CPU without AVX-512 all three are the AVX2 path. A path whose kernels
equal an earlier path's (`kernels`) is recorded as the same run instead of being run again.

    python -m bench.kernel_paths                     # the suite under every path (make test-isa)
    python -m bench.kernel_paths --env avx2          # the path's caps as VAR=value words, for a shell
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from bench import hardware
from lerobot_kepler.cli_args import ArgumentParser

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "test_isa"
PATHS = {"native": {}, "avx512_bf16": {"ONEDNN_MAX_CPU_ISA": "AVX512_CORE_BF16"}, "avx2": hardware.AVX2_CAPS}
# oneDNN's CPU ISA levels, lowest first, each with the /proc/cpuinfo flag that provides it.
ONEDNN_LEVELS = (("AVX2", "avx2"), ("AVX512_CORE", "avx512f"), ("AVX512_CORE_VNNI", "avx512_vnni"),
                 ("AVX512_CORE_BF16", "avx512_bf16"), ("AVX512_CORE_AMX", "amx_tile"))
SUMMARY = re.compile(r"^=*\s*(?P<line>(\d+ (passed|failed|skipped|xfailed|xpassed|errors?|warnings?|deselected)[, ]*)+) in ")


def onednn_isa(flags: set[str], cap: str | None) -> str:
    """The ISA oneDNN dispatches to: the highest level the CPU has (`flags`), at most `cap`."""
    have = [name for name, flag in ONEDNN_LEVELS if flag in flags]
    names = [name for name, _ in ONEDNN_LEVELS]
    best = have[-1] if have else "SSE41"
    if cap in names and best in names and names.index(cap) < names.index(best):
        return cap
    return best


def kernels(path: str, flags: set[str]) -> dict:
    """Which kernels run under `path` on a CPU with `flags`: aten's dispatch (asked of torch in a fresh process,
    since ATEN_CPU_CAPABILITY is read at import), oneDNN's ISA, and MKL's / fbgemm's vector width."""
    env = {**os.environ, **PATHS[path]}
    aten = subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                          env=env, capture_output=True, text=True, check=True).stdout.strip()
    wide = "avx512f" in flags
    return {"aten": aten, "onednn": onednn_isa(flags, PATHS[path].get("ONEDNN_MAX_CPU_ISA")),
            "mkl": "AVX512" if wide and PATHS[path].get("MKL_ENABLE_INSTRUCTIONS") != "AVX2" else "AVX2",
            "fbgemm": "AVX512" if wide and PATHS[path].get("FBGEMM_ENABLE_INSTRUCTIONS") != "AVX2" else "AVX2"}


def summary_line(output: str) -> str | None:
    """pytest's closing counts ("530 passed, 4 skipped, 1 xfailed"), or None if the run printed none."""
    for line in reversed(output.splitlines()):
        found = SUMMARY.match(line.strip())
        if found:
            return found["line"].strip(", ")
    return None


def run_suite(path: str, pytest_args: list[str]) -> dict:
    """The suite under `path`'s caps, its output streamed; its exit code, closing counts and wall time."""
    cmd = [sys.executable, "-m", "pytest", *pytest_args]
    tic, tail = time.time(), []
    with subprocess.Popen(cmd, cwd=REPO, env={**os.environ, **PATHS[path]}, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True) as proc:
        for line in proc.stdout:
            print(line, end="", flush=True)
            tail = (tail + [line])[-200:]
    return {"returncode": proc.returncode, "summary": summary_line("".join(tail)), "pytest_s": round(time.time() - tic, 1)}


def readme_table(record: dict) -> str:
    """Markdown: one row per path of a test_isa/<kind>.json record (README's kernel-paths block renders each)."""
    machine = record["machine"]
    lines = [f"`{record['command']}` at {record['commit'][:7]} on {machine['cpu_model']} ({machine['cpus']} cores, "
             f"torch {machine['torch']}):", "", "| path | caps | kernels (aten / oneDNN / MKL / fbgemm) | result | pytest |",
             "|---|---|---|---|---|"]
    for path, entry in record["paths"].items():
        caps = " ".join(f"`{k}={v}`" for k, v in entry["caps"].items()) or "none"
        used = " / ".join(entry["kernels"][k] for k in ("aten", "onednn", "mkl", "fbgemm"))
        if "same_kernels_as" in entry:
            result, took = f"not run: the same kernels as {entry['same_kernels_as']} on this CPU", ""
        else:
            result, took = entry["summary"] or f"exit {entry['returncode']}, no summary", f"{entry['pytest_s'] / 60:.1f} min"
        lines.append(f"| {path} | {caps} | {used} | {result} | {took} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m bench.kernel_paths", description=__doc__)
    parser.add_argument("--env", choices=sorted(PATHS), help="print this path's caps as VAR=value words and exit")
    parser.add_argument("--paths", nargs="+", choices=list(PATHS), default=list(PATHS), help="paths to run")
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder of the results JSONs")
    parser.add_argument("pytest_args", nargs="*", default=["-q", "--timeout=900"], help="pytest's arguments")
    args = parser.parse_args(argv)
    if args.env:
        print(" ".join(f"{k}={v}" for k, v in PATHS[args.env].items()))
        return 0
    flags = set(hardware.cpu_flags())
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip() or None
    record = {"command": "make test-isa", "commit": commit, "machine": hardware.describe(), "paths": {}}
    # each path's kernels asked once (a torch start-up each); native's also names the results file
    used_by = {path: kernels(path, flags) for path in dict.fromkeys(["native", *args.paths])}
    seen: dict[str, str] = {}
    for path in args.paths:
        used = used_by[path]
        key = json.dumps(used, sort_keys=True)
        entry = {"caps": PATHS[path], "kernels": used}
        if key in seen:  # a cap above what the CPU has changes nothing: the run would repeat an earlier one
            entry["same_kernels_as"] = seen[key]
            print(f"== {path}: the same kernels as {seen[key]} on this CPU ({used}); not run again", flush=True)
        else:
            seen[key] = path
            print(f"== {path}: {used}", flush=True)
            entry.update(run_suite(path, args.pytest_args))
        record["paths"][path] = entry
    kind = used_by["native"]["onednn"].lower()
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / f"{kind}.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps({p: e.get("summary", e.get("same_kernels_as")) for p, e in record["paths"].items()}, indent=1))
    return 1 if any(e.get("returncode", 0) for e in record["paths"].values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
