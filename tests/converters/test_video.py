"""converters/rh20t/video.py's helpers: FFmpeg kept to errors under LeRobot's log callback, and PSNR."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from converters.rh20t.video import psnr_db

# Encodes five frames with libx264 under FFmpeg's default log callback (LeRobot puts it back after each
# episode), with or without quiet_ffmpeg(); libx264 writes its settings and statistics at info level.
ENCODE = """
import sys
import av, av.logging, numpy as np
from converters.rh20t.video import quiet_ffmpeg
av.logging.restore_default_callback()
if sys.argv[1] == "quiet":
    quiet_ffmpeg()
with av.open(sys.argv[2], "w") as out:
    stream = out.add_stream("libx264", rate=10)
    stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
    for i in range(5):
        out.mux(stream.encode(av.VideoFrame.from_ndarray(np.full((48, 64, 3), 40 * i, np.uint8), format="rgb24")))
    out.mux(stream.encode())
"""


def test_quiet_ffmpeg_keeps_libx264_statistics_off_the_terminal(tmp_path):
    stderr = {mode: subprocess.run([sys.executable, "-c", ENCODE, mode, str(tmp_path / f"{mode}.mp4")], capture_output=True,
                                   text=True, check=True, timeout=120).stderr for mode in ("loud", "quiet")}
    assert "[libx264 @" in stderr["loud"]  # the control: without it, FFmpeg prints them
    assert "[libx264 @" not in stderr["quiet"] and (tmp_path / "quiet.mp4").stat().st_size > 0


def test_psnr_is_over_the_whole_stack_and_infinite_for_equal_stacks():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (4, 16, 16, 3), dtype=np.uint8)
    b = a.copy()
    b[0] ^= 8  # one frame off by 8 levels: mse 64 / 4 frames = 16 over the stack
    assert abs(psnr_db(a, b) - 10 * np.log10(255**2 / 16)) < 1e-9
    assert psnr_db(a, a) == float("inf")


def _clip(noise: float, n: int = 12) -> np.ndarray:
    """[n, 96, 160, 3] uint8: a smooth panning gradient plus independent per-frame noise of sigma `noise`."""
    rng = np.random.default_rng(0)
    ramp = np.linspace(30, 220, 320)[None, :, None] + np.linspace(0, 20, 96)[:, None, None] + np.arange(3) * 10
    return np.stack([np.clip(np.roll(ramp, 3 * t, axis=1)[:, :160] + rng.normal(0, noise, (96, 160, 3)), 0, 255)
                     .astype(np.uint8) for t in range(n)])


def test_the_crf_follows_the_content():
    """The same scene with and without sensor noise gets another CRF (x264's bits against AV1's differ with
    the content: AV1 codes the smooth gradient far better); every CRF the probe passed over was above
    PROBE_SIZE_RATIO, and the chosen one is within it unless it is the last."""
    from converters.rh20t.video import CRF_RANGE, PROBE_SIZE_RATIO, probe_ratios, scene_crf

    chosen = {}
    for noise in (0.0, 12.0):
        ratios = probe_ratios(_clip(noise))
        chosen[noise] = scene_crf(_clip(noise))
        assert list(ratios) == list(CRF_RANGE[:len(ratios)]) and chosen[noise] == max(ratios)
        assert all(r > PROBE_SIZE_RATIO for r in list(ratios.values())[:-1])
        assert ratios[chosen[noise]] <= PROBE_SIZE_RATIO or chosen[noise] == CRF_RANGE[-1]
    assert chosen[12.0] != chosen[0.0]
    assert scene_crf(_clip(0.0, n=1)) == CRF_RANGE[0]  # nothing to probe
