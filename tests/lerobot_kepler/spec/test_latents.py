"""One table says which modalities each latent hides: every reader uses it, and no module restates a set."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig
from lerobot_kepler.spec.latents import EXPORTED, HIDDEN, MODALITIES, ONLINE, SCENE, Z_V, present, variants

from ... import tolerances as tol

ROOT = Path(__file__).resolve().parents[3]
# A hidden set written out as a literal tuple of modality names, e.g. ("m", "e") or ("v",).
LITERAL_SET = re.compile(r"""\(\s*["'][vmes]["']\s*(,\s*["'][vmes]["']\s*)*,?\s*\)""")


def test_the_table_is_consistent_with_eq_8():
    assert set(Z_V) == set(MODALITIES) - {"v"} and SCENE in Z_V  # z_v: vision only, the scene hidden too
    assert HIDDEN["z"] == () and all(set(h) <= set(MODALITIES) for h in HIDDEN.values())
    assert EXPORTED["z_state"] == HIDDEN["z_hide_v"] == ONLINE["v"]
    assert set(ONLINE) == {"z", *MODALITIES}


def test_without_a_scene_the_table_is_the_three_modality_one():
    assert present(scene=False) == ("v", "m", "e") and present(scene=True) == MODALITIES
    assert list(variants(HIDDEN, present(False))) == ["z", "z_hide_v", "z_hide_m", "z_hide_e", "z_v"]
    assert list(variants(ONLINE, present(False))) == ["z", "v", "m", "e"]
    assert variants(HIDDEN, present(True)) == HIDDEN


def test_no_module_outside_the_table_spells_out_a_hidden_set():
    offenders = []
    for tree in ("lerobot_kepler", "converters", "policies_stub", "examples", "bench"):
        for path in (ROOT / tree).rglob("*.py"):
            if path.name == "latents.py" and path.parent.name == "spec":
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if LITERAL_SET.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_the_encoder_returns_every_latent_of_the_table_and_z_v_is_its_hidden_set():
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64)).eval()
    tokens = torch.randn(2, encoder.backbone.num_tokens, encoder.backbone.vision_dim)
    latents = encoder.latents({"vision_tokens": tokens})
    assert list(latents) == list(variants(HIDDEN, encoder.fuser.modalities))
    z_v = encoder.encode({"vision_tokens": tokens}, hide=Z_V)  # one attention against the batched five
    torch.testing.assert_close(latents["z_v"], z_v, rtol=0, atol=tol.encoder_outputs(z_v.abs().max(), encoder, images=False))
