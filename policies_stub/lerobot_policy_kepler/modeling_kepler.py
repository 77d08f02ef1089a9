"""`KeplerPolicy`: a small action head on the frozen Kepler encoder, trained with L1 on the non-padded steps.

head="mlp":
    z_v = KeplerEncoder.encode_images(frame)                 # [B, d], frozen (eq. (1): motor and ee hidden)
    x   = [LayerNorm(z_v), observation.state]                # state optional, normalised by the preprocessor
    a   = MLP(x).view(B, chunk_size, action_dim)
head="tokens" (token_head.py):
    T   = batch[tokens_key] or KeplerEncoder.encode_tokens(frame)   # [B, M, d], frozen; z_v = T.mean(1)
    a   = TokenHead(T, observation.state)                    # [B, chunk_size, action_dim]

Checkpoints are self-contained: `model.safetensors` holds the head *and* the frozen encoder, and
`config.json` records the encoder's config. A policy built from scratch loads the encoder once from
`config.encoder_path`; `from_pretrained` builds an encoder skeleton from `config.encoder_config` (no
download, no backbone weights fetched) and fills every weight from the checkpoint, strictly.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_kepler.model import hub
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.modeling_kepler import KeplerEncoder

from .configuration_kepler import KeplerConfig
from .token_head import TokenHead


class KeplerPolicy(PreTrainedPolicy):
    config_class = KeplerConfig
    name = "kepler"

    def __init__(self, config: KeplerConfig, *, encoder_from_checkpoint: bool = False, **kwargs):
        """`kwargs` (dataset_stats, dataset_meta from `make_policy`) are unused: normalisation lives in
        the preprocessor. `encoder_from_checkpoint` is set by `from_pretrained` only."""
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.encoder = _build_frozen_encoder(config, encoder_from_checkpoint)

        state_dim = config.input_features[OBS_STATE].shape[0] if config.use_state else 0
        self.action_dim = config.output_features[ACTION].shape[0]
        if config.head == "tokens":
            self.head = self._token_head(state_dim)
        else:
            self.head = self._mlp_head(state_dim)
        self.reset()

    def _mlp_head(self, state_dim: int) -> nn.Sequential:
        config, latent_dim = self.config, self.encoder.config.dim
        self.latent_norm = nn.LayerNorm(latent_dim)
        layers: list[nn.Module] = []
        width = latent_dim + state_dim
        for _ in range(config.num_hidden_layers):
            layers += [nn.Linear(width, config.hidden_dim), nn.GELU(), nn.Dropout(config.dropout)]
            width = config.hidden_dim
        layers.append(nn.Linear(width, config.chunk_size * self.action_dim))
        return nn.Sequential(*layers)

    def _token_head(self, state_dim: int) -> TokenHead:
        config, shape = self.config, (self.encoder.config.num_queries, self.encoder.config.dim)
        column = config.input_features.get(config.tokens_key)
        if column is not None and tuple(column.shape) != shape:
            raise ValueError(f"kepler policy: {config.tokens_key!r} has shape {tuple(column.shape)} but the encoder "
                             f"gives [M, d] = {list(shape)}; encode the dataset with --policy.encoder_path's encoder")
        return TokenHead(num_tokens=shape[0], token_dim=shape[1], state_dim=state_dim, action_dim=self.action_dim,
                         chunk_size=config.chunk_size, dim_model=config.dim_model, n_heads=config.n_heads,
                         n_decoder_layers=config.n_decoder_layers, dim_feedforward=config.dim_feedforward,
                         dropout=config.dropout)

    # ---- LeRobot policy API ---------------------------------------------------------------------
    def get_optim_params(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]  # the head only: the encoder is frozen

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque([], maxlen=self.config.n_action_steps)

    def train(self, mode: bool = True) -> KeplerPolicy:
        """The encoder stays in eval mode (frozen features), whatever the head does."""
        super().train(mode)
        self.encoder.eval()
        return self

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """L1 between predicted and target chunks [B, chunk_size, action_dim], padded steps excluded."""
        pred = self._predict(batch)
        target = batch[ACTION]
        if target.ndim == 2:  # a dataset without action chunking (chunk_size=1)
            target = target[:, None]
        valid = ~batch["action_is_pad"] if "action_is_pad" in batch else torch.ones(target.shape[:2], dtype=torch.bool, device=target.device)
        per_step = F.l1_loss(pred, target, reduction="none").mean(-1)  # [B, chunk_size]
        loss = (per_step * valid).sum() / valid.sum().clamp(min=1)
        return loss, {"l1_loss": loss.item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """[B, chunk_size, action_dim] (normalised actions; the postprocessor unnormalises)."""
        self.eval()
        return self._predict(batch)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action [B, action_dim]; a new chunk is predicted every n_action_steps calls."""
        self.eval()
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()

    # ---- model ----------------------------------------------------------------------------------
    def _predict(self, batch: dict[str, Tensor]) -> Tensor:
        if self.config.head == "tokens":
            return self.head(self._tokens(batch), batch[OBS_STATE] if self.config.use_state else None)
        with torch.no_grad():
            z_v = self.encoder.encode_images(batch[self.config.camera_key])
        features = [self.latent_norm(z_v)]
        if self.config.use_state:
            features.append(batch[OBS_STATE].to(z_v.dtype))
        out = self.head(torch.cat(features, dim=-1))
        return out.view(out.shape[0], self.config.chunk_size, self.action_dim)

    def _tokens(self, batch: dict[str, Tensor]) -> Tensor:
        """[B, M, d]: the batch's precomputed tokens (a dataset column, or a processor step at evaluation)
        where it carries them, else computed here from the camera. So a policy trained on the column also
        runs on a camera-only env: both are the encoder's `encode_tokens` of the same frame."""
        if self.config.tokens_key in batch:
            return batch[self.config.tokens_key]
        if self.config.camera_key not in batch:
            raise KeyError(f"kepler policy: the batch has neither {self.config.tokens_key!r} nor {self.config.camera_key!r}")
        with torch.no_grad():
            return self.encoder.encode_tokens(batch[self.config.camera_key])

    # ---- checkpoints ----------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs) -> KeplerPolicy:
        """LeRobot's loader, with the encoder rebuilt from the saved config instead of `encoder_path`."""
        return super().from_pretrained(pretrained_name_or_path, encoder_from_checkpoint=True, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: KeplerPolicy, model_file: str, map_location: str, strict: bool) -> KeplerPolicy:
        """Strict whatever LeRobot passes: a missing encoder or head weight would silently leave random
        values (LeRobot only logs missing keys); the error names the file and the keys."""
        hub.load_weights_strict(model, Path(model_file))
        return model


def _build_frozen_encoder(config: KeplerConfig, from_checkpoint: bool) -> KeplerEncoder:
    if from_checkpoint:
        if config.encoder_config is None:
            raise ValueError("kepler policy checkpoint: config.json has no encoder_config; re-save the policy")
        # Weights come from the policy's model.safetensors; loading backbone weights here would be wasted.
        encoder = KeplerEncoder(KeplerEncoderConfig.from_dict(config.encoder_config, source="policy config.json"), load_backbone_weights=False)
    else:
        if not config.encoder_path:
            raise ValueError("kepler policy: set --policy.encoder_path to a Kepler encoder folder or hub repo id")
        encoder = KeplerEncoder.from_pretrained(config.encoder_path, revision=config.encoder_revision)
        config.encoder_config = encoder.config.to_dict()
    return encoder.eval().requires_grad_(False)
