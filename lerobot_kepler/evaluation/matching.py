"""Matched arms: the training settings in which two encoders differ, read from their train_config.json.

A comparison "a − b" is a claim about one factor (state seen in training, the objective, the joint
SIGReg term, ...) only when the two runs were trained the same way in everything else: same epochs,
seed, batch, backbone and its weights, objective settings. `differences` lists every setting that
differs; `matched(a, b, factor)` says whether the factor's settings are the only ones.

The settings that do not change the weights are left out (`spec.run_config.NON_RESULT_FIELDS`, the ones
the trainers leave out of their checkpoint fingerprint: where the run wrote its files, progress bars,
resuming, checkpoint spacing).
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.spec.run_config import NON_RESULT_FIELDS, TRAIN_CONFIG

# The settings each named factor is allowed to change (flattened names, see `flatten`).
FACTORS = {
    "state in training": {"variant"},  # fused vs vision_only: the state streams masked in every step
    "vision-only objective": {"variant"},  # vision_only (masked eq. (2)) vs vision_only_views (LeJEPA multi-view)
    "objective": {"objective.*"},
    "joint SIGReg": {"objective.joint_sigreg"},
    "training seed": {"seed"},
}


def train_config(encoder_dir: str | Path) -> dict | None:
    """The train_config.json of a kepler-train run, given its folder or its pretrained_model/ (links
    resolved); None when the encoder was not made by kepler-train."""
    folder = Path(encoder_dir).resolve()
    for candidate in (folder / TRAIN_CONFIG, folder.parent / TRAIN_CONFIG):
        if candidate.is_file():
            return json.loads(candidate.read_text())
    return None


def flatten(config: dict, prefix: str = "") -> dict:
    """{"objective": {"name": "paper"}} -> {"objective.name": "paper"} (lists kept as values)."""
    out = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def differences(a: dict, b: dict) -> dict[str, tuple]:
    """Every weight-changing setting in which runs a and b differ: {flattened name: (a's, b's)}
    (a setting only one run has counts, with None for the other)."""
    fa, fb = ({k: v for k, v in flatten(c).items() if k.split(".")[0] not in NON_RESULT_FIELDS} for c in (a, b))
    return {k: (fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)}


def _allowed(name: str, factor: str) -> bool:
    return any(name == f or (f.endswith(".*") and name.startswith(f[:-1])) for f in FACTORS[factor])


def matched(a: dict, b: dict, factor: str) -> tuple[bool, dict[str, tuple]]:
    """(whether a and b differ in `factor`'s settings only, the differences outside them)."""
    if factor not in FACTORS:
        raise ValueError(f"unknown factor {factor!r}; choose from {sorted(FACTORS)}")
    other = {k: v for k, v in differences(a, b).items() if not _allowed(k, factor)}
    return not other, other


def describe(diffs: dict[str, tuple]) -> str:
    """One line: "epochs 20 vs 6; objective.name export_terms vs paper" ("none" when empty)."""
    return "; ".join(f"{k} {va} vs {vb}" for k, (va, vb) in diffs.items()) or "none"
