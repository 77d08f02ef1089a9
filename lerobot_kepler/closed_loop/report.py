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
from lerobot_kepler.closed_loop import seed_bootstrap

ORDER = ("expert", "act_images", "act_images_only", "act_z_v", "kepler_plugin", "kepler_tokens", "kepler_tokens_only",
         "act_state", "random")
PAIRS = [("act_z_v", "act_images"), ("act_z_v", "act_state"), ("act_images", "act_state"),
         ("kepler_plugin", "act_state"), ("kepler_tokens", "act_images"), ("kepler_tokens", "act_state"),
         ("kepler_tokens_only", "act_images_only"), ("act_images_only", "act_images"),
         ("kepler_tokens_only", "kepler_tokens"), ("act_z_v", "random"), ("act_images", "random")]
BUDGETS = ("equal_steps", "recipe", "wall_clock")
# MetaWorld's difficulty groups (Seo et al. 2022, "Masked World Models", appendix), for the README's table.
GROUPS = {"reach-v3": "easy", "button-press-topdown-v3": "easy", "drawer-close-v3": "easy", "coffee-button-v3": "easy",
          "coffee-push-v3": "medium", "hammer-v3": "medium", "peg-insert-side-v3": "medium", "bin-picking-v3": "medium",
          "pick-place-v3": "hard", "assembly-v3": "hard"}
STRIP_FRAMES = 6


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration, subprocess.SubprocessError):
        return platform.processor() or "unknown"


def mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def record_of(evaluations: list[dict], trainings: list[dict | None], backbone: dict | None, demos: int | None = None,
              budget: str = "equal_steps") -> dict:
    """One row of one task: its training seeds' evaluations on the same episodes, pooled. The interval is
    Wilson's with one training seed, the two-level bootstrap of seeds and episodes with more (seed_bootstrap)."""
    table = [e["successes"] for e in evaluations]
    k, n = sum(map(sum, table)), evaluations[0]["n_episodes"]
    policy, task = evaluations[0]["policy"], evaluations[0]["task"]
    if len(table) == 1:
        low, high = wilson(k, n)
        method = "wilson"
    else:
        boot = seed_bootstrap.interval(table, stream=f"{task}/{policy}/{budget}/{demos}")
        low, high, method = boot["ci_low"], boot["ci_high"], "two-level bootstrap (training seeds, then episodes)"
    trained = [t for t in trainings if t]
    return {"policy": policy, "task": task, "demos": demos, "budget": budget, "metric": "success_rate",
            "value": k / (n * len(table)), "ci_low": low, "ci_high": high, "interval": method, "n_episodes": n,
            "n_train_seeds": len(table) if trained else 0, "successes": k, "successes_per_seed": [sum(t) for t in table],
            "eval_s_per_episode": mean(e["eval_s_per_episode"] for e in evaluations), "evaluated_by": evaluations[0]["source"],
            "train_samples_per_s": mean(t.get("train_samples_per_s") for t in trained),
            "train_samples_per_s_per_seed": [t.get("train_samples_per_s") for t in trained],
            "train_steps": trained[0].get("train_steps") if trained else None,
            "optimizer_lr": trained[0].get("optimizer_lr") if trained else None,
            "train_wall_s": mean(t.get("train_wall_s") for t in trained),
            "load_average": [t.get("load_average") for t in trained],
            "backbone": backbone if trained and trained[0].get("encoder") else None}


def compare(task: str, a: str, b: str, ea: list[dict], eb: list[dict], stream: str) -> dict:
    """a minus b over the evaluation seeds both ran: the paired bootstrap and McNemar's p with one training
    seed each (bootstrap.paired_successes), the two-level paired bootstrap with more."""
    if len(ea) == 1 and len(eb) == 1:
        result = paired_successes(dict(zip(ea[0]["seeds"], ea[0]["successes"], strict=True)),
                                  dict(zip(eb[0]["seeds"], eb[0]["successes"], strict=True)))
        return {"task": task, "a": a, "b": b, **result, "p": result["mcnemar_p"], "test": "McNemar exact"}
    if any(e["seeds"] != ea[0]["seeds"] for e in ea + eb):
        raise ValueError(f"{task}: {a} and {b} were not all scored on the same evaluation seeds")
    result = seed_bootstrap.paired_difference([e["successes"] for e in ea], [e["successes"] for e in eb], stream=stream)
    return {"task": task, "a": a, "b": b, **result, "test": "two-level paired bootstrap"}


def comparisons(evaluations: dict[tuple, list[dict] | dict]) -> list[dict]:
    """Every pair of PAIRS that ran on a task, at each (demonstrations, budget); `evaluations` is keyed by
    (task, policy) or (task, demos, budget, policy), each a list of the training seeds' evaluations (expert and
    random, which do not train, under every (demos, budget) they are compared in)."""
    out = []
    keyed = {(k if len(k) == 4 else (k[0], None, "equal_steps", k[1])): (v if isinstance(v, list) else [v])
             for k, v in evaluations.items()}
    groups = sorted({k[:3] for k in keyed}, key=str)
    for task, demos, budget in groups:
        for a, b in PAIRS:
            ea, eb = keyed.get((task, demos, budget, a)), keyed.get((task, demos, budget, b))
            if ea and eb:
                out.append({**compare(task, a, b, ea, eb, stream=f"{task}/{a}-{b}/{budget}/{demos}"),
                            "demos": demos, "budget": budget})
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


def _order(r: dict) -> tuple:
    return (r["task"], r.get("demos") or 0, BUDGETS.index(r.get("budget", "equal_steps")),
            ORDER.index(r["policy"]) if r["policy"] in ORDER else 99)


def markdown(results: dict) -> str:
    lines = [f"# Closed-loop success in MetaWorld ({results['machine']['cpu']}, device {results['machine']['device']})", "",
             "Success rate on unseen env seeds, the same seeds for every row: Wilson 95% interval with one training "
             "seed, a two-level bootstrap (training seeds, then episodes) with more. Train samples/s: lerobot-train's own "
             "timers, the warm-up window dropped; load: the machine's 1-minute load average before and after training.", "",
             "| task | demos | budget | policy | success | 95% CI | episodes x seeds | lr | train steps | train samples/s | load | eval s/episode |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results["records"], key=_order):
        sps = "-" if r["train_samples_per_s"] is None else f"{r['train_samples_per_s']:.1f}"
        load = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in (x for x in r.get("load_average") or [] if x)) or "-"
        lr = "-" if r.get("optimizer_lr") is None else f"{r['optimizer_lr']:g}"
        lines.append(f"| {r['task']} | {r.get('demos') or '-'} | {r.get('budget', 'equal_steps')} | {r['policy']} | "
                     f"{_pct(r['value'])} ({r['successes']}/{r['n_episodes'] * max(1, r.get('n_train_seeds', 1))}) | "
                     f"[{_pct(r['ci_low'])}, {_pct(r['ci_high'])}] | {r['n_episodes']} x {r.get('n_train_seeds', 1) or '-'} | "
                     f"{lr} | {r['train_steps'] or '-'} | {sps} | {load} | {r['eval_s_per_episode']:.2f} |")
    lines += ["", "Paired over shared seeds (a minus b; 95% CI: the paired bootstrap over seeds with one training seed, "
              "the two-level paired bootstrap with more; p: McNemar exact, or the bootstrap's):", "",
              "| task | demos | budget | a | b | difference | 95% CI | p | test |", "|---|---|---|---|---|---|---|---|---|"]
    for c in results["comparisons"]:
        lines.append(f"| {c['task']} | {c.get('demos') or '-'} | {c.get('budget', 'equal_steps')} | {c['a']} | {c['b']} | "
                     f"{c['difference']:+.2f} | [{c['ci_low']:+.2f}, {c['ci_high']:+.2f}] | {c.get('p', c.get('mcnemar_p')):.3g} | "
                     f"{c.get('test', 'McNemar exact')} |")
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
