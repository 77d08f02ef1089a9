"""Feature extractors: frozen features of every row of a dataset, streamed and cached to disk.

Named options (`parse_features` reads the CLI form, comma-separated):

| spec | feature names | what |
|------|---------------|------|
| `kepler:DIR` | `kepler.z_v`, `kepler.z`, `kepler.z_state` | Kepler encoder: vision-only z_v (motor + ee hidden, the exported embedding), full-context z, state-only latent (vision hidden) |
| `vo:DIR` | `vo.z_v` | the vision-only control encoder z_v^vo (a Kepler encoder trained with state masked) |
| `shuffled:DIR` | `shuffled.z_v`, ... | the weight-shuffled control: the encoder in DIR with the entries of every fuser tensor permuted (seeded), so each tensor keeps its trained scale and distribution but none of its structure; name it after its encoder (`kepler_shuffled=shuffled:DIR`) to pair the two in `objective` |
| `pixels` / `pixels:S` | `pixels` | raw pixels: the frame area-averaged to S x S (default 24), RGB in [0, 1], flattened channel-major to [3*S*S]; the floor every report shows (can any read-out at all reach the targets under this split?) |
| `ptvit` | `ptvit` | PT-ViT: mean-pooled frozen patch tokens of the backbone |
| `pca<d>` | `pca<d>` | PCA-d of PT-ViT, fit on train rows only (derived in `api.probe`, not extracted; d must be below the backbone width: `pca.py`) |
| `linhead:FILE` | `linhead` | "ViT + finetuned linear head": PT-ViT through a trained 768->256 projection (`extractors/linear_head.py`) |
| `linhead` | `linhead` | the same, trained first on the train rows of the probed datasets (saved to OUT/linhead.safetensors) |
| `NAME=...` | `NAME.*` | any of the above under another name (e.g. `spec_ur5=kepler:DIR`) |

`DIR` is an encoder folder (config.json + model.safetensors) or a folder of them (training
seeds); every feature is then a list with one [N, D] array per seed. Python callers may also pass
a `CallableFeature` wrapping any function of images. Each extractor carries a report `label` saying
where its backbone came from (`backbone_label`: "random-init ViT" when KeplerEncoderConfig.backbone_weights
is None, never "pretrained"). Extraction decodes each dataset once and runs
each distinct backbone once per batch (features sharing a backbone share its patch tokens).

Modules: `base` (the interface every option implements, output names), one module per option family
(`pixels`, `ptvit`, `kepler`, `linear_head`), `parse` (the CLI form) and `extract` (the streaming loop
and its cache). Every name is exported here.
"""

from .base import SEED_SEP, CallableFeature, Extractor, backbone_key, by_seed, feature_labels
from .extract import dataset_fingerprint, extract
from .kepler import KeplerLatents, encoder_dirs, shuffle_weights
from .linear_head import LinearHeadFeature
from .parse import feature_entries, parse_features, with_controls
from .pca import pca_feature, pca_width
from .pixels import PIXELS_SIZE, RawPixels
from .ptvit import PTViT, backbone_config, backbone_label

__all__ = ["SEED_SEP", "PIXELS_SIZE", "Extractor", "CallableFeature", "RawPixels", "PTViT", "KeplerLatents", "LinearHeadFeature",
           "backbone_key", "backbone_config", "backbone_label", "by_seed", "dataset_fingerprint", "encoder_dirs", "extract",
           "feature_entries", "feature_labels", "parse_features", "pca_feature", "pca_width", "shuffle_weights", "with_controls"]
