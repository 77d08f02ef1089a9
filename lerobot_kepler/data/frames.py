"""Decode a LeRobot dataset's camera frames once, sequentially, with PyAV.

Random access through `LeRobotDataset.__getitem__` seeks per frame; a probe needs every frame
once, so each mp4 file is decoded front to back (from the keyframe before the first wanted row) and its
frames are matched to the dataset rows whose time (episode `from_timestamp` + row `timestamp`) is nearest. A row without a decoded frame
within `tolerance_s` raises, naming the file. Decoding runs ahead of the consumer on a background
thread (`prefetch` batches), so a backbone consuming the batches overlaps with it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata


def _file_queries(root: Path, video_key: str, episode_index: np.ndarray, timestamp: np.ndarray):
    """{video file: (query times [K] sorted, row indices [K])} for all rows."""
    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    episodes = meta.episodes
    per_file: dict[Path, list] = {}
    for ep in np.unique(episode_index):
        record = episodes[int(ep)]
        path = root / meta.get_video_file_path(int(ep), video_key)
        rows = np.flatnonzero(episode_index == ep)
        times = record[f"videos/{video_key}/from_timestamp"] + timestamp[rows]
        per_file.setdefault(path, []).append((times, rows))
    out = {}
    for path, parts in per_file.items():
        times = np.concatenate([t for t, _ in parts])
        rows = np.concatenate([r for _, r in parts])
        order = np.argsort(times, kind="stable")
        out[path] = (times[order], rows[order])
    return out


def _decode_matched(path: Path, times: np.ndarray, rows: np.ndarray, tolerance_s: float):
    """Yield (row, frame [H, W, 3] uint8) for each query, frames decoded in order once."""
    try:
        container = av.open(str(path))
    except (OSError, av.error.FFmpegError) as err:
        raise ValueError(f"{path}: cannot open video ({err})") from err
    with container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        # Rows from the middle of a file (one shard of a sharded pass): start at the keyframe before
        # them, not at the file's first frame. A frame decodes the same from there as from the start.
        start = times[0] - 2 * tolerance_s
        if start > 0 and stream.time_base is not None:
            container.seek(int(start / stream.time_base), stream=stream, backward=True, any_frame=False)
        previous = None  # (time, frame [H, W, 3] uint8) of the last decoded frame
        q = 0
        for frame in _decoded(container, stream, path):
            now = float(frame.time)
            # A query belongs to `previous` when it is nearer to it than to the frame just decoded.
            while q < len(times) and previous is not None and times[q] <= (previous[0] + now) / 2:
                yield _checked(path, rows[q], times[q], previous, tolerance_s)
                q += 1
            if q >= len(times):
                return
            previous = (now, frame.to_ndarray(format="rgb24"))
        while q < len(times) and previous is not None:
            yield _checked(path, rows[q], times[q], previous, tolerance_s)
            q += 1
    if q < len(times):
        raise ValueError(f"{path}: no decodable frames for {len(times) - q} rows")


def _decoded(container, stream, path: Path):
    """container.decode(stream); a decode error (truncated or damaged file) names the video (badinput)."""
    try:
        yield from container.decode(stream)
    except av.error.FFmpegError as err:
        raise ValueError(f"{path}: cannot decode video ({err})") from err


def _checked(path: Path, row: int, query: float, frame: tuple, tolerance_s: float):
    if abs(frame[0] - query) > tolerance_s:
        raise ValueError(f"{path}: row {row} wants t={query:.3f}s, nearest decoded frame is t={frame[0]:.3f}s")
    return int(row), frame[1]


def _ahead(batches: Iterator, depth: int) -> Iterator:
    """`batches`, produced by a background thread up to `depth` items ahead of the consumer.

    Decoding (PyAV releases the GIL inside FFmpeg) then overlaps the backbone's forward pass on the
    caller's thread. An exception in the producer is re-raised here; a consumer that stops early
    (break, error) stops the producer at its next item."""
    items: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def produce():
        try:
            for item in batches:
                while not stop.is_set():
                    try:
                        items.put((True, item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            items.put((True, done))
        except BaseException as err:  # handed to the consumer, which raises it
            items.put((False, err))

    worker = threading.Thread(target=produce, name="kepler-decode", daemon=True)
    worker.start()
    try:
        while True:
            ok, item = items.get()
            if not ok:
                raise item
            if item is done:
                return
            yield item
    finally:
        stop.set()
        while worker.is_alive():  # unblock a producer waiting on a full queue
            try:
                items.get_nowait()
            except queue.Empty:
                worker.join(timeout=0.1)


def iter_frames(root: Path, video_key: str, episode_index: np.ndarray, timestamp: np.ndarray,
                batch_size: int = 32, tolerance_s: float | None = None, fps: int | None = None,
                prefetch: int = 2) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield (row indices [B], frames [B, H, W, 3] uint8) covering every row exactly once.

    `tolerance_s` defaults to half a frame period at `fps` (or 20 ms without fps). Up to `prefetch`
    batches are decoded ahead on a background thread (0 = decode on the caller's thread)."""
    batches = _iter_batches(Path(root), video_key, episode_index, timestamp, batch_size,
                            tolerance_s if tolerance_s is not None else (0.5 / fps if fps else 0.02))
    return _ahead(batches, prefetch) if prefetch > 0 else batches


def _iter_batches(root: Path, video_key: str, episode_index: np.ndarray, timestamp: np.ndarray,
                  batch_size: int, tolerance: float) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    batch_rows, batch_frames = [], []
    for path, (times, rows) in _file_queries(root, video_key, episode_index, timestamp).items():
        for row, image in _decode_matched(path, times, rows, tolerance):
            batch_rows.append(row)
            batch_frames.append(image)
            if len(batch_rows) == batch_size:
                yield np.array(batch_rows), np.stack(batch_frames)
                batch_rows, batch_frames = [], []
    if batch_rows:
        yield np.array(batch_rows), np.stack(batch_frames)
