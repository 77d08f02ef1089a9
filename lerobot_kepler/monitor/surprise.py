"""The surprise score: a trained encoder's own cross-modal prediction error on one frame (eq. (2)).

With vision and state in, two families of errors are scored, each by `Predictors.error` (squared
error / d in units of the target's variance, from the target moments saved with the heads):

    s_k        = || h_k(z^(\\k)) - sg[target_k] ||^2 / d     k in {v, m, e}: eq. (2), modality k hidden
    s_k_from_v = || h_k(z_v)     - sg[target_k] ||^2 / d     k in {m, e}: state predicted from the frame alone

`eq2` is the mean of the eq. (2) scores a frame has (the paper's surprise, the monitor's headline:
`HEADLINE`), and `combined` the mean of all the scores it has (this package's own score). The eq. (2) scores catch state that disagrees
with the rest of the state (a joint beyond its range) but not state that is self-consistent and merely
belongs to another scene: the ee stream carries the TCP pose, so h_m(z^(\\m)) can read the arm from the
swapped ee rows. The `_from_v` scores compare the state with what the camera shows, which is what a
scene swap breaks; they are the `export_terms` objective's training terms (training/objective.py).

A robot without a F/T sensor has no ee scores (NaN; they do not enter `combined`). Frames are scored
independently (a single-timestep encoder), so a stream is scored one frame at a time in constant
memory and gives exactly the batch scores.

    monitor = SurpriseMonitor.from_pretrained("out/pretrained_model")   # or the kepler-train folder
    scores = monitor.score({"rgb": images, **packet})                     # {score name: [B]}, see SCORES
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.model.predictors import Predictors, load_predictors, modality_targets
from lerobot_kepler.spec.latents import Z_V, present

# The monitor scores vision against the body state, the modalities every encoder has; a scene is no input
# of the monitored robot (an encoder trained with one hides it in z_v and the packet here carries none).
MODALITIES = present(scene=False)
STATE = tuple(k for k in Z_V if k in MODALITIES)  # the state modalities, which z_v hides (eq. (8))
CROSS = tuple(f"{k}_from_v" for k in STATE)
EQ2, COMBINED = "eq2", "combined"
AGGREGATES = (EQ2, COMBINED)  # means of the per-term scores above
HEADLINE = EQ2  # the paper's score; `combined` adds the *_from_v terms, which a `paper`-trained encoder's heads never saw on z_v
SCORES = (*MODALITIES, *CROSS, *AGGREGATES)
STATE_KEYS = ("motor", "motor_mask", "ee", "ee_mask")
PRETRAINED_DIR = "pretrained_model"  # where kepler-train exports the encoder inside its output folder


def encoder_folder(path: str | Path) -> Path:
    """A kepler-train output folder or its pretrained_model/ -> the folder holding config.json."""
    path = Path(path)
    if (path / "config.json").is_file():
        return path
    if (path / PRETRAINED_DIR / "config.json").is_file():
        return path / PRETRAINED_DIR
    raise FileNotFoundError(f"{path}: not a Kepler encoder folder (no config.json here or in {PRETRAINED_DIR}/)")


class SurpriseMonitor:
    """A frozen encoder + its predictor heads and EMA target, scoring frames by prediction error."""

    def __init__(self, encoder: KeplerEncoder, predictors: Predictors, name: str = "kepler"):
        self.encoder = encoder.eval().requires_grad_(False)
        self.predictors = predictors.to(encoder.device).eval().requires_grad_(False)
        self.name = name

    @classmethod
    def from_pretrained(cls, path: str | Path, map_location: str = "cpu") -> SurpriseMonitor:
        folder = encoder_folder(path)
        encoder = KeplerEncoder.from_pretrained(folder, map_location=map_location)
        return cls(encoder, load_predictors(folder, encoder.config), name=str(folder))

    def untrained(self, seed: int = 0) -> SurpriseMonitor:
        """The control: this monitor's backbone (the same module, so a frame's tokens serve both) and
        architecture, with the fuser and heads at their initialisation, the EMA target a copy of the
        fresh fuser (as training starts) and unit target moments (an untrained encoder has no statistics)."""
        encoder = copy.deepcopy(self.encoder, memo={id(self.encoder.backbone): self.encoder.backbone})
        trained = self.predictors
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            encoder.fuser = KeplerFuser(encoder.config).to(encoder.device)
            predictors = Predictors(encoder.config, trained.mode, trained.hidden_mult, trained.target_norm)
        predictors.target_fuser = copy.deepcopy(encoder.fuser)
        return SurpriseMonitor(encoder, predictors, name=f"untrained({self.name})")

    @property
    def device(self) -> torch.device:
        return self.encoder.device

    @torch.no_grad()
    def score(self, packet: dict) -> dict[str, np.ndarray]:
        """Packet with `rgb` [B, 3, H, W] or `vision_tokens` [B, N_v, D_v], and motor [B, (1,) 8, 3],
        motor_mask [B, 8, 3], ee [B, 13, 15], ee_mask [B, 13] -> {score name: [B] float64}."""
        if missing := [k for k in STATE_KEYS if k not in packet]:
            raise KeyError(f"the monitor scores vision against state; the packet lacks {missing}")
        dev = self.device
        streams = (self.encoder.vision_tokens(packet), *(packet[k].to(dev) for k in STATE_KEYS))
        streams = tuple(s.float() if s.is_floating_point() else s for s in streams)
        fuser = self.encoder.fuser
        ctx = fuser.embed(*streams)
        hides = [(k,) for k in MODALITIES] + [Z_V]
        latents = fuser.pool(ctx.tokens, torch.stack([fuser.attend_mask(ctx, h) for h in hides])).unbind(0)  # z^(\\k), z_v
        targets = modality_targets(self.predictors.target_fuser, streams, self.predictors.mode)
        pairs = [(k, k, latents[i]) for i, k in enumerate(MODALITIES)] + [(f"{k}_from_v", k, latents[-1]) for k in STATE]
        out = {}
        for name, k, latent in pairs:
            error = self.predictors.error(k, latent, targets[k]).double()
            present = ctx.modality(k)[1].any(1)
            out[name] = torch.where(present, error, torch.nan).cpu().numpy()
        # v is always present, so neither mean is ever all-NaN
        out[EQ2] = np.nanmean(np.stack([out[k] for k in MODALITIES]), axis=0)
        out[COMBINED] = np.nanmean(np.stack([out[name] for name, _, _ in pairs]), axis=0)
        return out

    def stream(self) -> StreamScorer:
        return StreamScorer(self)


class StreamScorer:
    """Scores one frame at a time (constant memory: nothing is kept between frames)."""

    def __init__(self, monitor: SurpriseMonitor):
        self.monitor = monitor

    def step(self, frame: dict) -> dict[str, float]:
        """One frame's packet without a batch axis (`rgb` [3, H, W] or `vision_tokens` [N_v, D_v], ...)."""
        batched = {k: torch.as_tensor(v)[None] for k, v in frame.items()}
        return {k: float(v[0]) for k, v in self.monitor.score(batched).items()}
