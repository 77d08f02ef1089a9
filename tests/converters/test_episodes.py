"""The documented tick rules in isolation: matching tolerance, window subsample, gap split, and the
pooled-serial fallback on real files."""

from __future__ import annotations

import numpy as np

from converters.rh20t.episodes import GAP_MS, even_subsample, match_samples, segment_bounds
from converters.rh20t.reader import Stream, load_pickled_npy
from lerobot_kepler.spec import features as kf


def test_match_is_exact_else_nearest_within_half_an_interval():
    samples = np.array([0, 100, 190, 330, 400])
    ticks = np.array([100, 145, 150, 260, 265, 351, 500])
    # 100 exact; 145: 45 from 100 and from 190, a tie -> the earlier; 150 -> 190 (40 < 50);
    # 260: 70 from both neighbours -> none; 265 -> none (65); 351 -> 330 (21); 500 -> none (100)
    np.testing.assert_array_equal(match_samples(samples, ticks, 50.0), [1, 1, 2, -1, -1, 3, -1])
    assert match_samples(np.array([0, 100]), np.array([50]), 60.0)[0] == 0  # tie -> earlier sample
    assert (match_samples(np.zeros(0, np.int64), ticks, 50.0) == -1).all()


def test_even_subsample_keeps_first_and_last():
    np.testing.assert_array_equal(even_subsample(5), np.arange(5))
    picked = even_subsample(25)
    assert len(picked) == 13 == len(set(picked.tolist())) and picked[0] == 0 and picked[-1] == 24
    np.testing.assert_array_equal(picked, np.round(np.linspace(0, 24, 13)).astype(int))


def test_split_only_beyond_500_ms():
    ts = np.array([0, 100, 600, 1101, 1200])  # 500 exactly keeps together; 501 splits
    assert GAP_MS == 500
    assert segment_bounds(ts) == [(0, 3), (3, 5)]
    assert segment_bounds(np.zeros(0)) == []


def test_a_stream_without_the_cameras_serial_pools_the_others(tmp_path, columns_of):
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene

    folder = generate_scene(tmp_path / "src", SceneSpec(cfg=3, n_frames=16, image_size=(64, 48), seed=3))
    path = folder / "transformed/tcp_base.npy"
    tcp = load_pickled_npy(path)
    chosen = min(s for s in tcp if s != "045322071843")  # the camera rule's pick (no damage here)
    del tcp[chosen]
    np.save(path, tcp, allow_pickle=True)
    report = convert(tmp_path / "src", tmp_path / "out")["scenes"][0]
    assert report["status"] == "converted" and report["camera"] == chosen
    assert any("pooled" in r and "tcp_base.npy" in r for r in report["repairs"])
    cols = columns_of(tmp_path / "out/rh20t_cfg3")
    pooled = Stream(np.array([e["timestamp"] for s in sorted(tcp) for e in tcp[s]]),
                    np.stack([e["tcp"] for s in sorted(tcp) for e in tcp[s]]))
    for ts, pose in zip(cols[kf.SOURCE_TIMESTAMP_MS].reshape(-1), cols[kf.TCP_POSE], strict=True):
        near = np.abs(pooled.ts - ts)
        assert near.min() < 100  # a native sample of another serial, close in time
        assert any(np.array_equal(pose, v.astype(np.float32)) for v in pooled.values[near == near.min()])


def _stream(ts, values) -> Stream:
    return Stream(np.asarray(ts, dtype=np.int64), np.asarray(values, dtype=np.float64))


def test_action_is_the_next_native_tick_even_when_its_frame_was_dropped():
    """Tick 4's frame is dropped (no TCP sample): frame 3's action is still tick 4's joint state and
    gripper command. Tick 8 has no joint sample: frame 7 takes the next kept frame's (tick 9). Tick
    13 is past finish_time: frame 12, the last, keeps its own."""
    from converters.rh20t.episodes import SceneStreams, build_episodes

    ticks = np.arange(14) * 100
    q = np.arange(14, dtype=np.float64)[:, None] * np.ones((1, 14))
    gripper = np.stack([np.arange(14) / 100, np.arange(14) / 10 + 0.5], axis=1)  # width m, command m
    streams = SceneStreams(
        tick_ts=ticks, joint=_stream(np.delete(ticks, 8), np.delete(q, 8, axis=0)),
        gripper=_stream(ticks, gripper), tcp=_stream(np.delete(ticks, 4), np.zeros((13, 7))),
        ft=None, high_freq=None, finish_time=1200,
    )
    (episode,), dropped = build_episodes(streams, 14, has_force_sensor=False)
    assert episode.frame_index.tolist() == [0, 1, 2, 3, 5, 6, 7, 9, 10, 11, 12]
    assert dropped == {"after_finish_time": 1, "no_joint_sample": 1, "no_tcp_sample": 1}
    source = [1, 2, 3, 4, 6, 7, 9, 10, 11, 12, 12]  # the tick each frame's action comes from
    np.testing.assert_array_equal(episode.action[:, 0], np.float32(source))
    np.testing.assert_array_equal(episode.action[:, 7], gripper[source, 1].astype(np.float32))
    np.testing.assert_array_equal(episode.state[:, 7], gripper[episode.frame_index, 0].astype(np.float32))
