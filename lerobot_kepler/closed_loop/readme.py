"""The closed-loop tables, rendered from a study's results.json (never typed by hand).

The docs hold them between `<!-- closed-loop: PATH -->` and `<!-- /closed-loop -->`, PATH a committed
results.json; docs/render.py renders the block with `readme_section` and tests/docs/test_rendered_pages.py
checks it. The study also writes the tables to DIR/readme_section.md. Reads results of every version:
records without demonstration counts, budgets or training seeds are one-seed, equal-steps rows.
"""

from __future__ import annotations

from lerobot_kepler.closed_loop.probe import BASELINE, FEATURES, RESULTS_KEY
from lerobot_kepler.closed_loop.report import BUDGETS, GROUPS, ORDER

SETTINGS = ("demos", "train_steps", "episode_length", "size", "batch_size", "backbone_epochs", "encoder_epochs")


def _pct(x) -> str:
    return "n/a" if x is None or x != x else f"{100 * x:.0f}"


def _cell(r: dict) -> str:
    return f"{_pct(r['value'])}% [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]"


def _rows(records: list[dict], demos, budget) -> list[dict]:
    return [r for r in records if r.get("demos") == demos and r.get("budget", "equal_steps") == budget]


def _main(results: dict) -> tuple[object, str]:
    """The table's (demonstration count, budget): the largest count, the first budget the study ran."""
    records = results["records"]
    demos = max((r.get("demos") for r in records if r.get("demos") is not None), default=None)
    budgets = [b for b in BUDGETS if any(r.get("budget", "equal_steps") == b for r in records)]
    return demos, budgets[0] if budgets else "equal_steps"


def _short(task: str) -> str:
    return task.removesuffix("-v3")


def readme_section(results: dict) -> str:
    records, tasks = results["records"], results["config"]["tasks"]
    demos, budget = _main(results)
    main = _rows(records, demos, budget)
    policies = [p for p in ORDER if any(r["policy"] == p for r in main)]
    seeds = sorted({r.get("n_train_seeds", 1) for r in main if r["policy"] not in ("expert", "random")})
    episodes = sorted({r["n_episodes"] for r in main})
    lines = [f"Success rate (%) and 95% interval, {'/'.join(map(str, episodes))} episodes per row on unseen seeds, "
             f"{'/'.join(map(str, seeds))} training seed{'s' if seeds and seeds[-1] > 1 else ''} per trained row "
             f"({budget.replace('_', ' ')}{f', {demos} demonstrations' if demos else ''}); Wilson with one seed, "
             "a two-level bootstrap (training seeds, then episodes) with more:", "",
             "| task (group) | " + " | ".join(policies) + " |", "|---" * (len(policies) + 1) + "|"]
    for task in tasks:
        cells = {r["policy"]: r for r in main if r["task"] == task}
        if cells:
            group = f" ({GROUPS[task]})" if task in GROUPS else ""
            lines.append(f"| {task}{group} | " + " | ".join(_cell(cells[p]) if p in cells else "-" for p in policies) + " |")
    pairs = [c for c in results["comparisons"] if c.get("demos") == demos and c.get("budget", "equal_steps") == budget
             and "random" not in (c["a"], c["b"])]
    if pairs:
        lines += ["", "Paired over the shared evaluation seeds (a minus b, 95% interval; p: McNemar exact with one training "
                  "seed each, the two-level paired bootstrap's with more):", "",
                  "| task | a − b | difference | 95% CI | p |", "|---|---|---|---|---|"]
        for c in sorted(pairs, key=lambda c: (tasks.index(c["task"]) if c["task"] in tasks else 99, c["a"], c["b"])):
            p = c.get("p", c.get("mcnemar_p"))
            lines.append(f"| {_short(c['task'])} | {c['a']} − {c['b']} | {c['difference']:+.2f} | "
                         f"[{c['ci_low']:+.2f}, {c['ci_high']:+.2f}] | {p:.2g} |")
    wall = _rows(records, demos, "wall_clock")
    if wall:
        lines += ["", f"Equal training wall-clock ({results['config'].get('wall_clock_budget'):g} s of lerobot-train's timed steps "
                  "per row: the steps each row's measured samples/s buys):", "",
                  "| task | policy | samples/s | steps | success |", "|---|---|---|---|---|"]
        for r in sorted(wall, key=lambda r: (tasks.index(r["task"]), ORDER.index(r["policy"]))):
            if r["policy"] in ("expert", "random"):
                continue
            sps = results.get("wall_clock", {}).get(r["task"], {}).get(r["policy"], {}).get("samples_per_s")
            lines.append(f"| {_short(r['task'])} | {r['policy']} | {'-' if sps is None else f'{sps:.1f}'} | {r['train_steps']} | "
                         f"{_cell(r)} |")
    counts = sorted({r["demos"] for r in records if r.get("demos") is not None})
    if len(counts) > 1:
        lines += ["", f"Success against demonstrations ({budget.replace('_', ' ')}):", "",
                  "| task | policy | " + " | ".join(f"{n} demos" for n in counts) + " |", "|---" * (len(counts) + 2) + "|"]
        for task in tasks:
            for p in policies:
                if p in ("expert", "random"):
                    continue
                at = {r["demos"]: r for r in records if r["task"] == task and r["policy"] == p
                      and r.get("budget", "equal_steps") == budget}
                if len(at) > 1:
                    lines.append(f"| {_short(task)} | {p} | " + " | ".join(_cell(at[n]) if n in at else "-" for n in counts) + " |")
    return "\n".join(lines + probe_table(results) + settings(results)) + "\n"


def _r2(x) -> str:
    return "n/a" if x is None or x != x else f"{x:.2f}"


def _signed(x) -> str:
    return "n/a" if x is None or x != x else f"{x:+.2f}"


def probe_table(results: dict) -> list[str]:
    """Per task and target, the held-out R^2 of each feature's linear read-out of the scene and each feature
    minus raw pixels (closed_loop.probe), where results.json has the probe."""
    probes, tasks = results.get(RESULTS_KEY) or {}, results["config"]["tasks"]
    if not probes:
        return []
    names = [f for f in FEATURES if any(s["feature"] == f for p in probes.values() for s in p["scores"])]
    others = [f for f in names if f != BASELINE]
    held = sorted({p["n_held_out_episodes"] for p in probes.values()})
    lines = ["", "Do the features read the scene? Held-out R^2 of a ridge read-out of the object's and the goal's position "
             "(penalty by GroupKFold cross-validation on the train episodes), 95% cluster-bootstrap interval over "
             f"{'/'.join(map(str, held))} held-out demonstration episodes; the differences are paired on the same resamples:", "",
             "| task | target | " + " | ".join(names) + " | " + " | ".join(f"{f} − {BASELINE}" for f in others) + " |",
             "|---" * (2 + len(names) + len(others)) + "|"]
    for task in sorted(probes, key=lambda t: tasks.index(t) if t in tasks else 99):
        result = probes[task]
        for target in dict.fromkeys(s["target"] for s in result["scores"]):
            score = {s["feature"]: s for s in result["scores"] if s["target"] == target}
            diff = {d["a"]: d for d in result["differences"] if d["target"] == target}
            cells = [f"{_r2(score[f]['r2'])} [{_r2(score[f]['ci_low'])}, {_r2(score[f]['ci_high'])}]" if f in score else "-"
                     for f in names]
            cells += [f"{_signed(diff[f]['difference'])} [{_signed(diff[f]['ci_low'])}, {_signed(diff[f]['ci_high'])}]"
                      if f in diff else "-" for f in others]
            lines.append(f"| {_short(task)} | {target} | " + " | ".join(cells) + " |")
    return lines


def settings(results: dict) -> list[str]:
    """The study's settings and machine, one paragraph, where results.json records them."""
    cfg, machine = results["config"], results.get("machine")
    if machine is None or "eval_seed" not in cfg:
        return []
    text = ", ".join(f"{key.replace('_', ' ')} {cfg[key]}" for key in SETTINGS if key in cfg)
    if cfg.get("kepler_train_args"):
        text += ", kepler-train args `" + " ".join(cfg["kepler_train_args"]) + "`"
    expert = [d["expert_success_rate"] for d in results.get("demos", {}).values()]
    if expert:
        text += f"; the expert's demonstrations succeeded at {_pct(min(expert))}% or more"
    return ["", f"Evaluation env seeds from {cfg['eval_seed']}; {text}; {machine['cpu']}, {machine['cpus']} cores, "
            f"device {machine['device']}."]

