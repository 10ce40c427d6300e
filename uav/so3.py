"""SO(3) and quaternions: the one home of rotation conversions in the project.

Owns hat/vee maps, the exponential map, orthonormality error and projection, ZYX Euler
angles and unit quaternions [w, x, y, z]. The batched functions take arrays with arbitrary
leading batch axes (`(..., 3)` vectors, `(..., 3, 3)` matrices) and never loop in Python;
the `*_rows` functions are their scalar twins for one attitude at a time (see below).
Must not: import anything beyond numpy and `uav.errors`.
"""

import math

import numpy as np

from uav.errors import InputError


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of `w` (..., 3) so that hat(w) @ x == cross(w, x)."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(m: np.ndarray) -> np.ndarray:
    """Inverse of `hat`: the vector of the skew part of (..., 3, 3) matrices."""
    m = np.asarray(m, dtype=float)
    return 0.5 * np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )


def expm_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: exp(hat(w)) for rotation vectors w (..., 3), exact on SO(3).

    Uses Taylor expansions of sin(t)/t and (1 - cos t)/t^2 below t = 1e-4 so small
    angles keep full precision.
    """
    w = np.asarray(w, dtype=float)
    theta2 = np.sum(w * w, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    k = hat(w)
    k2 = k @ k
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * k2


def orthonormality_error(r: np.ndarray) -> np.ndarray:
    """Frobenius norm of R^T R - I for (..., 3, 3) matrices (0 on SO(3))."""
    r = np.asarray(r, dtype=float)
    d = np.swapaxes(r, -1, -2) @ r - np.eye(3)
    return np.sqrt(np.sum(d * d, axis=(-2, -1)))


def project_to_so3(r: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (polar decomposition via SVD), keeping det = +1."""
    u, _, vt = np.linalg.svd(np.asarray(r, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def rotation_from_euler(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (aerospace ZYX convention), batched over inputs."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    out = np.empty(roll.shape + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def euler_from_rotation(r: np.ndarray):
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll); inverse of rotation_from_euler."""
    r = np.asarray(r, dtype=float)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    return roll, pitch, yaw_from_rotation(r)


def yaw_from_rotation(r: np.ndarray) -> np.ndarray:
    """ZYX yaw [rad] of rotations r (..., 3, 3), as euler_from_rotation's, without roll and pitch."""
    r = np.asarray(r, dtype=float)
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


# --------------------------------------------------------------------------- quaternions
# Unit quaternions are [w, x, y, z] (Hamilton, scalar first, as MAVLink's ATTITUDE_QUATERNION
# q1..q4) and describe the rotation body -> world, the same R as everywhere in this module.


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions [w, x, y, z] -> (..., 3, 3) rotations body -> world.

    The quaternion is normalized here; a zero or non-finite one raises InputError.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise InputError(f"quaternion must have 4 components [w, x, y, z], got shape {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n) & (n > 0.0)):
        raise InputError("quaternion must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions [w, x, y, z] with w >= 0.

    Shepperd's method: the branch on the largest of (trace, R_00, R_11, R_22) keeps the
    square root away from zero, so the result is accurate for every rotation.
    """
    r = np.asarray(r, dtype=float)
    r00, r11, r22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s01, s02, s12 = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]
    tr = r00 + r11 + r22
    # The four candidates, each computed from its own square root (clipped where unused).
    s_w = 2 * np.sqrt(np.maximum(tr + 1.0, 1e-300))
    s_x = 2 * np.sqrt(np.maximum(1.0 + r00 - r11 - r22, 1e-300))
    s_y = 2 * np.sqrt(np.maximum(1.0 + r11 - r00 - r22, 1e-300))
    s_z = 2 * np.sqrt(np.maximum(1.0 + r22 - r00 - r11, 1e-300))
    cand = np.stack([
        np.stack([0.25 * s_w, d21 / s_w, d02 / s_w, d10 / s_w], axis=-1),
        np.stack([d21 / s_x, 0.25 * s_x, s01 / s_x, s02 / s_x], axis=-1),
        np.stack([d02 / s_y, s01 / s_y, 0.25 * s_y, s12 / s_y], axis=-1),
        np.stack([d10 / s_z, s02 / s_z, s12 / s_z, 0.25 * s_z], axis=-1),
    ], axis=-2)  # (..., 4 branches, 4)
    branch = np.where(tr > 0, 0, np.where((r00 > r11) & (r00 > r22), 1, np.where(r11 > r22, 2, 3)))
    q = np.take_along_axis(cand, branch[..., None, None], axis=-2)[..., 0, :]
    return np.where(q[..., :1] < 0, -q, q)


# Scalar paths: plain floats and tuples, no numpy call per sample. The flight side (the
# simulated vehicle and the controller loop) converts one attitude per message, where a
# numpy call on a 3x3 array costs more than the arithmetic. Same results as the batched
# functions above (tests/uav/test_so3.py checks them against each other).


def quaternion_from_rotation_rows(r) -> list[float]:
    """One rotation given as 3 rows (nested sequences) -> [w, x, y, z] with w >= 0."""
    tr = r[0][0] + r[1][1] + r[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    elif r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2]) * 2
        q = [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    elif r[1][1] > r[2][2]:
        s = math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2]) * 2
        q = [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    else:
        s = math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1]) * 2
        q = [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    if q[0] < 0:
        q = [-x for x in q]
    return [float(x) for x in q]


def rotation_rows_from_quaternion(q) -> tuple:
    """One quaternion [w, x, y, z] (normalized here) -> rotation as a tuple of 3 row tuples.
    A zero or non-finite quaternion raises InputError."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise InputError("quaternion must be finite and non-zero")
    w, x, y, z = w / n, x / n, y / n, z / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def euler_from_rotation_rows(r) -> tuple[float, float, float]:
    """ZYX (roll, pitch, yaw) [rad] of one rotation given as 3 rows; as euler_from_rotation."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2][0])))
    return math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0])


def yaw_from_rotation_rows(r) -> float:
    """Heading (ZYX yaw) [rad] of one rotation given as 3 rows."""
    return math.atan2(r[1][0], r[0][0])
