"""Every measured number in README.md and docs/*.md is rendered here from a committed results JSON.

A page holds each rendered block between `<!-- NAME: PATH -->` and `<!-- /NAME -->`: NAME picks the
renderer below, PATH (relative to the repository) the JSON it reads. `python docs/render.py` rewrites
every block from its JSON; `python docs/render.py --check` lists the blocks that differ and exits 1
(tests/docs/test_rendered_pages.py runs the check), so a number typed by hand, or left from an older
run, cannot stay on a page. Text outside the blocks carries no measured numbers.

Renderers the tools already have are reused (the demo report's tables, the kernel-path record, the
probe report's objective tables, the example scripts' own tables); the rest are small tables of the
JSON's own fields.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCK = re.compile(r"<!-- (?P<name>[a-z0-9-]+): (?P<path>\S+) -->\n(?P<body>.*?)\n?<!-- /(?P=name) -->", re.S)


def _module(relpath: str):
    """A repository module loaded by its file path: `import examples` could find draccus' own `examples`
    package first, and this script runs from docs/, outside the repository's import root."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    name = "docs_render_" + relpath.removesuffix(".py").replace("/", "_")
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / relpath)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"


def demo_results(data: list[dict]) -> str:
    """The demo's main table and its paired differences (`make demo` writes the same block to
    demo_out/report/readme_section.md)."""
    return _module("examples/demo_report.py").readme_section(data)


def test_isa(data: dict) -> str:
    """`make test-isa`'s record: the suite's result and time under each CPU kernel path."""
    return _module("bench/kernel_paths.py").readme_table(data)


def test_isa_time(data: dict) -> str:
    """One line: the whole suite's result and pytest time on the record's machine (its native kernel path)."""
    machine, native = data["machine"], data["paths"]["native"]
    return (f"The whole suite under `{data['command']}`'s native path at {data['commit'][:7]}, {machine['cpu_model']} "
            f"({machine['cpus']} cores): {native['summary']} in {native['pytest_s'] / 60:.1f} min of pytest.")


# The objective comparison's roles (examples/objective_comparison.py trains each), by what they are.
OBJECTIVE_LABELS = {"kepler.z_v": "paper objective", "export.z_v": "export_terms (default)", "subsets.z_v": "subsets",
                    "vo.z_v": "vision-only control (paper)", "vo_export.z_v": "vision-only control (export_terms)",
                    "vov.z_v": "vision-only multi-view control", "nojsig.z_v": "paper objective without joint SIGReg"}


def objective(data: list[dict]) -> str:
    """The objective comparison of a `kepler-probe --experiments objective` run's records."""
    from lerobot_kepler.evaluation import report

    return report.objective_table_markdown(data, labels={**OBJECTIVE_LABELS, **report.labels_of(data)})


# The objective-comparison pairs each robot's table shows: z_v against PT-ViT and against its own matched
# vision-only control, under each objective (the robot mean shows every pair)
ROBOT_PAIRS = ("kepler.z_v - ptvit", "kepler.z_v - vo.z_v", "export.z_v - ptvit", "export.z_v - vo_export.z_v")


def objective_per_robot(data: dict) -> str:
    """An objective comparison on a recorded corpus (examples/objective_comparison.py's probe records beside
    the run's settings): the robot mean with every paired row, then each robot's scores with the pairs of
    ROBOT_PAIRS on ee and force."""
    from lerobot_kepler.evaluation import report

    records, run = data["records"], data["run"]
    labels = {**OBJECTIVE_LABELS, **report.labels_of(records)}
    arms = ", ".join(f"{arm} {n}" for arm, n in run["episodes_per_arm"].items())
    out = [f"{run['corpus']}: episodes per arm (train corpus) {arms}; {run['seeds']} seed(s), {run['epochs']} epoch(s) of "
           f"{run['steps_per_epoch']} steps per role; scored once on the test groups ({run['status']}).", "",
           "**Robot mean**", "", report.objective_table_markdown(records, labels)]
    for robot in (r for r in report._robots(records) if r != "all"):
        pairs = [r for r in records if r.get("experiment") == "objective" and r["feature"] in ROBOT_PAIRS]
        out += ["", f"**{robot}**", "", report.objective_scores_markdown(records, labels, robot), "",
                report.paired_table_markdown(pairs, labels, targets=("ee", "force"), robot=robot)]
    return "\n".join(out) + "\n"


def shuffled_gap(data: dict) -> str:
    """One corpus and backbone of examples/shuffled_gap.py: each cell against its weight-shuffled copy and raw pixels."""
    return _module("examples/shuffled_gap.py").table(data["rows"])


def act_comparison(data: dict) -> str:
    """ACT on images against ACT on z_v (examples/act_comparison.py)."""
    return _module("examples/act_comparison.py").markdown(data)


def closed_loop(data: dict) -> str:
    """The study's tables and settings (lerobot_kepler.closed_loop.readme, which the study writes to readme_section.md)."""
    from lerobot_kepler.closed_loop.readme import readme_section

    return readme_section(data)


def bench_figures(data: dict) -> str:
    """A bench result's `figures` (each a figure beside its reference, measured side by side in one run)."""
    lines = ["| what | figure | reference | ratio |", "|---|---|---|---|"]
    lines += [f"| {f['what']} | {f['figure']} | {f['reference']} | {f['ratio']} |" for f in data["figures"]]
    return "\n".join(lines) + "\n"


def machine(data: dict) -> str:
    """The machine a result records (bench/hardware.py): CPU, cores, kernels, torch and its measured GEMM peaks;
    what an older record lacks is said to be missing, not filled in."""
    m = data["machine"]
    peak = m.get("peak", {})
    peaks = [f"{label} {peak[key]} {unit}" for key, label, unit in (("cpu_fp32_gflops", "fp32", "GFLOP/s"),
                                                                   ("cpu_bf16_gflops", "bf16", "GFLOP/s"),
                                                                   ("cpu_int8_gops", "int8", "GOP/s")) if peak.get(key)]
    threads = m.get("threads", m.get("cpu_threads"))
    text = f"Machine: {m.get('cpu_model', 'CPU model not recorded')}, {m['cpus']} cores, {threads} threads, torch {m['torch']}"
    if "torch_cpu_capability" in m:
        text += f" (kernels {m['torch_cpu_capability']})"
    text += f", GPU {m.get('gpu', m.get('cuda')) or 'none'}"
    if caps := m.get("isa_caps"):
        text += "; kernels held by " + " ".join(f"`{k}={v}`" for k, v in caps.items())
    if peaks:
        text += f"; GEMM peak ({peak['gemm_size']}², measured): " + ", ".join(peaks)
    return text + "."


def converter_goals(data: dict) -> str:
    """The converter bench's goals per CPU kind (bench/converter.py's CPU_KINDS, and the run's own kind): the
    measured kind's row per corpus and goal, the other kinds "not measured on this kind"; then each missed
    goal by how much, the CPU and load of the run, and the short path's profile (where its time goes)."""
    bench = _module("bench/converter.py")
    cpu, load = data["cpu"], data["loadavg"]
    corpora = [name for name in data if isinstance(data[name], dict) and "speedup" in data[name]]
    lines = ["| CPU kind | corpus | speed (goal) | size (goal) | PSNR vs reference | video CRF per scene | goals met |",
             "|---|---|---|---|---|---|---|"]
    misses = []
    for kind in dict.fromkeys((*bench.CPU_KINDS, cpu["kind"])):
        if kind != cpu["kind"]:
            lines.append(f"| {kind} | every corpus | not measured on this kind | not measured on this kind | "
                         "not measured on this kind | - | - |")
            continue
        for name in corpora:
            r, met = data[name], data["targets_met"]
            size_goal = f"{name}_size" in met
            speed_ok, size_ok = met[f"{name}_speedup"], met.get(f"{name}_size", True)
            psnr_ok = met.get(f"{name}_psnr", True)
            crfs = r["converter"].get("video_crf")
            lines.append(f"| {kind} | {name} | {r['speedup']}x (>= {r['target_speedup']}x) | {r['size_ratio']}x"
                         f"{' (<= ' + str(data['max_size_ratio']) + 'x)' if size_goal else ' (no goal)'} | "
                         f"{r['psnr_gain_db']:+} dB{' (>= 0)' if size_goal else ''} | "
                         f"{', '.join(map(str, crfs)) if crfs else '-'} | {'yes' if speed_ok and size_ok and psnr_ok else 'no'} |")
            if not speed_ok:
                misses.append(f"{name}: {r['speedup']}x against the {r['target_speedup']}x speed goal "
                              f"({1 - r['speedup'] / r['target_speedup']:.0%} short)")
            if not size_ok:
                misses.append(f"{name}: {r['size_ratio']}x the reference's size against {data['max_size_ratio']}x "
                              f"({r['size_ratio'] / data['max_size_ratio'] - 1:.0%} over)")
            if not psnr_ok:
                misses.append(f"{name}: {r['psnr_gain_db']:+} dB PSNR against the reference (goal: no lower)")
    flags = ", ".join(cpu["flags"]) or "none"
    textured = [n for n in corpora if data[n]["camera_like"]]
    goals = (f"Goals: at least {data[textured[0]]['target_speedup']}x the straightforward path's speed on camera-like "
             f"scenes ({', '.join(textured)}) with videos at most {data['max_size_ratio']}x its size and no lower PSNR; "
             + "; ".join(f"at least {data[n]['target_speedup']}x on {n}" for n in corpora if n not in textured) + ".")
    out = [goals, "", "\n".join(lines), "",
           f"CPU: {cpu['model']} (lscpu), kind {cpu['kind']}, avx512* / amx* flags: {flags}; load average "
           f"(1, 5, 15 min) {', '.join(map(str, load['start']))} before the run, {', '.join(map(str, load['end']))} after."]
    out += ["", "Goals missed: " + "; ".join(misses) + "." if misses else "Every goal met on this kind."]
    prof = data["profile"]
    out += ["", f"Where the {prof['corpus']} path's time goes (one `convert` under cProfile, {prof['wall_s']} s wall; "
            "cumulative seconds of each stage, its callees included; the encoder and prefetch threads run beside "
            "the main one, so the fractions sum past 1):", "",
            "| stage | calls | seconds | fraction of wall |", "|---|---|---|---|"]
    out += [f"| {st['what'].strip()}{'' if st['what'] == st['what'].lstrip() else ' (within the above)'} | "
            f"{st['calls']} | {st['seconds']} | {st['fraction']} |" for st in prof["stages"]]
    return "\n".join(out) + "\n"


def policy_training(data: dict) -> str:
    """ACT training samples/s on z_v + state against images at three sizes (bench/policy_training.py)."""
    sps = data["samples_per_s"]
    z_v = sum(sps["act_z_v"]) / len(sps["act_z_v"])
    lines = [f"{data['task']}, {data['episodes']} demonstrations, {data['steps']} steps x batch {data['batch_size']} per run; "
             f"z_v's runs were first and last ({' and '.join(f'{v:.1f}' for v in sps['act_z_v'])} samples/s).", "",
             "| ACT on | samples/s | z_v's ratio |", "|---|---|---|", f"| z_v + state | {z_v:.1f} | - |"]
    for key, value in sps.items():
        if key.startswith("act_images_"):
            lines.append(f"| images {key.removeprefix('act_images_')} + state | {value:.1f} | {z_v / value:.1f}x |")
    lines += ["", f"`kepler-encode-dataset` took {data['encode_wall_s']} s for {data['encoded_frames']} frames, process start included."]
    return "\n".join(lines) + "\n"


RENDERERS: dict[str, Callable] = {
    "demo-results": demo_results, "test-isa": test_isa, "test-isa-time": test_isa_time, "objective": objective,
    "objective-per-robot": objective_per_robot,
    "shuffled-gap": shuffled_gap, "act-comparison": act_comparison, "closed-loop": closed_loop,
    "bench-figures": bench_figures, "machine": machine, "policy-training": policy_training,
    "converter-goals": converter_goals,
}


def render(name: str, path: str) -> str:
    """The block NAME renders from the JSON at PATH (relative to the repository)."""
    if name not in RENDERERS:
        raise KeyError(f"unknown render block {name!r}; known: {sorted(RENDERERS)}")
    return RENDERERS[name](json.loads((ROOT / path).read_text())).strip()


def blocks(text: str) -> list[tuple[str, str, str]]:
    """(name, path, body) of every render block of a page, in order."""
    return [(m["name"], m["path"], m["body"].strip()) for m in BLOCK.finditer(text)]


def rendered(text: str) -> str:
    """The page with every block replaced by its render."""
    return BLOCK.sub(lambda m: f"<!-- {m['name']}: {m['path']} -->\n{render(m['name'], m['path'])}\n<!-- /{m['name']} -->", text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="docs/render.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="list the pages whose blocks differ from their render and exit 1 (default: rewrite them)")
    args = parser.parse_args(argv)
    stale = []
    for page in PAGES:
        text = page.read_text()
        new = rendered(text)
        if new != text:
            stale.append(page.relative_to(ROOT))
            if not args.check:
                page.write_text(new)
    for page in stale:
        print(f"{'differs' if args.check else 'rewrote'}: {page}")
    return 1 if (stale and args.check) else 0


if __name__ == "__main__":
    sys.exit(main())
