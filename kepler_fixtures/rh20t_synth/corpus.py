"""The synthetic corpus: scenes, their ground truth and the manifest (the package docstring says what it holds)."""

from __future__ import annotations

import inspect
import json
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from converters.rh20t.configs import CONFIGS
from kepler_fixtures.rh20t_synth.physics import forward_kinematics, matrix_to_quat, pose_matrix
from kepler_fixtures.rh20t_synth.render import FIXED_CAMERA_GRIPPER_SCALE, in_hand_view, render_frame
from kepler_fixtures.rh20t_synth.scene import EXTERNAL_SERIALS, SceneData, SceneSpec, calibration, simulate
from kepler_fixtures.rh20t_synth.traps import check_traps, traps_for
from kepler_fixtures.rh20t_synth.scene_files import write_scene

MANIFEST_NAME = "synth_manifest.json"


def generate_scene(root: Path, spec: SceneSpec) -> Path:
    """Write one scene as root/RH20T_cfgN/<scene folder> (and root/RH20T_cfgN/calib/<ts>/); return its folder."""
    return write_scene(Path(root), simulate(_checked(spec)))[0]


def generate_scene_with_truth(root: Path, spec: SceneSpec) -> tuple[Path, dict, SceneData]:
    """Like generate_scene, also returning the manifest entry and the simulated state behind the files."""
    data = simulate(_checked(spec))
    folder, entry = write_scene(Path(root), data)
    return folder, entry, data


def _checked(spec: SceneSpec) -> SceneSpec:
    return replace(spec, traps=check_traps(spec.traps))


def corpus_specs(
    seed: int,
    configs: Iterable[int] = tuple(CONFIGS),
    scenes_per_config: int = 2,
    frames_per_scene: int = 30,
    traps: str | Sequence[str] = "default",
    image_size: tuple[int, int] = (128, 96),
    human_per_config: int = 1,
    fixed_cameras: int | None = None,
) -> list[SceneSpec]:
    """The scenes `generate_corpus` writes, in manifest order, without simulating or writing anything.

    Each robot scene of a config has its own task (one user per config), so it is its own
    (cfg, task, user) group: scenes_per_config groups per config. Arguments as `generate_corpus`."""
    configs = [int(c) for c in configs]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        raise ValueError(f"unknown RH20T configurations {unknown}; known: {sorted(CONFIGS)}")
    if fixed_cameras is not None and fixed_cameras < 1:
        raise ValueError(f"fixed_cameras={fixed_cameras}: record at least one fixed camera (or None for all)")
    if traps not in ("default", "none"):
        traps = sorted(check_traps([traps] if isinstance(traps, str) else traps))
    specs, robot_index = [], 0
    for cfg in configs:
        ids = np.random.default_rng([seed, cfg, 1])
        user = int(ids.integers(1, 21))
        tasks = ids.choice(np.arange(1, 241), scenes_per_config, replace=False)
        for k in range(scenes_per_config):
            spec = SceneSpec(
                cfg=cfg, task=int(tasks[k]), user=user, scene=k + 1, n_frames=frames_per_scene,
                image_size=tuple(image_size), seed=seed,
                traps=traps_for(cfg, CONFIGS[cfg].hf_stream, robot_index, traps),
                ft_files_without_sensor="estimate" if k % 2 == 0 else "absent",
                hf_empty_form="lists" if robot_index % 2 == 0 else "dict",
                missing_camera_part="color.mp4" if robot_index % 4 < 2 else "timestamps.npy",
                kuka_extra="torque" if cfg == 6 else "acceleration",
                cameras=None if fixed_cameras is None else EXTERNAL_SERIALS[cfg][:fixed_cameras],
            )
            specs.append(spec)
            robot_index += 1
            if k < human_per_config:
                specs.append(replace(spec, human=True, traps=frozenset()))
    return specs


def generate_corpus(out: Path, seed: int, progress: bool = True, **options) -> list[Path]:
    """Write a corpus of robot scenes (+ `_human` twins of the first scenes) and its manifest.

    options are `corpus_specs`' (configs, scenes_per_config, frames_per_scene, traps, image_size,
    human_per_config, fixed_cameras). traps: "default" spreads every trap over the corpus
    deterministically (synth_traps), "none", or a list applied to every robot scene. Returns the scene
    folders, robot and human, in manifest order, and writes out/synth_manifest.json (format in the
    module docstring). Within a config, scenes alternate the unverified readings: cfg5 force files
    present/absent, hf_empty as {key: []} / {}, missing_camera_file taking color.mp4 / timestamps.npy;
    KUKA extras are torques on cfg6 and accelerations on cfg7. fixed_cameras: None records the
    config's first 3 fixed cameras and its in-hand ones (the real layout); k records only the first k
    fixed cameras, for a quicker corpus (the converter reads one fixed camera; k >= 2 keeps a fallback
    for the camera traps).
    """
    specs = corpus_specs(seed, **options)
    settings = inspect.signature(corpus_specs).bind(seed, **options)
    settings.apply_defaults()
    given = settings.arguments
    traps = given["traps"]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries, folders = [], []
    for spec in tqdm(specs, desc="synthetic RH20T scenes", disable=not progress):
        folder, entry = write_scene(out, simulate(spec))
        folders.append(folder)
        entries.append(entry)
    manifest = {
        "generator": "kepler_fixtures.rh20t_synth", "seed": seed, "configs": [int(c) for c in given["configs"]],
        "scenes_per_config": given["scenes_per_config"], "frames_per_scene": given["frames_per_scene"],
        "fixed_cameras": given["fixed_cameras"], "image_size": list(given["image_size"]),
        "traps": traps if traps in ("default", "none") else sorted(check_traps([traps] if isinstance(traps, str) else traps)),
        "scenes": entries,
    }
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1))
    return folders


def load_manifest(out: Path) -> dict:
    path = Path(out) / MANIFEST_NAME
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read the synthetic corpus manifest ({err})") from err


def render_state(
    cfg: int,
    joints: np.ndarray,
    gripper_mm: float,
    serial: str | None = None,
    image_size: tuple[int, int] = (128, 96),
    force_n: float = 0.0,
    table_z: float = 0.0,
) -> np.ndarray:
    """The frame [H, W, 3] uint8 camera `serial` of config `cfg` (default: its first fixed camera) shows for a state."""
    _, cameras = calibration(cfg)
    camera = cameras[serial] if serial else next(c for c in cameras.values() if not c.in_hand)
    points, rot = forward_kinematics(np.asarray(joints, dtype=np.float64)[None])
    view, scale = camera.extrinsics, FIXED_CAMERA_GRIPPER_SCALE
    if camera.in_hand:
        view, scale = in_hand_view(pose_matrix(points[0, -1], matrix_to_quat(rot[0]))), 1.0
    return render_frame(camera.scaled_intrinsics(image_size), view, points[0], rot[0], gripper_mm, table_z, force_n,
                        image_size, gripper_scale=scale)
