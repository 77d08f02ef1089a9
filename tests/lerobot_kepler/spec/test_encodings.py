import numpy as np
import pytest
import torch

from lerobot_kepler.spec import encodings as E

from ... import tolerances as tol

ROTATION = tol.rotation(np.float64)


@pytest.mark.parametrize("to", [np.asarray, torch.as_tensor])
def test_sincos_inverts_up_to_wrap(to):
    q = to(np.linspace(-3 * np.pi, 3 * np.pi, 101))
    back = E.sincos_to_angle(E.angle_to_sincos(q))
    wrapped = np.angle(np.exp(1j * np.asarray(q)))
    # sin, cos and atan2 on each side (np.angle(exp(iq)) too), angles within pi
    np.testing.assert_allclose(np.asarray(back), wrapped, rtol=0, atol=tol.elementary(np.pi, np.float64, calls=6))


def test_sincos_puts_wrapped_neighbours_close():
    near_pi, near_minus_pi = E.angle_to_sincos(np.array([np.pi - 0.01, -np.pi + 0.01]))
    assert np.linalg.norm(near_pi - near_minus_pi) < 0.03


@pytest.mark.parametrize("to", [np.asarray, torch.as_tensor])
def test_symlog_symexp_invert_and_compress(to):
    x = to(np.array([-1e4, -3.0, -1e-3, 0.0, 1e-3, 2.5, 1e5]))
    # log1p's error in y = symlog(x) grows by y through expm1 (d exp(y) / exp(y) = dy), then expm1's own
    y = np.asarray(E.symlog(x))
    np.testing.assert_allclose(np.asarray(E.symexp(E.symlog(x))), np.asarray(x), atol=0,
                               rtol=tol.elementary(1 + np.abs(y).max(), np.float64, calls=2))
    assert abs(y[-1]) < 12 and np.sign(y).tolist() == np.sign(np.asarray(x)).tolist()
    assert 0 < 1e-3 - y[4] <= 1e-3**2 / 2  # near-identity at small values: log1p(x) lies in [x - x^2 / 2, x]


def test_rot6d_round_trips_and_ignores_quaternion_sign():
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(64, 4))
    six = E.quat_to_rot6d(quat)
    assert six.shape == (64, 6)
    np.testing.assert_allclose(E.rot6d_to_matrix(six), E.quat_to_matrix(quat), rtol=0, atol=ROTATION)
    np.testing.assert_array_equal(E.quat_to_rot6d(-quat), six)  # -q: every product of two components is the same
    mats = E.quat_to_matrix(quat)
    np.testing.assert_allclose(mats @ np.swapaxes(mats, -1, -2), np.broadcast_to(np.eye(3), mats.shape), rtol=0, atol=ROTATION)


def test_identity_quaternion_gives_identity_columns():
    np.testing.assert_array_equal(E.quat_to_rot6d(np.array([1.0, 0, 0, 0])), [1, 0, 0, 0, 1, 0])  # 1 - 2 * 0 is exact


def test_numpy_and_torch_agree():
    quat = np.random.default_rng(1).normal(size=(5, 4))
    np.testing.assert_allclose(E.quat_to_rot6d(torch.tensor(quat)).numpy(), E.quat_to_rot6d(quat), rtol=0, atol=ROTATION)
    six = E.quat_to_rot6d(quat) + 0.1
    np.testing.assert_allclose(E.rot6d_to_matrix(torch.tensor(six)).numpy(), E.rot6d_to_matrix(six), rtol=0, atol=ROTATION)
