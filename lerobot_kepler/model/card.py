"""The Kepler encoder's model card (README.md): Hugging Face `ModelCard` metadata plus a body with the usage
snippet and the architecture facts, rendered by `huggingface_hub.PyTorchModelHubMixin`'s card template.

Metadata (`MIXIN_CARD`, given to the mixin when `KeplerEncoder` is defined; `datasets` per encoder):
- library_name "lerobot-kepler": the pip distribution that loads the checkpoint (`KeplerEncoder.from_pretrained`).
  "lerobot" would make the hub offer LeRobot's policy loader, which cannot read a bare encoder; "lerobot" is a tag.
- license: the distribution's own (pyproject's `license`, read from the installed metadata), lowercased as the
  hub spells SPDX ids ("Apache-2.0" -> "apache-2.0").
- pipeline_tag "feature-extraction": the encoder maps observations to latent vectors and outputs no actions;
  the hub's "robotics" task lists policies, so robotics is a tag here rather than the task.
- datasets: the names of the datasets the encoder was trained on (`config.trained_datasets`, kepler-train).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, metadata

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

DISTRIBUTION = "lerobot-kepler"
PIPELINE_TAG = "feature-extraction"
TAGS = ["robotics", "lerobot", "kepler-encoder", "multimodal"]
PLACEHOLDER_ID = "<this repo or folder>"

# Jinja, rendered by `ModelCard.from_template`; `card_data` is the YAML metadata.
TEMPLATE = """---
{{ card_data }}
---

# Kepler encoder

Multimodal robot encoder (frozen ViT patch tokens + 8x3 motor grid + 13x15 end-effector block, fused by
M learned queries) from {{ library_name }} (`pip install {{ library_name }}`). Load it with:

```python
from lerobot_kepler import KeplerEncoder
encoder = KeplerEncoder.from_pretrained("{{ repo_id }}")
z_v = encoder.encode_images(images)  # [B, 3, H, W] uint8 or float in [0, 1] -> [B, d]
```

- backbone: `{{ backbone }}` ({{ backbone_source }})
- d={{ dim }}, M={{ num_queries }} queries, L={{ depth }} blocks, {{ heads }} heads{% if scene_dim %}, scene vector of {{ scene_dim }} entries{% endif %}
- trainable (fuser) parameters: {{ trainable }}
{%- if trained %}
- trained on: {{ trained }}
{%- endif %}
"""


def _license() -> str | None:
    """The distribution's license as a hub license id; None when the package runs uninstalled (no metadata)."""
    try:
        expression = metadata(DISTRIBUTION)["License-Expression"]
    except PackageNotFoundError:
        return None
    return expression.lower() if expression else None


# The class keywords of `PyTorchModelHubMixin` (its `__init_subclass__`): the metadata every Kepler card shares.
MIXIN_CARD = dict(library_name=DISTRIBUTION, license=_license(), pipeline_tag=PIPELINE_TAG, tags=TAGS,
                  model_card_template=TEMPLATE)


def card_context(config: KeplerEncoderConfig, trainable: int, self_contained: bool) -> dict:
    """The template's body fields for an encoder with `config` and `trainable` fuser parameters."""
    trained = [f"{label} {', '.join(values)}" for label, values in (
        ("datasets", config.trained_datasets), ("cameras", config.trained_camera_keys), ("robots", config.trained_robot_types),
        ("frame sizes", [f"{h}x{w}" for h, w in config.trained_frame_sizes or []])) if values]
    return dict(
        library_name=DISTRIBUTION, repo_id=PLACEHOLDER_ID, backbone=config.backbone,
        backbone_source="weights included" if self_contained else f"weights from {config.backbone_weights}",
        dim=config.dim, num_queries=config.num_queries, depth=config.depth, heads=config.heads, scene_dim=config.scene_dim,
        trainable=f"{trainable:,}", trained="; ".join(trained),
    )
