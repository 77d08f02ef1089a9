"""Video encoder settings handed to `LeRobotDataset.create`, and a PSNR helper.

Encoding dominates conversion time (huggingface/lerobot#1434). Three settings, all through the real
LeRobotDataset writer:
- "baseline": LeRobot 0.6.1 defaults: every frame is written as a PNG, and `save_episode`
  encodes the PNGs with libsvtav1 (crf 30, g=2, preset 12).
- "fast" (the converter's default): `streaming_encoding=True` feeds frames straight to a PyAV
  encoder thread (no PNG round trip) and libx264 `preset=ultrafast`, crf 23, g=2 (LeRobot's
  keyframe interval, so random access stays cheap when training), with CABAC entropy coding put
  back (ultrafast turns it off): it is lossless, so the decoded frames are bit-identical to
  ultrafast's, and the files are about 8% smaller. On camera-like 640x360 footage (texture +
  sensor noise) crf 23 gives about LeRobot's default size at a higher PSNR, several times faster
  than SVT-AV1 (bench/converter.py; crf 18 gave files 2-3x larger).
- "av1": streaming, with LeRobot's own codec settings (libsvtav1 crf 30, g=2, preset 12): the
  default's files and quality without the PNG round trip, slower than "fast".
The streamed settings run through converters/rh20t/streaming.py (LeRobot's streaming encoder with
the image statistics of its default path, once per episode instead of per frame). The encoder queue
is made large enough that the streaming encoder never drops a frame (it drops on a full queue), at
the cost of holding up to one episode's frames twice in memory.
"""

from __future__ import annotations

import numpy as np

ENCODER_SETTINGS = {  # name: what it does (bench/converter.py records it beside its figures)
    "fast": "streaming, libx264 ultrafast + CABAC, crf 23 g 2",
    "baseline": "LeRobot 0.6.1 default: PNG frames, libsvtav1 preset 12 crf 30 g 2 at save_episode",
    "av1": "streaming, libsvtav1 preset 12 crf 30 g 2 (LeRobot's codec settings, no PNG)",
}
ENCODERS = tuple(ENCODER_SETTINGS)
# StreamingVideoEncoder drops frames when its queue stays full for 0.1 s; the converter produces
# frames faster than any encoder, so the queue must hold a whole episode.
STREAMING_QUEUE_FRAMES = 1 << 20
_STREAMING_CODECS = {
    "fast": {"vcodec": "h264", "preset": "ultrafast", "crf": 23, "g": 2, "extra_options": {"coder": 1}},  # coder 1: CABAC
    "av1": {"vcodec": "libsvtav1", "preset": 12, "crf": 30, "g": 2},
}


def create_kwargs(encoder: str) -> dict:
    """Keyword arguments of `LeRobotDataset.create` for an encoder setting name."""
    if encoder not in ENCODER_SETTINGS:
        raise ValueError(f"unknown encoder setting {encoder!r}; choose one of {ENCODERS}")
    if encoder == "baseline":
        return {}
    from lerobot.configs import RGBEncoderConfig  # lerobot.configs imports torch: only where a dataset is written

    return {
        "rgb_encoder": RGBEncoderConfig(**_STREAMING_CODECS[encoder]),
        "streaming_encoding": True,
        "encoder_queue_maxsize": STREAMING_QUEUE_FRAMES,
    }


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (scikit-image's) of two uint8 image stacks of the same shape, over the whole
    stack (one mean squared error); inf when they are equal."""
    from skimage.metrics import peak_signal_noise_ratio  # loads scipy.stats (about 1 s): only where PSNR is measured

    with np.errstate(divide="ignore"):  # equal stacks: mse 0, PSNR inf
        return float(peak_signal_noise_ratio(a, b, data_range=255))


def quiet_ffmpeg() -> None:
    """Keep FFmpeg to errors: LeRobot re-installs FFmpeg's default log callback after each episode,
    which otherwise prints libx264's statistics for every episode; FFmpeg's own level (PyAV's
    `set_libav_level`, AV_LOG_ERROR) keeps that callback to errors."""
    import av.logging  # here, not at the top: the CLIs read ENCODERS before parsing, and --help loads no codec

    av.logging.set_libav_level(av.logging.ERROR)
