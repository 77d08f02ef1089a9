import numpy as np
import torch

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.encodings import quat_to_rot6d, sincos_to_angle, symexp
from lerobot_kepler.spec.packet import build_packet
from lerobot_kepler.spec.robots import get_robot

from ... import tolerances as tol


def _frame(batch=3, seed=0):
    rng = np.random.default_rng(seed)
    window_mask = np.zeros((batch, kf.EE_WINDOW_ROWS), np.float32)
    window_mask[:, :9] = 1
    return {
        kf.STATE: rng.uniform(-3, 3, (batch, kf.STATE_DIM)).astype(np.float32),
        kf.JOINT_VELOCITY: rng.normal(size=(batch, kf.MAX_JOINTS)).astype(np.float32),
        kf.EE_WINDOW: rng.normal(size=(batch, kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM)).astype(np.float32) * 20,
        kf.EE_WINDOW_MASK: window_mask,
        kf.SOURCE_TIMESTAMP_MS: np.arange(batch, dtype=np.int64)[:, None] + 1631270670081,
    }


def test_packet_shapes_match_the_paper_table():
    packet = build_packet(_frame(), get_robot("flexiv"))
    assert packet["motor"].shape == (3, 1, 8, 3) and packet["motor_mask"].shape == (3, 8, 3)
    assert packet["ee"].shape == (3, 13, 15) and packet["ee_mask"].shape == (3, 13)
    assert packet["robot_id"].tolist() == [0, 0, 0] and packet["ts"][0] == 1631270670081


def test_motor_grid_decodes_back_to_the_state():
    frame = _frame()
    motor = build_packet(frame, get_robot("kuka"))["motor"][:, 0]
    q = frame[kf.STATE][:, :7]
    # float32 sin, cos and atan2 (the float64 reference counted as one more), angles within pi
    np.testing.assert_allclose(sincos_to_angle(motor[:, :7, :2]), np.angle(np.exp(1j * q)), rtol=0,
                               atol=tol.elementary(np.pi, np.float32, calls=4))
    # float32 log1p then expm1: log1p's error in y = symlog(v) grows by y through expm1 (test_encodings)
    for y, value in ((motor[:, :7, 2], frame[kf.JOINT_VELOCITY]), (motor[:, 7, 0], frame[kf.STATE][:, 7] * 1000)):
        np.testing.assert_allclose(symexp(y), value, atol=0, rtol=tol.elementary(1 + np.abs(y).max(), np.float32, calls=2))


def test_invalid_entries_are_zero():
    packet = build_packet(_frame(), get_robot("ur5"))
    assert (packet["motor"][:, 0][~packet["motor_mask"]] == 0).all()
    assert not packet["motor_mask"][:, 6].any()
    assert packet["ee_mask"][:, :9].all() and not packet["ee_mask"][:, 9:].any()
    assert (packet["ee"][:, 9:] == 0).all()


def test_robot_without_force_sensor_gets_no_ee_tokens():
    packet = build_packet(_frame(), get_robot("franka"))
    assert not packet["ee_mask"].any() and (packet["ee"] == 0).all()


def test_ee_row_layout():
    frame = _frame(batch=1)
    ee = build_packet(frame, get_robot("flexiv"))["ee"][0, 0]
    row = frame[kf.EE_WINDOW][0, 0]
    np.testing.assert_allclose(symexp(ee[:9]), row[:9], atol=0, rtol=tol.elementary(1 + np.abs(ee[:9]).max(), np.float32, calls=2))
    np.testing.assert_array_equal(ee[9:], quat_to_rot6d(row[9:13]))  # the same function of the same float32 values


def test_torch_batch_equals_numpy():
    frame = _frame()
    torch_packet = build_packet({k: torch.from_numpy(v) for k, v in frame.items()}, get_robot("ur5"))
    numpy_packet = build_packet(frame, get_robot("ur5"))
    for key in ("motor_mask", "ee_mask", "robot_id", "ts"):
        np.testing.assert_array_equal(torch_packet[key].numpy(), numpy_packet[key], err_msg=key)
    for key in ("motor", "ee"):
        # torch's and numpy's float32 sin, cos and log1p (one call each side), and the 6-D rotation's rounding
        scale = np.abs(numpy_packet[key]).max()
        bound = tol.elementary(scale, np.float32, calls=2) + tol.rotation(np.float32, scale)
        np.testing.assert_allclose(torch_packet[key].numpy(), numpy_packet[key], rtol=0, atol=bound, err_msg=key)


def test_single_reader_frame_with_squeezed_timestamp():
    frame = {k: v[0] for k, v in _frame(batch=1).items()}
    frame[kf.SOURCE_TIMESTAMP_MS] = frame[kf.SOURCE_TIMESTAMP_MS][0]  # LeRobotDataset[i] gives a 0-d value
    packet = build_packet({k: torch.as_tensor(v) for k, v in frame.items()}, get_robot("kuka"))
    assert packet["ts"].shape == () and int(packet["ts"]) == 1631270670081
    assert packet["motor"].shape == (1, 8, 3) and packet["robot_id"].shape == ()


def test_the_scene_enters_the_packet_with_its_mask_only_where_the_frame_has_one():
    assert "scene" not in build_packet(_frame(), get_robot("sawyer"))
    scene = np.arange(15, dtype=np.float32).reshape(3, 5)
    scene[0, 1] = np.nan
    mask = np.ones((3, 5), np.float32)
    mask[:, 4] = 0  # a padded entry
    frame = {**_frame(), kf.SCENE_STATE: scene, kf.SCENE_STATE_MASK: mask}
    for lib in (np.asarray, torch.as_tensor):
        packet = build_packet({k: lib(v) for k, v in frame.items()}, get_robot("sawyer"))
        expected = (mask > 0) & np.isfinite(scene)
        assert np.array_equal(np.asarray(packet["scene_mask"]), expected)
        assert np.array_equal(np.asarray(packet["scene"]), np.where(expected, scene, 0))
    assert "scene" not in build_packet(frame, get_robot("sawyer"), scene_feature=None)
    environment = build_packet({**_frame(), kf.ENVIRONMENT_STATE: scene}, get_robot("sawyer"), scene_feature=kf.ENVIRONMENT_STATE)
    assert environment["scene_mask"].sum() == 14  # no mask column: every finite entry is present
