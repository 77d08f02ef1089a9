"""What `kepler-encode-dataset` will do, checked before any work: every bad argument is one clear error.

`make_plan` reads only the source dataset's `meta/info.json` and the file system; it loads no encoder
and decodes no frame. Errors are `UsageError`s whose message names the argument and the file.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot_kepler.data.provenance import file_sha256
from lerobot_kepler.spec.features import KEPLER_PATCH_GRID, KEPLER_TOKENS
from lerobot_kepler.spec.latents import EXPORTED
from lerobot_kepler.spec.robots import get_robot, known_robots

logger = logging.getLogger(__name__)

PROG = "kepler-encode-dataset"
CODEBASE_VERSION = "v3.0"
DEFAULT_FEATURE = "observation.environment_state"
DEFAULT_SHARD_ROWS = 4096  # rows per unit of work of one rank (encode.compute_latents)
# Columns every LeRobot dataset has; a latent may not replace one.
RESERVED = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


class UsageError(ValueError):
    """A bad argument or input file, reported as one line before work starts."""


@dataclass(frozen=True)
class EncodePlan:
    dataset: Path
    out: Path
    encoder: str  # as given: a local folder or a hub repo id
    revision: str | None
    camera: str | None  # None for z_state, which reads no frame
    feature: str
    latent: str
    drop_cameras: bool
    overwrite: bool
    robot_type: str
    fps: int
    replaces: tuple[str, ...]  # the `columns` the source already has (allowed with overwrite only)
    batch_size: int = 32
    device: str = "cpu"
    shard_rows: int = DEFAULT_SHARD_ROWS
    tokens: bool = False  # also write KEPLER_TOKENS [M, d]
    patch_grid: int | None = None  # also write KEPLER_PATCH_GRID [k*k, D_v] for this k
    camera_given: bool = False  # --camera was passed (else `camera` is the dataset's only video feature)

    @property
    def columns(self) -> tuple[str, ...]:
        """The features this run writes: the latent's, then the token export's."""
        return (self.feature, *[KEPLER_TOKENS] * self.tokens, *[KEPLER_PATCH_GRID] * bool(self.patch_grid))

    @property
    def workdir(self) -> Path:
        """Where an unfinished run keeps its latents and assembles the dataset; a sibling of `out`."""
        return self.out.parent / f".{self.out.name}.kepler-encode"

    def fingerprint(self) -> dict:
        """What must match for a killed run to be resumed: the inputs that decide the latent values."""
        fields = asdict(self)
        keep = ("dataset", "encoder", "revision", "camera", "latent")
        # the token options only where given, so a run without them resumes as before they existed
        keep += tuple(k for k in ("tokens", "patch_grid") if fields[k])
        return {**{k: str(fields[k]) for k in keep}, "source_info_sha256": _sha256(self.dataset / "meta" / "info.json"),
                "source_sha256": source_sha256(self.dataset)}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def source_sha256(dataset: Path) -> str:
    """One digest of every file of `dataset`'s data/, videos/ and meta/ (path, size, content): the copy this run
    writes takes every column and frame from them, so a dataset replaced at the same path between a killed run
    and its rerun is refused instead of half of it being mixed into the other half."""
    digest = hashlib.sha256()
    for path in sorted(p for part in ("data", "videos", "meta") for p in (dataset / part).rglob("*") if p.is_file()):
        digest.update(f"{path.relative_to(dataset)}\0{path.stat().st_size}\0{file_sha256(path)}\0".encode())
    return digest.hexdigest()


def _read_info(dataset: Path) -> dict:
    info_path = dataset / "meta" / "info.json"
    if not info_path.is_file():
        raise UsageError(f"--dataset {dataset}: not a LeRobot dataset (no meta/info.json)")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise UsageError(f"--dataset {dataset}: cannot read {info_path} ({err})") from err
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise UsageError(f"--dataset {dataset}: codebase_version {info.get('codebase_version')!r}; "
                         f"this tool reads and writes LeRobotDataset {CODEBASE_VERSION}")
    return info


def _pick_camera(dataset: Path, features: dict, camera: str | None) -> str:
    videos = [k for k, spec in features.items() if spec["dtype"] == "video"]
    if camera is None:
        if len(videos) != 1:
            raise UsageError(f"--camera: {dataset} has video features {videos}; name one with --camera")
        return videos[0]
    if camera not in videos:
        kind = features[camera]["dtype"] if camera in features else "no such feature"
        raise UsageError(f"--camera {camera}: not a video feature of {dataset} ({kind}); video features: {videos}")
    return camera


def _check_feature(dataset: Path, features: dict, feature: str, overwrite: bool, flag: str | None = None) -> bool:
    flag = flag or f"--as {feature}"
    if not feature.startswith("observation.") or "/" in feature or feature in RESERVED:
        raise UsageError(f"{flag}: must be an `observation.*` name without '/' (LeRobot reads it as a state input)")
    if feature not in features:
        return False
    if features[feature]["dtype"] in ("video", "image", "string"):
        raise UsageError(f"{flag}: {dataset} has {feature} as a {features[feature]['dtype']} feature; pick another name")
    if not overwrite:
        raise UsageError(f"{flag}: {dataset} already has {feature}; pass --overwrite to replace it")
    return True


def _patch_grid(value) -> int | None:
    """--patch-grid as given (an int, or the command line's text) -> k >= 1, or None when not given."""
    if value is None:
        return None
    text = str(value).strip()
    if isinstance(value, bool) or not text.lstrip("-").isdigit() or int(text) < 1:
        raise UsageError(f"--patch-grid {value}: must be an integer >= 1, the side k of the k x k grid "
                         "the backbone's patch tokens are pooled to")
    return int(text)


def check_encoder(plan: EncodePlan, encoder) -> None:
    """What only the loaded encoder can tell, checked before any frame is encoded: a --patch-grid k no finer
    than its backbone's patch grid (every frame is resized to the backbone's input, so the grid is fixed),
    and the dataset against what the encoder was trained on (`check_trained_on`)."""
    if plan.patch_grid:
        rows, cols = encoder.backbone.vit.patch_embed.grid_size
        if plan.patch_grid > min(rows, cols):
            raise UsageError(f"--patch-grid {plan.patch_grid}: must be at most the patch grid {rows}x{cols} "
                             f"of the backbone of --encoder {plan.encoder}")
    check_trained_on(plan, encoder.config)


def check_trained_on(plan: EncodePlan, config) -> list[str]:
    """The dataset's camera, frame size and robot type against the encoder config's TRAINED_ON fields
    (unrecorded ones are not compared); returns the mismatches, warned about in one line.

    Refused: a camera picked by default (no --camera) that is not the one camera the encoder was trained
    on: its latents would silently be of another view. Named with --camera, any camera is encoded, with
    the warning. A frame size or robot type the encoder never saw only warns: every frame is resized to
    the backbone's input, and z_v reads no state."""
    cameras, sizes, robots = config.trained_camera_keys, config.trained_frame_sizes, config.trained_robot_types
    mismatches = []
    if plan.camera is not None and cameras and plan.camera not in cameras:
        if len(cameras) == 1 and not plan.camera_given:
            raise UsageError(f"--camera: --encoder {plan.encoder} was trained on camera {cameras[0]}, which {plan.dataset} "
                             f"lacks (its only video feature is {plan.camera}); pass --camera {plan.camera} to encode it anyway")
        mismatches.append(f"camera {plan.camera} (trained on {', '.join(cameras)})")
    if plan.camera is not None and sizes:
        from lerobot_kepler.data.provenance import frame_size

        height, width = frame_size(_read_info(plan.dataset), plan.camera)
        if [height, width] not in sizes:
            mismatches.append(f"frames {height}x{width} (trained on {', '.join(f'{h}x{w}' for h, w in sizes)})")
    if robots and plan.robot_type not in robots:
        mismatches.append(f"robot {plan.robot_type} (trained on {', '.join(robots)})")
    if mismatches:
        logger.warning("WARNING: %s: --dataset %s differs from what --encoder %s was trained on: %s; its latents may be "
                       "off the encoder's training distribution", PROG, plan.dataset, plan.encoder, "; ".join(mismatches))
    return mismatches


def _check_state_streams(dataset: Path, info: dict, latent: str) -> None:
    from lerobot_kepler.latent_step import required_streams

    robot_type = info.get("robot_type")
    if robot_type not in known_robots():
        raise UsageError(f"--latent {latent}: robot_type {robot_type!r} of {dataset} has no Kepler robot schema "
                         f"(known: {sorted(known_robots())}); declare it in a file named by KEPLER_ROBOTS, or use --latent z_v")
    missing = [k for k in required_streams(get_robot(robot_type)) if k not in info["features"]]
    if missing:
        raise UsageError(f"--latent {latent}: {dataset} ({robot_type}) lacks the state streams {missing}")


def make_plan(dataset, encoder: str, out, camera: str | None = None, feature: str = DEFAULT_FEATURE,
              latent: str = "z_v", drop_cameras: bool = False, overwrite: bool = False, revision: str | None = None,
              batch_size: int = 32, device: str = "cpu", shard_rows: int = DEFAULT_SHARD_ROWS,
              tokens: bool = False, patch_grid: int | str | None = None) -> EncodePlan:
    # Imported here, not at the top: they load torch, and the CLI parses its arguments before that.
    from lerobot_kepler.model import hub
    from lerobot_kepler.latent_step import needs_camera

    dataset, out = Path(dataset).expanduser().resolve(), Path(out).expanduser().resolve()
    if latent not in EXPORTED:
        raise UsageError(f"--latent {latent}: choose one of {sorted(EXPORTED)}")
    if batch_size < 1:
        raise UsageError(f"--batch-size {batch_size}: must be >= 1")
    if shard_rows < 1:
        raise UsageError(f"--shard-rows {shard_rows}: must be >= 1")
    patch_grid = _patch_grid(patch_grid)
    exported = {KEPLER_TOKENS: "--tokens"} if tokens else {}
    exported |= {KEPLER_PATCH_GRID: f"--patch-grid {patch_grid}"} if patch_grid else {}
    if feature in exported:
        raise UsageError(f"--as {feature}: {exported[feature]} writes that column; name the latent otherwise")
    info = _read_info(dataset)
    features = info["features"]
    # the token export is of the vision-only pass, so it decodes frames whatever the latent
    camera_given = camera is not None
    camera = _pick_camera(dataset, features, camera) if needs_camera(latent) or exported else None
    written = {feature: None, **exported}
    replaces = tuple(name for name, flag in written.items() if _check_feature(dataset, features, name, overwrite, flag))
    if latent != "z_v":
        _check_state_streams(dataset, info, latent)
    if out == dataset or dataset in out.parents or out in dataset.parents:
        raise UsageError(f"--out {out}: must lie outside --dataset {dataset} (a new dataset is written)")
    if out.exists() and not overwrite:
        raise UsageError(f"--out {out}: already exists; pass --overwrite to replace it")
    try:
        hub.local_or_hub(encoder, "encoder folder")
    except FileNotFoundError as err:
        raise UsageError(f"--encoder {err}") from err
    return EncodePlan(dataset, out, str(encoder), revision, camera, feature, latent, drop_cameras, overwrite,
                      str(info.get("robot_type")), int(info["fps"]), replaces, batch_size, device, shard_rows,
                      bool(tokens), patch_grid, camera_given)
