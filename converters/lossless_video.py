"""The camera stream's encoding for simulator recordings: lossless, so a decoded frame is the rendered one.

x265 lossless=1 in gbrp (RGB planes, no chroma subsampling): the latent computed live from a render can be
checked for equality with the one computed from the dataset (tests/closed_loop/test_study.py), and the
recorded frames are exactly what the simulator showed.
"""

from __future__ import annotations

from lerobot.configs.video import RGBEncoderConfig


def lossless_video() -> RGBEncoderConfig:
    return RGBEncoderConfig(vcodec="hevc", pix_fmt="gbrp", crf=None, g=2,
                            extra_options={"x265-params": "lossless=1:log-level=error"})
