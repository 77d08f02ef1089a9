"""The probe before closed loop, as a study stage: how well each row's features read the scene, per task.

The closed-loop rows differ in what they see; before asking why a policy fails on an object task, this asks
whether its features even carry the object's position. Per task, the held-out R^2 (closed_loop.probe) of the
object's position and of the goal's position (3-d each: `observation.scene_state`'s slices, found by name,
`position_columns`) from:

| feature | rows | form |
|---|---|---|
| `z_v` | data_z_v's observation.environment_state (else, with an encoder and no z_v row, the encoder's z_v of the frames) | [d] |
| `tokens` | data_tokens' observation.kepler_tokens | the M query tokens flattened, [M*d] |
| `pixels` | the demos' camera frames through the evaluation's raw-pixel extractor (area-averaged to 24x24) | [3*24*24] |
| `act_images` | the trained act_images checkpoint's ResNet (`model.backbone`), layer4 global-average-pooled, on the frames as its own preprocessor normalises them | [512] |

Each feature exists where the study made it (a z_v or token dataset, an encoder, an act_images training).
The split is the demos' own (splits.csv, one episode per env seed): fit on the train episodes (the encoder's
and the policies' training rows too), scored on the held-out ones, validation and test both (the probe makes
no choice on them; its penalty is cross-validated on the train episodes).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets import LeRobotDataset

from lerobot_env_kepler.kepler_metaworld import SCENE_PARTS
from lerobot_kepler.closed_loop import stages
from lerobot_kepler.closed_loop.config import StudyConfig
from lerobot_kepler.closed_loop.probe import ALPHAS, CV_FOLDS, probe
from lerobot_kepler.closed_loop.rows import ENV_STATE
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.evaluation.extractors.base import Extractor
from lerobot_kepler.evaluation.extractors.extract import extract
from lerobot_kepler.evaluation.extractors.kepler import KeplerLatents
from lerobot_kepler.evaluation.extractors.pixels import PIXELS_SIZE, RawPixels
from lerobot_kepler.spec import features as kf

TARGETS = {"object": "obj1", "goal": "goal"}  # probe target -> its part of the scene (kepler_metaworld.SCENE_PARTS)
MIN_SPREAD = 1e-3  # m: a position column that moves less on the train rows is not a target (scene_targets)


def position_columns(names: list[str]) -> dict[str, list[int]]:
    """{target: its 3 position columns in a scene_state whose columns are `names`}: a part's position is the
    first three of its SCENE_PARTS names (x, y, z); a recording without them is named."""
    axes = {part: parts[:3] for part, parts, _ in SCENE_PARTS}
    out = {}
    for target, part in TARGETS.items():
        wanted = [f"{part}_{a}" for a in axes[part]]
        missing = [w for w in wanted if w not in names]
        if missing:
            raise ValueError(f"{kf.SCENE_STATE}: no columns {missing} among its names {names}")
        out[target] = [names.index(w) for w in wanted]
    return out


def scene_targets(dataset_root: Path, columns: dict[str, np.ndarray], train: np.ndarray
                  ) -> tuple[dict[str, np.ndarray], dict[str, list[str]]]:
    """({"object": [N, k], "goal": [N, k]}, ...) from a recording's scene_state (its names from meta/info.json) and
    {target: the k column names kept}: of each part's x, y, z, those that move by MIN_SPREAD or more on the
    `train` rows [N] (a puck resting on the table keeps z within 1e-4 m: that column's R^2 would score physics
    noise). A part its mask marks absent (a task that hides its goal), or without a moving column, is left out."""
    info = dataset_root / "meta" / "info.json"
    spec = json.loads(info.read_text())["features"].get(kf.SCENE_STATE)
    if spec is None or kf.SCENE_STATE not in columns:
        raise ValueError(f"{info}: no {kf.SCENE_STATE} feature (record the demos with converters.metaworld)")
    names = list(spec["names"])
    scene = columns[kf.SCENE_STATE].astype(np.float64)
    mask = columns.get(kf.SCENE_STATE_MASK, np.ones_like(scene))
    targets, kept = {}, {}
    for target, idx in position_columns(names).items():
        moving = [i for i in idx if mask[:, i].any() and scene[train, i].std() >= MIN_SPREAD]
        if moving:
            targets[target], kept[target] = scene[:, moving], [names[i] for i in moving]
    return targets, kept


def _row_keys(columns: dict[str, np.ndarray]) -> np.ndarray:
    """[N, 2] (episode_index, frame_index): how rows of two copies of one recording are matched."""
    return np.stack([columns[k].reshape(len(columns[k]), -1)[:, 0] for k in ("episode_index", "frame_index")], 1)


def dataset_column(root: Path, column: str, keys: np.ndarray) -> np.ndarray:
    """[N, ...] one column of a derived dataset (data_z_v, data_tokens) in the demos' row order `keys` [N, 2];
    a dataset whose rows are not the demos' is named."""
    table = LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav").hf_dataset.with_format("numpy")
    rows = table.select_columns([column, "episode_index", "frame_index"])[:]
    if not np.array_equal(_row_keys(rows), keys):
        raise ValueError(f"{root}: its rows are not the demonstrations' (episode_index, frame_index) in order")
    return np.asarray(rows[column])


class ActBackbone(Extractor):
    """act_images' own vision features: its trained ResNet (`model.backbone`, layer4) global-average-pooled
    [B, 512], on the frame as its preprocessor gives it to the policy (float in [0, 1], then its normaliser
    with the training set's image statistics). It reads no patch tokens (backbone None)."""

    label = "act_images ResNet (layer4, pooled)"

    def __init__(self, checkpoint: Path, name: str = "act_images", device: str = "cpu"):
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.act.modeling_act import ACTPolicy
        from lerobot.policies.factory import make_pre_post_processors

        config = PreTrainedConfig.from_pretrained(checkpoint)
        self.policy = ACTPolicy.from_pretrained(checkpoint).to(device).eval()  # model.safetensors
        self.preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint))
        self.outputs, self.device = (name,), device

    @torch.no_grad()
    def __call__(self, tokens, images, packet):
        frames = images.permute(0, 3, 1, 2).float().div(255.0)  # [B, 3, H, W], as LeRobot's env observation
        state = torch.zeros(len(frames), self.policy.config.robot_state_feature.shape[0]) \
            if self.policy.config.robot_state_feature else None
        batch = self.preprocessor({kf.IMAGE: frames, **({kf.STATE: state} if state is not None else {})})
        feature_map = self.policy.model.backbone(batch[kf.IMAGE].to(self.device))["feature_map"]  # [B, 512, h, w]
        return {self.outputs[0]: feature_map.mean(dim=(2, 3))}


def settings(cfg: StudyConfig, present: list[str], act_run: dict | None) -> dict:
    """What the probe stage's result depends on: the stages it reads (the encoder's settings where a Kepler
    feature exists, the demos' otherwise; act_images' training where it is probed), which features exist,
    and the probe's own choices."""
    upstream = stages.settings(cfg, "encoder" if {"z_v", "tokens"} & set(present) else "demos")
    act = stages.settings(cfg, "train", "act_images", act_run) if act_run is not None else None
    return {**upstream, "features": sorted(present), "alphas": list(ALPHAS), "cv_folds": CV_FOLDS,
            "pixels": PIXELS_SIZE, "min_spread": MIN_SPREAD,
            "act_images": act}


def run_stage(cfg: StudyConfig, task: str, demos_root: Path, datasets: dict[str, Path], encoder_dir: Path | None,
              act_training: dict | None) -> dict:
    """The task's probe, resumable (<task>/probe/<features>/DONE.json): `datasets` {"z_v" | "tokens": its dataset} where
    the study made them, `encoder_dir` where it trained one, `act_training` act_images' training record
    (policies.train_policy) where that row was trained. Returns probe()'s result with "features" (each
    one's source and width) and "targets" (each one's scene_state columns)."""
    present = ["pixels", *(["z_v"] if "z_v" in datasets or encoder_dir else []), *(["tokens"] if "tokens" in datasets else []),
               *(["act_images"] if act_training else [])]
    act_run = {k: act_training[k] for k in ("train_steps", "optimizer_lr", "train_seed", "budget")} if act_training else None
    folder = cfg.task_dir(task) / "probe" / "+".join(present)  # a study of other rows probes other features: its own folder
    made_with = settings(cfg, present, act_run)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    data = load_dataset(demos_root)
    targets, kept = scene_targets(demos_root, data.columns, ~data.held_out)
    keys = _row_keys(data.columns)
    features, sources = {}, {}
    extractors: list[Extractor] = [RawPixels()]
    sources["pixels"] = extractors[0].label
    if "z_v" in datasets:
        features["z_v"] = dataset_column(datasets["z_v"], ENV_STATE, keys)
        sources["z_v"] = f"{ENV_STATE} of {datasets['z_v'].parent.name}"
    elif encoder_dir:
        extractors.append(KeplerLatents(encoder_dir, vision_only=True))
        sources["z_v"] = f"the encoder's z_v of the frames ({encoder_dir})"
    if "tokens" in datasets:
        features["tokens"] = dataset_column(datasets["tokens"], kf.KEPLER_TOKENS, keys).reshape(len(keys), -1)
        sources["tokens"] = f"{kf.KEPLER_TOKENS} of {datasets['tokens'].parent.name}, flattened [M*d]"
    if act_training:
        extractors.append(ActBackbone(Path(act_training["checkpoint"]), device=cfg.device))
        sources["act_images"] = f"{ActBackbone.label} of {act_training['checkpoint']}"
    for name, values in extract(data, extractors, device=cfg.device).items():
        features["z_v" if name.startswith("kepler.z_v") else name] = values
    result = probe(features, targets, data.held_out, data.group, stream=task)
    result.update(features={n: {"source": sources[n], "dim": int(np.prod(features[n].shape[1:]))} for n in features},
                  targets=kept)
    stages.fresh(folder).mkdir(parents=True)
    stages.mark_done(folder, result, made_with)
    return stages.read_done(folder)  # as a rerun reads it back
