"""Every `--encoder` setting writes the codec it names, decodes close to the source, and leaves every
non-video value identical (the encoder changes pixels only). The streamed settings' image statistics
are those of LeRobot's default path ("baseline": PNG frames, `compute_episode_stats`) exactly."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from converters.rh20t.reader import decode_frames, load_pickled_npy
from converters.rh20t.video import ENCODERS, psnr_db
from lerobot_kepler.spec import features as kf

CODEC = {"fast": "h264", "baseline": "av1", "av1": "av1"}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene

    src = tmp_path_factory.mktemp("enc_src")
    generate_scene(src, SceneSpec(cfg=3, n_frames=12, image_size=(96, 64), seed=4))
    return src


def test_encoder_settings(scene, tmp_path, columns_of, frames_of):
    from converters.rh20t.convert import convert

    assert set(ENCODERS) == set(CODEC)
    columns, image_stats = {}, {}
    for encoder in ENCODERS:
        report = convert(scene, tmp_path / encoder, encoder=encoder)["scenes"][0]
        root = tmp_path / encoder / "rh20t_cfg3"
        (video,) = (root / "videos").rglob("*.mp4")
        with av.open(str(video)) as container:
            assert container.streams.video[0].codec_context.codec.canonical_name == CODEC[encoder], encoder
        cam = next(scene.rglob(f"cam_{report['camera']}"))
        ticks = np.asarray(load_pickled_npy(cam / "timestamps.npy")["color"])
        columns[encoder] = columns_of(root)
        image_stats[encoder] = json.loads((root / "meta/stats.json").read_text())[kf.IMAGE]
        k = np.searchsorted(ticks, columns[encoder][kf.SOURCE_TIMESTAMP_MS].reshape(-1))
        assert psnr_db(frames_of(root, step=3), decode_frames(cam / "color.mp4", (96, 64))[0][k][::3]) > 30.0, encoder
    for encoder in ENCODERS[1:]:
        for name, values in columns[ENCODERS[0]].items():
            np.testing.assert_array_equal(columns[encoder][name], values, err_msg=f"{encoder}: {name}")
    for encoder in ENCODERS:
        assert image_stats[encoder] == image_stats["baseline"], encoder


def test_the_fast_settings_cabac_shrinks_the_files_and_leaves_every_decoded_frame_as_ultrafasts(tmp_path):
    """"fast" is x264 ultrafast with CABAC put back: a lossless change of the entropy coder, so the frames (and
    every test's inputs) stay those of plain ultrafast while the files shrink."""
    from fractions import Fraction

    from converters.rh20t.video import create_kwargs

    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (96, 320, 3), dtype=np.uint8)
    clip = [np.roll(texture, 2 * t, axis=1)[:, :160] for t in range(16)]  # a panning texture, 160x96
    fast = create_kwargs("fast")["rgb_encoder"].get_codec_options(as_strings=True)
    plain = {k: v for k, v in fast.items() if k != "coder"}
    assert fast["coder"] == "1" and fast["preset"] == "ultrafast"

    def encode(options: dict, path) -> np.ndarray:
        with av.open(str(path), "w") as out:
            stream = out.add_stream("h264", 10, options=options)
            stream.pix_fmt, stream.height, stream.width = "yuv420p", 96, 160
            for i, image in enumerate(clip):
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                frame.pts, frame.time_base = i, Fraction(1, 10)
                out.mux(stream.encode(frame))
            out.mux(stream.encode())
        with av.open(str(path)) as src:
            return np.stack([f.to_ndarray(format="rgb24") for f in src.decode(video=0)])

    with_cabac, without = encode(fast, tmp_path / "cabac.mp4"), encode(plain, tmp_path / "cavlc.mp4")
    assert np.array_equal(with_cabac, without)
    assert (tmp_path / "cabac.mp4").stat().st_size < 0.97 * (tmp_path / "cavlc.mp4").stat().st_size
