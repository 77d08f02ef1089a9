"""Turn one scene's camera ticks and native state streams into episodes of dataset frames.

Pure numpy; no file access. Documented rules (see converters/README.md):
- Tick matching: a tick takes, from each stream, the sample with exactly its timestamp; if there
  is none, the nearest sample when it lies strictly closer than half the scene's median tick
  interval (so it cannot belong to a neighbouring tick). Ties go to the earlier sample. Values are
  never interpolated. A tick without a sample of every required stream is dropped, so a stream
  shorter than the camera truncates the scene to the ticks they share.
- Ticks after metadata `finish_time` are dropped.
- A scene is split where two consecutive kept ticks are more than 500 ms apart; segments shorter
  than 10 frames are dropped.
- ee window of tick k: the high-rate 'base' samples with time in [t_k, t_next), t_next = the
  camera's next native tick; when there is none or it is more than 500 ms away (a gap), the window
  is [t_k, t_k + median tick interval). More than 13 samples: the 13 at indices
  round(linspace(0, n - 1, 13)) (evenly spread, first and last kept). Rows: zeroed F/T then TCP;
  unfilled rows are zero with mask 0. Robots without a F/T sensor get empty windows
  (`RobotSchema.ee_allowed`) and zero F/T.
- Action of the frame of tick k: the joint positions and gripper command of the next native tick
  k+1 whenever that tick belongs to the demonstration (its timestamp increases, it is not past
  finish_time, it is no more than 500 ms away) and has a joint and a gripper sample, even when its
  frame was dropped for another stream (e.g. a NaN TCP sample). Otherwise the next kept frame's;
  an episode's last frame then uses its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from converters.rh20t.reader import Stream
from lerobot_kepler.spec.features import EE_WINDOW_ROWS, FT_DIM, MAX_JOINTS, STATE_DIM, TCP_DIM

GAP_MS = 500
MIN_EPISODE_FRAMES = 10


@dataclass
class SceneStreams:
    """Inputs of one scene. joint [n,14] (q, dq); gripper [n,2] (width m, command m); tcp [n,7];
    ft [n,6] or None (no F/T sensor); high_freq [n,13] (zeroed F/T, TCP) or None."""

    tick_ts: np.ndarray  # [N] int64 ms, camera frame k has time tick_ts[k]
    joint: Stream
    gripper: Stream
    tcp: Stream
    ft: Stream | None
    high_freq: Stream | None
    finish_time: int | None


@dataclass
class Episode:
    """One contiguous segment. frame_index [n] indexes the decoded camera frames; arrays are float32."""

    frame_index: np.ndarray
    segment: int
    state: np.ndarray  # [n, 8]
    joint_velocity: np.ndarray  # [n, 7]
    tcp_pose: np.ndarray  # [n, 7]
    force_torque: np.ndarray  # [n, 6]
    ee_window: np.ndarray  # [n, 13, 13]
    ee_window_mask: np.ndarray  # [n, 13]
    ee_window_dt_ms: np.ndarray  # [n, 13]
    source_timestamp_ms: np.ndarray  # [n] int64
    action: np.ndarray  # [n, 8]

    def __len__(self) -> int:
        return len(self.frame_index)


def median_interval_ms(tick_ts: np.ndarray) -> float:
    diffs = np.diff(tick_ts)
    diffs = diffs[diffs > 0]
    return float(np.median(diffs)) if len(diffs) else 100.0


def match_samples(sample_ts: np.ndarray, tick_ts: np.ndarray, half_window_ms: float) -> np.ndarray:
    """Index of each tick's sample (exact, else nearest with |dt| < half_window_ms), -1 for none. [N] int64."""
    if len(sample_ts) == 0:
        return np.full(len(tick_ts), -1, dtype=np.int64)
    right = np.clip(np.searchsorted(sample_ts, tick_ts, side="left"), 0, len(sample_ts) - 1)
    left = np.clip(right - 1, 0, len(sample_ts) - 1)
    d_left = np.abs(sample_ts[left] - tick_ts)
    d_right = np.abs(sample_ts[right] - tick_ts)
    best = np.where(d_left <= d_right, left, right)  # ties -> earlier sample
    dist = np.minimum(d_left, d_right)
    return np.where(dist < half_window_ms, best, -1).astype(np.int64)


def even_subsample(n: int, rows: int = EE_WINDOW_ROWS) -> np.ndarray:
    """Indices kept of n > rows samples: round(linspace(0, n - 1, rows)); all of them otherwise."""
    if n <= rows:
        return np.arange(n)
    return np.round(np.linspace(0, n - 1, rows)).astype(np.int64)


def ee_windows(high_freq: Stream | None, tick_ts: np.ndarray, kept: np.ndarray, interval_ms: float):
    """Windows of the kept ticks: (window [n,13,13], mask [n,13], dt_ms [n,13]) float32."""
    n = len(kept)
    window = np.zeros((n, EE_WINDOW_ROWS, FT_DIM + TCP_DIM), dtype=np.float32)
    mask = np.zeros((n, EE_WINDOW_ROWS), dtype=np.float32)
    dt = np.zeros((n, EE_WINDOW_ROWS), dtype=np.float32)
    if high_freq is None or len(high_freq) == 0:
        return window, mask, dt
    for row, k in enumerate(kept):
        start = tick_ts[k]
        has_next = k + 1 < len(tick_ts) and 0 < tick_ts[k + 1] - start <= GAP_MS
        end = tick_ts[k + 1] if has_next else start + interval_ms
        lo = np.searchsorted(high_freq.ts, start, side="left")
        hi = np.searchsorted(high_freq.ts, end, side="left")
        picked = lo + even_subsample(hi - lo)
        count = len(picked)
        window[row, :count] = high_freq.values[picked]
        mask[row, :count] = 1.0
        dt[row, :count] = high_freq.ts[picked] - start
    return window, mask, dt


def segment_bounds(ts: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of `ts` with no step > GAP_MS."""
    if len(ts) == 0:
        return []
    cuts = np.flatnonzero(np.diff(ts) > GAP_MS) + 1
    edges = [0, *cuts.tolist(), len(ts)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def build_episodes(streams: SceneStreams, num_frames: int, has_force_sensor: bool) -> tuple[list[Episode], dict]:
    """Episodes of a scene and counts of dropped ticks (for the report).

    num_frames: decoded camera frames; ticks beyond min(num_frames, len(tick_ts)) are cut.
    """
    n_ticks = min(num_frames, len(streams.tick_ts))
    tick_ts = streams.tick_ts[:n_ticks]
    interval = median_interval_ms(tick_ts)
    half = interval / 2.0

    keep = np.ones(n_ticks, dtype=bool)
    # Frames whose timestamp does not advance cannot be placed in time: drop them.
    increasing = np.ones(n_ticks, dtype=bool)
    increasing[1:] = tick_ts[1:] > np.maximum.accumulate(tick_ts)[:-1]
    dropped = {"non_increasing_timestamp": int((~increasing).sum())}
    keep &= increasing
    after = after_finish(tick_ts, streams.finish_time)
    if streams.finish_time is not None:
        dropped["after_finish_time"] = int((after & keep).sum())
    keep &= ~after
    in_demo = keep.copy()  # the demonstration's native ticks, whatever their streams hold

    required = {"joint": streams.joint, "gripper": streams.gripper, "tcp": streams.tcp}
    if has_force_sensor and streams.ft is not None:
        required["force_torque"] = streams.ft
    matched = {}
    for name, stream in required.items():
        idx = match_samples(stream.ts, tick_ts, half)
        dropped[f"no_{name}_sample"] = int((keep & (idx < 0)).sum())
        keep &= idx >= 0
        matched[name] = idx

    action_tick = _action_ticks(tick_ts, in_demo, matched)
    kept_all = np.flatnonzero(keep)
    episodes = []
    short = 0
    for seg, (a, b) in enumerate(segment_bounds(tick_ts[kept_all])):
        kept = kept_all[a:b]
        if len(kept) < MIN_EPISODE_FRAMES:
            short += len(kept)
            continue
        episodes.append(_episode(streams, tick_ts, kept, matched, action_tick, seg, interval, has_force_sensor))
    dropped["short_segment"] = short
    return episodes, {k: v for k, v in dropped.items() if v}


def after_finish(tick_ts: np.ndarray, finish_time: int | None) -> np.ndarray:
    """[N] bool: ticks past metadata finish_time (not part of the demonstration)."""
    return np.zeros(len(tick_ts), dtype=bool) if finish_time is None else tick_ts > finish_time


def _action_ticks(tick_ts: np.ndarray, in_demo: np.ndarray, matched: dict[str, np.ndarray]) -> np.ndarray:
    """[N] int64: the tick whose joint and gripper samples are tick k's action (the next native tick
    k+1, see the module docstring), or -1 where k+1 cannot serve (then the next kept frame does)."""
    nxt = np.minimum(np.arange(1, len(tick_ts) + 1), len(tick_ts) - 1)
    usable = (
        (np.arange(len(tick_ts)) + 1 < len(tick_ts))
        & in_demo[nxt]
        & (tick_ts[nxt] - tick_ts <= GAP_MS)
        & (matched["joint"][nxt] >= 0)
        & (matched["gripper"][nxt] >= 0)
    )
    return np.where(usable, nxt, -1)


def _episode(streams, tick_ts, kept, matched, action_tick, segment, interval, has_force_sensor) -> Episode:
    idx = {k: v[kept] for k, v in matched.items()}
    joint = streams.joint.values[idx["joint"]]
    gripper = streams.gripper.values[idx["gripper"]]
    n = len(kept)
    state = np.zeros((n, STATE_DIM), dtype=np.float32)
    state[:, :MAX_JOINTS] = joint[:, :MAX_JOINTS]
    state[:, MAX_JOINTS] = gripper[:, 0]
    # Action source tick: the next native tick where it serves, else the next kept frame (last: own).
    source = action_tick[kept]
    source = np.where(source >= 0, source, kept[np.concatenate([np.arange(1, n), [n - 1]])])
    action = np.zeros((n, STATE_DIM), dtype=np.float32)
    action[:, :MAX_JOINTS] = streams.joint.values[matched["joint"][source], :MAX_JOINTS]
    action[:, MAX_JOINTS] = streams.gripper.values[matched["gripper"][source], 1]
    if "force_torque" in idx:
        force_torque = streams.ft.values[idx["force_torque"]].astype(np.float32)
    else:
        force_torque = np.zeros((n, FT_DIM), dtype=np.float32)
    window, mask, dt = ee_windows(streams.high_freq if has_force_sensor else None, tick_ts, kept, interval)
    return Episode(
        frame_index=kept,
        segment=segment,
        state=state,
        joint_velocity=joint[:, MAX_JOINTS:].astype(np.float32),
        tcp_pose=streams.tcp.values[idx["tcp"]].astype(np.float32),
        force_torque=force_torque,
        ee_window=window,
        ee_window_mask=mask,
        ee_window_dt_ms=dt,
        source_timestamp_ms=tick_ts[kept].astype(np.int64),
        action=action,
    )
