"""The known traps of real RH20T data that synthetic scenes can switch on, and how a corpus spreads them.

Semantics (every one is recorded in synth_manifest.json with the ground truth a reader must reach):
- missing_joint: no transformed/joint.npy (57 real scenes lack it).
- hf_empty: high_freq_data.npy present but holds no samples ({} or every key an empty list).
- hf_absent: no high_freq_data.npy at all.
- gap: a recording gap > 500 ms in every stream, splitting the scene into two segments.
- past_finish: the last frames of every camera lie after metadata finish_time.
- missing_camera_file: the trap camera's color.mp4 is missing (its timestamps.npy stays), or with
  SceneSpec.missing_camera_part="timestamps.npy" its timestamps.npy (its color.mp4 stays).
- truncated_mp4: the trap camera's color.mp4 is cut inside its middle packet: the frames before the
  cut decode (manifest video_frames), then decoding fails with an FFmpeg error.
- nan: NaN in some tcp / force / joint entries of the trap camera and in one hf sample.
- length_mismatch: the trap camera's video, tcp lists and force lists have different lengths.
- kuka21: KUKA's 21-long joint vector (always on for cfg6 and cfg7, never elsewhere).
- rating_missing: metadata.json without "rating".
"""

from __future__ import annotations

from collections.abc import Iterable

TRAPS = (
    "missing_joint",
    "hf_empty",
    "hf_absent",
    "gap",
    "past_finish",
    "missing_camera_file",
    "truncated_mp4",
    "nan",
    "length_mismatch",
    "kuka21",
    "rating_missing",
)

# Robot scene k of a default corpus (configs in order, scenes within a config) gets bundle k mod 14.
# With 7 configs x 2 scenes every trap appears at least once; hf_absent lands on cfg3 (a third of
# real cfg3 scenes lack hf data) and cfg5 is always hf-less anyway.
_DEFAULT_BUNDLES = (
    (),
    ("gap", "past_finish"),
    ("missing_joint", "rating_missing"),
    ("nan", "length_mismatch"),
    ("missing_camera_file",),
    ("hf_absent", "truncated_mp4"),
    ("hf_empty", "past_finish"),
    ("gap", "nan"),
    ("length_mismatch",),
    ("past_finish", "missing_joint"),
    ("gap",),
    ("missing_camera_file", "rating_missing"),
    ("truncated_mp4", "nan"),
    ("missing_joint", "past_finish"),
)


def check_traps(traps: Iterable[str]) -> frozenset[str]:
    traps = frozenset(traps)
    unknown = sorted(traps - set(TRAPS))
    if unknown:
        raise ValueError(f"unknown synthetic RH20T trap(s) {unknown}; known: {list(TRAPS)}")
    if {"hf_empty", "hf_absent"} <= traps:
        raise ValueError("traps hf_empty and hf_absent exclude each other")
    if {"missing_camera_file", "truncated_mp4"} <= traps:
        raise ValueError("traps missing_camera_file and truncated_mp4 both target the trap camera's color.mp4")
    return traps


def traps_for(cfg: int, has_hf: bool, scene_index: int, traps: str | Iterable[str]) -> frozenset[str]:
    """The traps of robot scene number `scene_index` (counted over the whole corpus) of config `cfg`.

    traps: "default" (the bundle table above), "none", or an explicit list applied to every scene.
    kuka21 follows the config (cfg6/7) whatever was asked; a config without an hf stream (cfg5) gets
    hf_absent on even and hf_empty on odd scene numbers, whatever was asked.
    """
    if traps == "default":
        chosen = set(_DEFAULT_BUNDLES[scene_index % len(_DEFAULT_BUNDLES)])
    elif traps == "none":
        chosen = set()
    else:
        chosen = set(check_traps([traps] if isinstance(traps, str) else traps))
    chosen.discard("kuka21")
    if cfg in (6, 7):
        chosen.add("kuka21")
    if not has_hf:
        chosen -= {"hf_empty", "hf_absent"}
        chosen.add("hf_absent" if scene_index % 2 == 0 else "hf_empty")
    return check_traps(chosen)
