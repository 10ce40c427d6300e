import numpy as np
import pytest
import scipy.linalg

from uav import so3


def test_hat_is_cross_product_and_vee_inverts_it():
    rng = np.random.default_rng(0)
    w, x = rng.normal(size=(2, 50, 3))
    assert np.allclose(so3.hat(w) @ x[..., None], np.cross(w, x)[..., None], atol=1e-12)
    assert np.allclose(so3.vee(so3.hat(w)), w, atol=1e-15)


@pytest.mark.parametrize("scale", [1e-8, 1e-5, 1e-3, 0.5, 3.0])
def test_expm_so3_matches_scipy_expm(scale):
    rng = np.random.default_rng(1)
    w = rng.normal(size=(20, 3)) * scale
    ours = so3.expm_so3(w)
    ref = np.stack([scipy.linalg.expm(so3.hat(wi)) for wi in w])
    assert np.max(np.abs(ours - ref)) < 1e-12  # scipy.expm itself drifts ~1e-13 at |w| ~ 5
    assert np.max(so3.orthonormality_error(ours)) < 1e-14


def test_project_to_so3_recovers_rotation_and_keeps_det_positive():
    rng = np.random.default_rng(2)
    r = so3.expm_so3(rng.normal(size=(10, 3)))
    noisy = r + 1e-3 * rng.normal(size=r.shape)
    p = so3.project_to_so3(noisy)
    assert np.max(so3.orthonormality_error(p)) < 1e-12
    assert np.allclose(np.linalg.det(p), 1.0)
    assert np.max(np.abs(p - r)) < 5e-3


def test_euler_round_trip():
    rng = np.random.default_rng(3)
    roll, yaw = rng.uniform(-3, 3, size=(2, 100))
    pitch = rng.uniform(-1.5, 1.5, size=100)
    r = so3.rotation_from_euler(roll, pitch, yaw)
    back = so3.euler_from_rotation(r)
    assert np.allclose(np.stack(back), np.stack([roll, pitch, yaw]), atol=1e-10)


def _unit_quaternions(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def test_quaternion_round_trip_and_scalar_twins_agree():
    q = _unit_quaternions(500)
    # include the branches of Shepperd's method where the trace is not the largest term
    q = np.concatenate([q, [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [1.0, 0, 0, 0]]])
    r = so3.rotation_from_quaternion(q)
    assert np.max(so3.orthonormality_error(r)) < 1e-12
    np.testing.assert_allclose(so3.quaternion_from_rotation(r), q, atol=1e-12)
    for qi, ri in zip(q, r):
        np.testing.assert_allclose(so3.quaternion_from_rotation_rows(ri), qi, atol=1e-12)
        np.testing.assert_allclose(np.array(so3.rotation_rows_from_quaternion(qi)), ri, atol=1e-12)
        roll, pitch, yaw = so3.euler_from_rotation(ri)
        np.testing.assert_allclose(so3.euler_from_rotation_rows(ri), [roll, pitch, yaw], atol=1e-12)
        assert so3.yaw_from_rotation_rows(ri) == pytest.approx(float(yaw), abs=1e-12)


def test_quaternion_matches_euler_convention():
    # a pure yaw of 90 degrees: q = [cos 45, 0, 0, sin 45]
    r = so3.rotation_from_euler(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(so3.quaternion_from_rotation(r), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


@pytest.mark.parametrize("bad", [[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
def test_bad_quaternion_is_an_input_error(bad):
    from uav.errors import InputError

    with pytest.raises(InputError):
        so3.rotation_from_quaternion(np.array(bad))
    if len(bad) == 4:
        with pytest.raises(InputError):
            so3.rotation_rows_from_quaternion(bad)
