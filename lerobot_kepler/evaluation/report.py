"""report.md + results.json (+ figures) from one list of records.

Every number in the Markdown is read from a record by `cell`, and the same records are dumped to
results.json (each with its display `label`, so a table can be rendered again from results.json
alone: `labels_of`), so the two cannot disagree. Cells show "value +- std" (training seeds) when a record
has several seeds, else "value +- se" (cluster bootstrap), as in the paper's tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .extractors.pca import pca_width
from .experiments import CONTROL, MAIN_ENCODER, OBJECTIVE_ROLES, SHUFFLED, main_features

# Default labels. A backbone's provenance is not known from a feature name, so the frozen-backbone
# defaults never say "pretrained"; `probe` passes each extractor's own label (extractors.backbone_label:
# "PT-ViT (random-init ViT)", "PT-ViT (self-pretrained LeJEPA ViT (...))") to `write`.
LABELS = {MAIN_ENCODER: "Kepler z_v", CONTROL: "vision-only control (z_v^vo)", "linhead": "ViT + finetuned linear head",
          "ptvit": "PT-ViT (frozen backbone)", "pixels": "raw pixels (24x24)",
          "kepler.z": "full-context z", "kepler.z_state": "state-only latent"}
ONE_DECIMAL = {"rankme", "r_lda"}
# Main-table rows: the floor (pixels) first, then frozen backbones, then the encoders they feed.
ROW_ORDER = ("pixels", "ptvit", "pca", "linhead", MAIN_ENCODER, CONTROL)


def label(feature: str, labels: dict | None = None) -> str:
    """A feature's display name; a paired difference "a - b" is labelled part by part."""
    if " - " in feature:
        return " − ".join(label(part, labels) for part in feature.split(" - "))
    role, dot, rest = feature.partition(".")
    if role.endswith(SHUFFLED):  # a role's weight-shuffled control is labelled after the role
        return f"{label(role.removesuffix(SHUFFLED) + dot + rest, labels)} (weight-shuffled)"
    known = {**LABELS, **(labels or {})}
    if feature not in known and pca_width(feature):
        return f"PCA-{pca_width(feature)} of PT-ViT"
    return known.get(feature, feature)


def _row_rank(feature: str) -> tuple:
    ranks = [i for i, prefix in enumerate(ROW_ORDER) if feature.startswith(prefix)]
    return (ranks[0] if ranks else len(ROW_ORDER), feature)


def _num(value: float, metric: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "nan"
    return f"{value:.1f}" if metric in ONE_DECIMAL else f"{value:.3f}"


def cell(rec: dict | None) -> str:
    """One table cell from one record."""
    if rec is None:
        return "---"
    text = _num(rec["value"], rec["metric"])
    spread = rec.get("std", rec.get("se"))
    if spread is not None and math.isfinite(spread):
        text += f" ± {_num(spread, rec['metric'])}"
    return text


def find(records, **match) -> dict | None:
    """The record whose fields equal `match` (fields given as None must be absent)."""
    for r in records:
        if all(r.get(k) == v for k, v in match.items()):
            return r
    return None


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def _robots(records) -> list[str]:
    names = sorted({r["robot"] for r in records} - {"all"})
    return (["all"] if any(r["robot"] == "all" for r in records) else []) + names


def _targets(records, experiment) -> list[str]:
    found = {r["target"] for r in records if r["experiment"] == experiment and r["metric"] == "r2"}
    order = ["motor", "ee", "force", "pose", "force_perp_pose"]
    return [t for t in order if t in found] + sorted(found - set(order))


def main_table_markdown(records: list[dict], robot: str | None = None, labels: dict | None = None,
                        targets: list[str] | None = None) -> str:
    """The paper's main table (feature, dim, RankMe, ridge R^2 per target) for `robot` (default:
    the mean over robots, "all", when present, else the first robot); `targets` default to those of
    the main experiment."""
    main = [r for r in records if r.get("experiment") in ("main", "force")]
    robot = robot or _robots(main)[0]
    feats = sorted(main_features({r["feature"] for r in main if r["metric"] == "r2" and r["experiment"] == "main"}),
                   key=_row_rank)
    targets = targets or _targets(main, "main")
    rows = []
    for f in feats:
        rank = find(main, feature=f, robot=robot, metric="rankme")
        dim = find(main, feature=f, metric="rankme")
        rows.append([label(f, labels), str(dim["dim"]) if dim else "---", cell(rank)]
                    + [cell(find(main, feature=f, robot=robot, metric="r2", target=t, probe="ridge")) for t in targets])
    return f"robot: {robot}\n\n" + _table(["feature", "dim", "RankMe"] + [f"{t} R²" for t in targets], rows)


def objective_table_markdown(records: list[dict], labels: dict | None = None, robot: str = "all") -> str:
    """The objective comparison (kepler-probe --experiments objective): z_v of each role on `robot`
    (default the robot mean, "all"): ridge R^2 per target, d_corr per target, RankMe; then the paired
    differences."""
    recs = [r for r in records if r.get("experiment") == "objective"]
    where = "the robot mean" if robot == "all" else robot
    return (objective_scores_markdown(recs, labels, robot) + f"\nPaired cluster bootstrap on {where} (a minus b; the arms "
            "differ only in the named factor):\n\n" + paired_table_markdown(recs, labels, robot=robot))


def objective_scores_markdown(records: list[dict], labels: dict | None = None, robot: str = "all") -> str:
    """The objective comparison's scores on `robot`: one row per feature (ridge R^2 per target, d_corr
    per target where the probe reports it, RankMe)."""
    recs = [r for r in records if r.get("experiment") == "objective"]
    feats = sorted({r["feature"] for r in recs if r["metric"] == "r2" and r["robot"] == robot},
                   key=lambda f: (_role_rank(f.replace(SHUFFLED, "")), SHUFFLED in f, f != "ptvit", f))  # a set: ties by name
    targets = _targets(recs, "objective")
    dcorr = [t for t in targets if find(recs, metric="dcorr", target=t, robot=robot)]
    rows = [[label(f, labels)] + [cell(find(recs, feature=f, robot=robot, metric="r2", target=t)) for t in targets]
            + [cell(find(recs, feature=f, robot=robot, metric="dcorr", target=t)) for t in dcorr]
            + [cell(find(recs, feature=f, robot=robot, metric="rankme"))] for f in feats]
    header = ["z_v of"] + [f"{t} R²" for t in targets] + [f"d_corr {t}" for t in dcorr] + ["RankMe"]
    return _table(header, rows)


def paired_table_markdown(records: list[dict], labels: dict | None = None, targets=None, robot: str = "all") -> str:
    """The paired differences on `robot` (default the robot mean, "all"): "a − b", the factor the two
    arms differ in, target, difference, 95% CI, p, of `records`, optionally of `targets` only."""
    diffs = [r for r in records if r["metric"] == "r2_diff" and r["robot"] == robot and (targets is None or r["target"] in targets)]
    rows = [[label(r["feature"], labels), _factor(r), r["target"], _num(r["value"], "r2"),
             f"[{_num(r.get('ci_low'), 'r2')}, {_num(r.get('ci_high'), 'r2')}]", _num(r.get("p"), "r2")] for r in diffs]
    return _table(["a − b", "differs only in", "target", "difference", "95% CI", "p"], rows)


def _factor(rec: dict) -> str:
    """The factor a paired record names; an unmatched pair says so and names what else differs."""
    text = rec.get("factor", "")
    if rec.get("matched") is False:
        text = f"UNMATCHED ({text}; also {rec.get('unmatched_settings', '?')})"
    return text


def _role_rank(feature: str) -> int:
    role = feature.split(".")[0]
    return OBJECTIVE_ROLES.index(role) if role in OBJECTIVE_ROLES else len(OBJECTIVE_ROLES)


def _per_robot(records, experiment, metric="r2", probe="ridge", labels=None) -> str:
    recs = [r for r in records if r["experiment"] == experiment and r["metric"] == metric and r.get("probe", probe) == probe]
    feats = sorted({r["feature"] for r in recs}, key=lambda f: (main_features([f]) == [], f))
    targets = _targets(records, experiment) if metric == "r2" else sorted({r["target"] for r in recs})
    header = ["robot"] + [f"{label(f, labels)} {t}".removesuffix(" none") for t in targets for f in feats]
    rows = [[robot] + [cell(find(recs, feature=f, robot=robot, target=t, fit_on=None)) for t in targets for f in feats]
            for robot in _robots(recs)]
    return _table(header, rows)


def _listing(records, experiment, metrics, extra=(), labels=None) -> str:
    recs = [r for r in records if r["experiment"] == experiment and r["metric"] in metrics]
    rows = [[label(r["feature"], labels), r["target"], r["robot"], r["metric"], r.get("probe", ""),
             cell(r)] + [_num(r[k], r["metric"]) if isinstance(r.get(k), float) else str(r.get(k, "")) for k in extra]
            for r in recs]
    return _table(["feature", "target", "robot", "metric", "probe", "value"] + list(extra), rows)


def _matrix(records) -> str:
    recs = [r for r in records if r["experiment"] == "matrix"]
    evals = sorted({r["robot"] for r in recs})
    out = ""
    for t in _targets(records, "matrix"):
        rows = [[f"{tr} spec"] + [cell(find(recs, train_robot=tr, robot=ev, target=t)) for ev in evals]
                for tr in sorted({r["train_robot"] for r in recs})]
        out += f"\n{t}\n\n" + _table(["train ↓ / eval →"] + evals, rows)
    return out


def render(records: list[dict], notes=(), figures=(), labels: dict | None = None) -> str:
    present = {r["experiment"] for r in records}
    parts = ["# Kepler probe report\n", "Ridge probes (standardised features, alpha 10) fit on train rows, R² on held-out rows; "
             "± is the std over training seeds where a feature has several, else the cluster-bootstrap SE over held-out groups "
             "(replicate count in the notes). Every number here is a record of results.json.\n"]
    if "main" in present:
        parts += ["## Main table\n", main_table_markdown(records, labels=labels), "\n## Per-embodiment break-out\n",
                  _per_robot(records, "main", labels=labels), "\n## RankMe per robot\n",
                  _per_robot(records, "main", "rankme", labels=labels), "\n## Paired cluster bootstrap (a minus b)\n",
                  _listing(records, "main", {"r2_diff"}, ("ci_low", "ci_high", "p", "factor"), labels),
                  "\n## Gripper classification\n", _listing(records, "main", {"accuracy", "auroc"}, labels=labels)]
    sections = [("geometry", "Latent organisation (d_corr, R_LDA, alignment, uniformity)",
                 lambda: _listing(records, "geometry", {"dcorr", "r_lda", "alignment", "uniformity"}, labels=labels)),
                ("storage", "Storage check (full-context z)", lambda: _listing(records, "storage", {"r2"})),
                ("probe_transfer", "Probe transfer (fit on z, evaluate on z_v)",
                 lambda: _listing(records, "probe_transfer", {"r2"}, ("fit_on",))),
                ("force", "Force isolated from pose", lambda: _per_robot(records, "force", labels=labels)
                 + "\n" + _listing(records, "force", {"r2_diff"}, ("p", "test"), labels)),
                ("matrix", "Specialist transfer matrix", lambda: _matrix(records)),
                ("loro", "Leave-one-robot-out (zero-shot)", lambda: _listing(records, "loro", {"r2"})),
                ("matched", "Data-budget-matched encoder", lambda: _listing(records, "matched", {"r2"})),
                ("mlp", "Read-outs: ridge, MLP 2 x 512 trained to convergence (mlp), early-stopped (mlp_es)",
                 lambda: _listing(records, "mlp", {"r2"}, labels=labels)),
                ("objective", "Objective comparison (z_v, robot mean)", lambda: objective_table_markdown(records, labels)),
                ("sigreg_ablation", "Joint-SIGReg ablation (kepler vs nojsig: the same recipe without SIGReg(z))",
                 lambda: _listing(records, "sigreg_ablation", {"r2", "rankme"}, labels=labels) + "\n"
                 + paired_table_markdown([r for r in records if r["experiment"] == "sigreg_ablation"], labels)),
                ("triplet", "Triplet accuracy (positive: the same scene's nearest tick; target = negative tier; chance 0.5)",
                 lambda: _listing(records, "triplet", {"triplet_acc"}, ("n_triplets",), labels)),
                ("retrieval", "State retrieval (held-out frames ranked by their ridge-predicted state; target = the state)",
                 lambda: _listing(records, "retrieval", {"recall@1", "recall@10"}, ("pool", "chance"), labels))]
    for name, title, build in sections:
        if name in present:
            parts += [f"\n## {title}\n", build()]
    if figures:
        parts += ["\n## Figures\n"] + [f"![{Path(f).stem}]({Path(f).name})\n" for f in figures]
    if notes:
        parts += ["\n## Notes\n"] + [f"- {n}\n" for n in notes]
    return "\n".join(parts)


def labels_of(records: list[dict]) -> dict:
    """{feature: label} as `write` stored them in the records (results.json -> the same tables)."""
    return {r["feature"]: r["label"] for r in records if "label" in r}


def write(out: str | Path, records: list[dict], robots=None, notes=(), labels: dict | None = None) -> tuple[Path, Path]:
    """Write results.json and report.md (and figures when `robots` rows are given); `labels` name
    features in the Markdown ({feature: label}, over LABELS) and are stored in each record as `label`."""
    for r in records:
        r["label"] = label(r["feature"], labels)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if robots:
        from .figures import make_figures

        figures = make_figures(out, records, robots)
    results = out / "results.json"
    results.write_text(json.dumps(records, indent=1, allow_nan=True) + "\n")
    md = out / "report.md"
    md.write_text(render(records, notes, figures, labels))
    return results, md
