"""The one table of eq. (8)'s latents: which modalities each hides. The encoder, the processor step, the
objective, the extractors, the monitor and the diagnostics all read it (tests/lerobot_kepler/spec/
test_latents.py checks that no other module spells these sets out).

The scene `s` (object and goal positions, `observation.scene_state`) is optional: only an encoder built
with `scene_dim > 0` has scene tokens (`present`). For one without, hiding `s` blocks nothing, so every
latent of the table is the same function it was before the scene existed (z_v bit for bit).
"""

from __future__ import annotations

MODALITIES = ("v", "m", "e", "s")  # vision tokens, the motor grid, the end-effector block, the scene vector
SCENE = "s"  # the optional modality

# latent -> hidden modalities. z_v = z^(\{m, e, s}) is the exported, vision-only embedding: the scene is a
# training target like the body state, never an input of the exported latent.
HIDDEN: dict[str, tuple[str, ...]] = {
    "z": (),
    "z_hide_v": ("v",),
    "z_hide_m": ("m",),
    "z_hide_e": ("e",),
    "z_hide_s": ("s",),
    "z_v": ("m", "e", "s"),
}
Z_V = HIDDEN["z_v"]

# The latents a user exports (the `kepler_latent` processor step, `kepler-encode-dataset --latent`):
# z_state is the state-only latent, i.e. z with vision hidden.
EXPORTED: dict[str, tuple[str, ...]] = {"z_v": Z_V, "z": HIDDEN["z"], "z_state": HIDDEN["z_hide_v"]}

# The online latents the objective computes each step, keyed by the one modality hidden ("z": none).
ONLINE: dict[str, tuple[str, ...]] = {"z": HIDDEN["z"], **{k: HIDDEN[f"z_hide_{k}"] for k in MODALITIES}}


def present(scene: bool) -> tuple[str, ...]:
    """The modalities of an encoder with or without scene tokens, in MODALITIES order."""
    return MODALITIES if scene else tuple(k for k in MODALITIES if k != SCENE)


def variants(table: dict[str, tuple[str, ...]], modalities: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """The entries of `table` (HIDDEN, ONLINE) that differ from z for an encoder with `modalities`: an entry
    that hides only absent modalities (z_hide_s without a scene) is dropped."""
    return {name: hide for name, hide in table.items() if not hide or set(hide) & set(modalities)}
