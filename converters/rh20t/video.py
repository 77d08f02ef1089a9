"""Video encoder settings handed to `LeRobotDataset.create`, and a PSNR helper.

Encoding dominates conversion time (huggingface/lerobot#1434). Three settings, all through the real
LeRobotDataset writer:
- "baseline": LeRobot 0.6.1 defaults: every frame is written as a PNG, and `save_episode`
  encodes the PNGs with libsvtav1 (crf 30, g=2, preset 12).
- "fast" (the converter's default): `streaming_encoding=True` feeds frames straight to a PyAV
  encoder thread (no PNG round trip) and libx264 `preset=ultrafast`, g=2 (LeRobot's keyframe
  interval, so random access stays cheap when training), with CABAC entropy coding put back
  (ultrafast turns it off): it is lossless, so the decoded frames are bit-identical to
  ultrafast's, and the files are about 8% smaller. The CRF is chosen per scene (`scene_crf`):
  x264's bits against SVT-AV1's differ with the content (a static texture: about equal at crf 23;
  a moving one or stronger sensor noise: 1.4-1.8x), so one constant CRF either overshoots LeRobot's
  default size on noisy footage or throws away quality on clean footage. A probe encodes a few
  keyframe pairs of the scene (one per 50 frames, 2 to 4) with LeRobot's default codec and with
  x264 at the CRFs of CRF_RANGE, and keeps the lowest CRF whose bytes are at most PROBE_SIZE_RATIO
  times AV1's. Each scene's CRF is in conversion_report.json (`video_crf`) and in the stream's own
  x264 settings; info.json's `video.crf` is the setting's, the lowest of the range.
- "av1": streaming, with LeRobot's own codec settings (libsvtav1 crf 30, g=2, preset 12): the
  default's files and quality without the PNG round trip, slower than "fast".
The streamed settings run through converters/rh20t/streaming.py (LeRobot's streaming encoder with
the image statistics of its default path, once per episode instead of per frame). The encoder queue
is made large enough that the streaming encoder never drops a frame (it drops on a full queue), at
the cost of holding up to one episode's frames twice in memory.
"""

from __future__ import annotations

import os

import numpy as np

ENCODER_SETTINGS = {  # name: what it does (bench/converter.py records it beside its figures)
    "fast": "streaming, libx264 ultrafast + CABAC, g 2, crf 23-30 per scene (the lowest within 1.35x of "
            "libsvtav1 crf 30's bytes on a probe of 2-4 keyframe pairs)",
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


# "fast"'s per-scene CRF: from 23 (the files of a clean camera-like scene come out at about AV1's size,
# at a higher PSNR) to 30 (LeRobot's own CRF number)
CRF_RANGE = range(23, 31)
# Keyframe pairs (g=2: an I and a P frame each) spread over the scene: one per 50 frames, 2 to 4, so the
# probe's AV1 encode (about 8x x264's time a frame here, plus its set-up) stays a few % of the scene's work
PROBE_PAIRS = (2, 4)
PROBE_FRAMES_PER_PAIR = 50
# The probe's bytes ratio (4 pairs) came within 6% of the whole 200-frame scene's on the bench's corpora
# (bench/converter.py), so aiming at 1.35 keeps whole scenes under the 1.5x goal; aiming lower (1.25) cost the noisiest corpus
# its PSNR parity with AV1 for files it did not need to shrink
PROBE_SIZE_RATIO = 1.35
ADAPTIVE_CRF = ("fast",)  # the settings whose CRF `scene_crf` chooses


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


def _encoded_bytes(frames: np.ndarray, encoder, crf: int | None = None) -> int:
    """Bytes of `frames` [n, H, W, 3] uint8 encoded in memory at 10 fps with an `RGBEncoderConfig`'s codec,
    options and pixel format, as LeRobot's encoder thread writes them (`crf`: in place of the config's)."""
    import io
    from fractions import Fraction

    import av

    options = encoder.get_codec_options(as_strings=True)
    if crf is not None:
        options["crf"] = str(crf)
    buffer = io.BytesIO()
    with av.open(buffer, "w", format="mp4") as out:
        stream = out.add_stream(encoder.vcodec, 10, options=options)
        stream.pix_fmt, (stream.height, stream.width) = encoder.pix_fmt, frames.shape[1:3]
        for i, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts, frame.time_base = i, Fraction(1, 10)
            out.mux(stream.encode(frame))
        out.mux(stream.encode())
    return buffer.getbuffer().nbytes


def probe_ratios(frames: np.ndarray) -> dict[int, float]:
    """x264 "fast" bytes over LeRobot's default codec's (libsvtav1 crf 30) on consecutive frame pairs spread
    over `frames` [n, H, W, 3] uint8 (n >= 2; PROBE_PAIRS), for the CRFs of CRF_RANGE in order up to the
    first within PROBE_SIZE_RATIO (the bytes fall as the CRF rises: the rest need no encode)."""
    from lerobot.configs import RGBEncoderConfig

    pairs = min(PROBE_PAIRS[1], max(PROBE_PAIRS[0], len(frames) // PROBE_FRAMES_PER_PAIR))
    starts = np.unique(np.linspace(0, len(frames) - 2, pairs).round().astype(int))
    probe = frames[np.stack([starts, starts + 1], axis=1).reshape(-1)]  # a, a+1, b, b+1, ...: one GOP each
    reference = _encoded_bytes(probe, RGBEncoderConfig(**_STREAMING_CODECS["av1"]))
    fast = RGBEncoderConfig(**_STREAMING_CODECS["fast"])
    ratios = {}
    for crf in CRF_RANGE:
        ratios[crf] = _encoded_bytes(probe, fast, crf) / reference
        if ratios[crf] <= PROBE_SIZE_RATIO:
            break
    return ratios


def scene_crf(frames: np.ndarray) -> int:
    """"fast"'s CRF for a scene's frames [n, H, W, 3] uint8: the lowest of CRF_RANGE whose probe bytes are at
    most PROBE_SIZE_RATIO times AV1's; the highest when none is; the lowest for a scene under 2 frames."""
    if len(frames) < 2:
        return CRF_RANGE[0]
    ratios = probe_ratios(frames)
    return next((crf for crf, ratio in ratios.items() if ratio <= PROBE_SIZE_RATIO), CRF_RANGE[-1])


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio (scikit-image's) of two uint8 image stacks of the same shape, over the whole
    stack (one mean squared error); inf when they are equal."""
    from skimage.metrics import peak_signal_noise_ratio  # loads scipy.stats (about 1 s): only where PSNR is measured

    with np.errstate(divide="ignore"):  # equal stacks: mse 0, PSNR inf
        return float(peak_signal_noise_ratio(a, b, data_range=255))


def quiet_ffmpeg() -> None:
    """Keep FFmpeg to errors: LeRobot re-installs FFmpeg's default log callback after each episode,
    which otherwise prints libx264's statistics for every episode; FFmpeg's own level (PyAV's
    `set_libav_level`, AV_LOG_ERROR) keeps that callback to errors. SVT-AV1 logs on its own (its
    banner for every encoder, so for every scene's probe): SVT_LOG=1 keeps it to errors, unless the
    user set SVT_LOG."""
    import av.logging  # here, not at the top: the CLIs read ENCODERS before parsing, and --help loads no codec

    av.logging.set_libav_level(av.logging.ERROR)
    os.environ.setdefault("SVT_LOG", "1")
