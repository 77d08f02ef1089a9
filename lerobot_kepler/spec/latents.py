"""The one table of eq. (8)'s latents: which modalities each hides. The encoder, the processor step, the
objective, the extractors, the monitor and the diagnostics all read it (tests/lerobot_kepler/spec/
test_latents.py checks that no other module spells these sets out)."""

from __future__ import annotations

MODALITIES = ("v", "m", "e")  # vision tokens, the motor grid, the end-effector block

# latent -> hidden modalities. z_v = z^(\{m, e}) is the exported, vision-only embedding.
HIDDEN: dict[str, tuple[str, ...]] = {
    "z": (),
    "z_hide_v": ("v",),
    "z_hide_m": ("m",),
    "z_hide_e": ("e",),
    "z_v": ("m", "e"),
}
Z_V = HIDDEN["z_v"]

# The latents a user exports (the `kepler_latent` processor step, `kepler-encode-dataset --latent`):
# z_state is the state-only latent, i.e. z with vision hidden.
EXPORTED: dict[str, tuple[str, ...]] = {"z_v": Z_V, "z": HIDDEN["z"], "z_state": HIDDEN["z_hide_v"]}

# The online latents the objective computes each step, keyed by the one modality hidden ("z": none).
ONLINE: dict[str, tuple[str, ...]] = {"z": HIDDEN["z"], **{k: HIDDEN[f"z_hide_{k}"] for k in MODALITIES}}
