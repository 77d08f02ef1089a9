"""LeRobot's streaming video encoder, with the video statistics of LeRobot's default path.

LeRobot 0.6.1's streaming encoder thread (`video_utils._CameraEncoderThread`) folds every frame
into a `RunningQuantileStats` (5000-bin histograms per channel, rebinned in a Python loop whenever
the range grows): about 2.5 ms a 320x180 frame here, more than x264 ultrafast takes to encode it,
and on short scenes the converter's critical path (bench/converter.py). LeRobot's default writer
(PNG frames, `compute_episode_stats`) computes the image statistics once per episode instead, from
evenly sampled frames (`sample_indices`, downsampled by `auto_downsample_height_width`) with
`get_feature_stats`. The thread here encodes as LeRobot's does (same codec options, pixel format,
pts and time base) and returns those default-path statistics from downsampled copies it keeps
(160x90 for 320x180 frames), so a converted dataset's image stats equal the ones LeRobot's default
writer gives on the same frames (tests/converters/test_encoders.py).

It plugs in through `LeRobotDataset._build_streaming_encoder`, the factory `create` calls; the
episode buffer, parquet and metadata writes and the concatenation of episode videos stay LeRobot's.
An episode may carry its own CRF (`ConverterDataset.add_episode(frames, crf=...)`: the "fast"
setting's per-scene CRF, converters/rh20t/video.py); its other codec options are the dataset's.

Two costs of LeRobot's `_save_episode_data` go (`lean_episode_rows`): it passes each episode through
`embed_images`, a per-row `datasets` map (with a schema round trip and a fingerprint per row) that
embeds image files into the table; with no image feature (the converter's camera is a video) it
returns the table unchanged, and was the largest cost of a short scene's conversion (the profile
in bench/results/converter.json); and `datasets.Dataset.from_dict` hashes every row for a
fingerprint that nothing reads there. `ConverterDataset.add_episode` skips both for datasets whose
features need no embedding (checked once per dataset), and only inside its own `save_episode`;
the rows written are the same (tests/converters/test_streaming.py).
Feeding, finishing and cancelling are StreamingVideoEncoder's own; only the thread differs, and
`ConverterDataset.add_episode` ends the threads' input before `save_episode`, so they flush and
compute the image statistics while LeRobot computes the other features' (LeRobot sends the end of
input only when `save_episode` waits for the video).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import shutil
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import lerobot.datasets.dataset_writer as lerobot_writer
from datasets.features.features import require_storage_embed
from lerobot.datasets.compute_stats import auto_downsample_height_width, get_feature_stats, sample_indices
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import StreamingVideoEncoder, _CameraEncoderThread

logger = logging.getLogger(__name__)


class _SampledStatsThread(_CameraEncoderThread):
    """Encodes one camera's episode from its queue; puts ("ok", stats | None) or ("error", msg).

    Frames: RGB uint8 [H, W, 3] (what the converter feeds); stats as `get_feature_stats` over
    images [n, 3, h, w] with axis (0, 2, 3), shapes [1, 3, 1, 1] (count [1]), None under 2 frames.
    `crf`: this episode's, in place of the encoder config's (None: the config's)."""

    crf: int | None = None

    def run(self) -> None:
        container = stream = None
        kept = []  # downsampled [3, h, w] copies, for the episode's statistics
        try:
            while True:
                try:
                    frame = self.frame_queue.get(timeout=1)
                except queue.Empty:
                    if self.stop_event.is_set():  # cancel_episode
                        break
                    continue
                if frame is None:  # finish_episode's sentinel
                    break
                if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
                    raise ValueError(f"expected RGB uint8 [H, W, 3] frames, got {frame.dtype} {frame.shape}")
                if container is None:
                    Path(self.video_path).parent.mkdir(parents=True, exist_ok=True)
                    container = av.open(str(self.video_path), "w")
                    options = self.video_encoder.get_codec_options(self.encoder_threads, as_strings=True)
                    if self.crf is not None:
                        options["crf"] = str(self.crf)
                    stream = container.add_stream(self.video_encoder.vcodec, self.fps, options=options)
                    stream.pix_fmt = self.video_encoder.pix_fmt
                    stream.height, stream.width = frame.shape[:2]
                    stream.time_base = Fraction(1, self.fps)
                video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24")
                video_frame.pts = len(kept)
                video_frame.time_base = Fraction(1, self.fps)
                container.mux(stream.encode(video_frame))
                kept.append(np.ascontiguousarray(auto_downsample_height_width(frame.transpose(2, 0, 1))))
            if stream is not None:
                container.mux(stream.encode())  # flush
            if container is not None:
                container.close()
            stats = None
            if len(kept) >= 2:
                sampled = np.stack([kept[i] for i in sample_indices(len(kept))])
                stats = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
            self.result_queue.put(("ok", stats))
        except Exception as err:
            logger.error("encoder thread error: %s", err)
            if container is not None:
                with contextlib.suppress(Exception):
                    container.close()
            self.result_queue.put(("error", str(err)))


class SampledStatsStreamingEncoder(StreamingVideoEncoder):
    """StreamingVideoEncoder whose per-camera threads are `_SampledStatsThread`s (RGB cameras only);
    `crf`, when set, is the CRF of the episodes started from then on."""

    crf: int | None = None

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None) -> None:
        if depth_video_keys:
            raise ValueError(f"depth videos {depth_video_keys} are not supported by the converter's encoder")
        if self._episode_active:
            self.cancel_episode()
        self._dropped_frames.clear()
        for key in video_keys:
            self._frame_queues[key] = queue.Queue(maxsize=self.queue_maxsize)
            self._result_queues[key] = queue.Queue(maxsize=1)
            self._stop_events[key] = threading.Event()
            self._video_paths[key] = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
            self._threads[key] = _SampledStatsThread(
                self._video_paths[key], self.fps, self._rgb_encoder, self._frame_queues[key],
                self._result_queues[key], self._stop_events[key], self._encoder_threads,
            )
            self._threads[key].crf = self.crf
            self._threads[key].start()
        self._episode_active = True

    def end_input(self) -> None:
        """No more frames this episode: the threads flush and compute their statistics now.
        (finish_episode's own sentinel then lands in a finished thread's queue, cleared by _cleanup.)"""
        for frame_queue in self._frame_queues.values():
            frame_queue.put(None)


def needs_embedding(features: dict) -> bool:
    """Whether a LeRobot feature dict has a column `embed_images` embeds (`datasets`' own predicate)."""
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    return any(require_storage_embed(f) for f in get_hf_features_from_features(features).values())


@contextlib.contextmanager
def lean_episode_rows(embedding: bool):
    """While LeRobot writes an episode's rows of a dataset without an embedded column (`embedding` False):
    its `embed_images` would return the table it was given, one `datasets` map step per row later, so it
    is skipped; and the throwaway `datasets.Dataset` the rows pass through gets a random fingerprint (what
    `datasets` itself falls back to) instead of a dill hash of every row: the fingerprint only names the
    cache files of later transforms, and that Dataset is turned into an arrow table with none."""
    if embedding:
        yield
        return
    import datasets.arrow_dataset as hf_dataset
    from datasets.fingerprint import generate_random_fingerprint

    embed, fingerprint = lerobot_writer.embed_images, hf_dataset.generate_fingerprint
    lerobot_writer.embed_images = lambda dataset: dataset
    hf_dataset.generate_fingerprint = lambda dataset: generate_random_fingerprint()
    try:
        yield
    finally:
        lerobot_writer.embed_images, hf_dataset.generate_fingerprint = embed, fingerprint


class DeferredVideoJoins:
    """LeRobot's `_save_episode_video` joins each episode's mp4 to the current video file by re-muxing the
    whole file so far (`concatenate_video_files([file, episode], file)`): a shard's re-muxing grows with the
    square of its episodes. While an episode is saved (`joining`), that join is queued instead (the episode's
    mp4 kept aside, LeRobot deleting its folder), the file's size as LeRobot reads it includes the queued
    episodes (so it starts a new file where it would have), and `flush` joins each file's queue in one
    re-mux: once per file instead of once per episode. The metadata (timestamps from each episode's own
    duration) is LeRobot's unchanged."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.queued: dict[Path, list[Path]] = {}

    def _join(self, inputs, output, *args, **kwargs) -> None:
        file, episode = (Path(p) for p in inputs)
        if file != Path(output) or len(inputs) != 2:  # not the writer's append: LeRobot's own
            return self._concatenate(inputs, output, *args, **kwargs)
        kept = Path(tempfile.mkdtemp(dir=self.root, prefix=".queued_")) / episode.name
        episode.rename(kept)
        self.queued.setdefault(file, []).append(kept)

    def _size_in_mb(self, path) -> float:
        return sum(p.stat().st_size for p in (Path(path), *self.queued.get(Path(path), []))) / 1024**2

    @contextlib.contextmanager
    def joining(self):
        self._concatenate, size = lerobot_writer.concatenate_video_files, lerobot_writer.get_file_size_in_mb
        lerobot_writer.concatenate_video_files, lerobot_writer.get_file_size_in_mb = self._join, self._size_in_mb
        try:
            yield
        finally:
            lerobot_writer.concatenate_video_files, lerobot_writer.get_file_size_in_mb = self._concatenate, size

    def flush(self) -> None:
        """Join every queued episode to its file, in order, one re-mux per file."""
        from lerobot.datasets.video_utils import concatenate_video_files

        for file, episodes in self.queued.items():
            concatenate_video_files([file, *episodes], file)
            for episode in episodes:
                shutil.rmtree(episode.parent)
        self.queued.clear()


class ConverterDataset(LeRobotDataset):
    """LeRobotDataset whose `create(..., streaming_encoding=True)` streams through
    `SampledStatsStreamingEncoder`, and whose episode videos join their file once per file
    (`DeferredVideoJoins`, flushed by `finalize`); everything else is LeRobot's."""

    def add_episode(self, frames, crf: int | None = None) -> None:
        """`add_frame` each frame dict, then `save_episode`; streamed videos finish alongside the stats.
        `crf`: the episode's video CRF (streamed settings only; None: the setting's own)."""
        encoder = self.writer._streaming_encoder  # None unless streaming_encoding
        if crf is not None and encoder is None:
            raise ValueError("a per-episode crf needs a streamed encoder setting")
        if encoder is not None:
            encoder.crf = crf
        for frame in frames:
            self.add_frame(frame)
        if encoder is not None:
            encoder.end_input()
        if not hasattr(self, "_embedding"):  # once per dataset
            self._embedding = needs_embedding(self.meta.features)
            self._joins = DeferredVideoJoins(self.root)
        with lean_episode_rows(self._embedding), self._joins.joining():
            self.save_episode()

    def finalize(self) -> None:
        """LeRobot's `finalize`, after the queued video joins (every video file complete)."""
        if hasattr(self, "_joins"):
            self._joins.flush()
        super().finalize()

    @staticmethod
    def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, encoder_queue_maxsize, encoder_threads):
        return SampledStatsStreamingEncoder(fps=fps, rgb_encoder=rgb_encoder, depth_encoder=depth_encoder,
                                            queue_maxsize=encoder_queue_maxsize, encoder_threads=encoder_threads)
