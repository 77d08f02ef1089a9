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
    from converters.rh20t.synth import SceneSpec, generate_scene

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
