"""results.json, results.md, the success-rate plot (PNG) and a strip of rollout frames (PNG)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path

import av
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lerobot_kepler.bootstrap import paired_successes, wilson

ORDER = ("expert", "act_images", "act_z_v", "kepler_plugin", "act_state", "random")
PAIRS = [("act_z_v", "act_images"), ("act_z_v", "act_state"), ("act_images", "act_state"),
         ("kepler_plugin", "act_state"), ("act_z_v", "random"), ("act_images", "random")]
STRIP_FRAMES = 6


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration, subprocess.SubprocessError):
        return platform.processor() or "unknown"


def record_of(evaluation: dict, training: dict | None, backbone: dict | None) -> dict:
    k, n = sum(evaluation["successes"]), evaluation["n_episodes"]
    low, high = wilson(k, n)
    return {"policy": evaluation["policy"], "task": evaluation["task"], "metric": "success_rate", "value": k / n,
            "ci_low": low, "ci_high": high, "n_episodes": n, "successes": k,
            "eval_s_per_episode": evaluation["eval_s_per_episode"], "evaluated_by": evaluation["source"],
            "train_samples_per_s": training.get("train_samples_per_s") if training else None,
            "train_steps": training.get("train_steps") if training else None,
            "backbone": backbone if training and training.get("encoder") else None}


def comparisons(evaluations: dict[tuple[str, str], dict]) -> list[dict]:
    out = []
    tasks = sorted({t for t, _ in evaluations})
    for task in tasks:
        for a, b in PAIRS:
            if (task, a) in evaluations and (task, b) in evaluations:
                ea, eb = evaluations[(task, a)], evaluations[(task, b)]
                result = paired_successes(dict(zip(ea["seeds"], ea["successes"], strict=True)),
                                          dict(zip(eb["seeds"], eb["successes"], strict=True)))
                out.append({"task": task, "a": a, "b": b, **result})
    return out


def write_results(out: Path, config: dict, records: list[dict], pairs: list[dict], extra: dict) -> dict:
    results = {"config": config, "machine": {"cpu": cpu_model(), "cpus": os.cpu_count(), "device": config.get("device")},
               "records": records, "comparisons": pairs, **extra}
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(results, indent=1, default=str))
    os.replace(tmp, out / "results.json")
    (out / "results.md").write_text(markdown(results))
    return results


def _pct(x) -> str:
    return "n/a" if x is None or x != x else f"{100 * x:.0f}%"


def markdown(results: dict) -> str:
    lines = [f"# Closed-loop success in MetaWorld ({results['machine']['cpu']}, device {results['machine']['device']})", "",
             "Success rate with its Wilson 95% interval over n episodes on unseen env seeds, the same seeds for every row.", "",
             "| task | policy | success | 95% CI | n | train steps | train samples/s | eval s/episode |",
             "|---|---|---|---|---|---|---|---|"]
    for r in sorted(results["records"], key=lambda r: (r["task"], ORDER.index(r["policy"]) if r["policy"] in ORDER else 99)):
        sps = "-" if r["train_samples_per_s"] is None else f"{r['train_samples_per_s']:.1f}"
        lines.append(f"| {r['task']} | {r['policy']} | {_pct(r['value'])} ({r['successes']}/{r['n_episodes']}) | "
                     f"[{_pct(r['ci_low'])}, {_pct(r['ci_high'])}] | {r['n_episodes']} | {r['train_steps'] or '-'} | {sps} | "
                     f"{r['eval_s_per_episode']:.2f} |")
    lines += ["", "Paired over shared seeds (a minus b; bootstrap 95% CI over seeds; McNemar exact p):", "",
              "| task | a | b | difference | 95% CI | a only / b only | p |", "|---|---|---|---|---|---|---|"]
    for c in results["comparisons"]:
        lines.append(f"| {c['task']} | {c['a']} | {c['b']} | {c['difference']:+.2f} | [{c['ci_low']:+.2f}, {c['ci_high']:+.2f}] | "
                     f"{c['only_a']} / {c['only_b']} | {c['mcnemar_p']:.3g} |")
    return "\n".join(lines) + "\n"


def plot(records: list[dict], path: Path) -> None:
    tasks = sorted({r["task"] for r in records})
    policies = [p for p in ORDER if any(r["policy"] == p for r in records)]
    fig, ax = plt.subplots(figsize=(2.5 + 1.2 * len(tasks) * len(policies) / 3, 4.0))
    width = 0.8 / max(1, len(policies))
    for j, policy in enumerate(policies):
        for i, task in enumerate(tasks):
            hit = [r for r in records if r["task"] == task and r["policy"] == policy]
            if not hit:
                continue
            r = hit[0]
            x = i + (j - (len(policies) - 1) / 2) * width
            ax.bar(x, r["value"], width, color=f"C{j}", label=policy if i == 0 else None)
            ax.errorbar(x, r["value"], yerr=[[r["value"] - r["ci_low"]], [r["ci_high"] - r["value"]]], color="k", capsize=2, lw=1)
    ax.set_xticks(range(len(tasks)), tasks)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (Wilson 95% CI)")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.1), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def video_frames(path: Path, count: int = STRIP_FRAMES) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    picks = np.linspace(0, len(frames) - 1, count).round().astype(int)
    return [frames[i] for i in picks]


def strip(rows: dict[str, list[np.ndarray]], path: Path, title: str) -> None:
    """One row of evenly spaced frames per policy (first evaluation episode)."""
    if not rows:
        return
    cols = max(len(v) for v in rows.values())
    fig, axes = plt.subplots(len(rows), cols, figsize=(1.3 * cols, 1.4 * len(rows)), squeeze=False)
    for i, (name, frames) in enumerate(rows.items()):
        for j in range(cols):
            ax = axes[i][j]
            ax.axis("off")
            if j < len(frames):
                ax.imshow(frames[j])
            if j == 0:
                ax.set_title(name, fontsize=7, loc="left")
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
