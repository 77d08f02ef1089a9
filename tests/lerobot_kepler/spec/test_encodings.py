import numpy as np
import pytest
import torch

from lerobot_kepler.spec import encodings as E


@pytest.mark.parametrize("to", [np.asarray, torch.as_tensor])
def test_sincos_inverts_up_to_wrap(to):
    q = to(np.linspace(-3 * np.pi, 3 * np.pi, 101))
    back = E.sincos_to_angle(E.angle_to_sincos(q))
    wrapped = np.angle(np.exp(1j * np.asarray(q)))
    np.testing.assert_allclose(np.asarray(back), wrapped, atol=1e-9)


def test_sincos_puts_wrapped_neighbours_close():
    near_pi, near_minus_pi = E.angle_to_sincos(np.array([np.pi - 0.01, -np.pi + 0.01]))
    assert np.linalg.norm(near_pi - near_minus_pi) < 0.03


@pytest.mark.parametrize("to", [np.asarray, torch.as_tensor])
def test_symlog_symexp_invert_and_compress(to):
    x = to(np.array([-1e4, -3.0, -1e-3, 0.0, 1e-3, 2.5, 1e5]))
    np.testing.assert_allclose(np.asarray(E.symexp(E.symlog(x))), np.asarray(x), rtol=1e-9)
    y = np.asarray(E.symlog(x))
    assert abs(y[-1]) < 12 and np.sign(y).tolist() == np.sign(np.asarray(x)).tolist()
    assert y[4] == pytest.approx(1e-3, rel=1e-3)  # near-identity at small values


def test_rot6d_round_trips_and_ignores_quaternion_sign():
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(64, 4))
    six = E.quat_to_rot6d(quat)
    assert six.shape == (64, 6)
    np.testing.assert_allclose(E.rot6d_to_matrix(six), E.quat_to_matrix(quat), atol=1e-12)
    np.testing.assert_allclose(E.quat_to_rot6d(-quat), six, atol=1e-12)
    mats = E.quat_to_matrix(quat)
    np.testing.assert_allclose(mats @ np.swapaxes(mats, -1, -2), np.broadcast_to(np.eye(3), mats.shape), atol=1e-12)


def test_identity_quaternion_gives_identity_columns():
    np.testing.assert_allclose(E.quat_to_rot6d(np.array([1.0, 0, 0, 0])), [1, 0, 0, 0, 1, 0])


def test_numpy_and_torch_agree():
    quat = np.random.default_rng(1).normal(size=(5, 4))
    np.testing.assert_allclose(E.quat_to_rot6d(torch.tensor(quat)).numpy(), E.quat_to_rot6d(quat), atol=1e-12)
    six = E.quat_to_rot6d(quat) + 0.1
    np.testing.assert_allclose(E.rot6d_to_matrix(torch.tensor(six)).numpy(), E.rot6d_to_matrix(six), atol=1e-12)
