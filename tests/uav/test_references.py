"""Tests of uav.references: analytic derivatives, differential flatness, families, user files."""

import numpy as np
import pytest

from uav import references as refs
from uav.constants import E3, GRAVITY
from uav.errors import InputError
from uav.so3 import euler_from_rotation, orthonormality_error, vee

DT = refs.DEFAULT_DT


@pytest.fixture(scope="module")
def families():
    """40 members of every shape at the default 1000 samples, dt = 0.01 s."""
    return {shape: refs.sample_family(shape, 40, seed=123) for shape in refs.SHAPES}


def central(x, dt=DT):
    """Central difference along the time axis (1), interior samples only."""
    return (x[:, 2:] - x[:, :-2]) / (2.0 * dt)


# --- analytic derivatives --------------------------------------------------------------
@pytest.mark.parametrize("shape", refs.SHAPES)
def test_finite_differences_match_analytic_derivatives(families, shape):
    r = families[shape]
    # Central differences err by at most dt^2 / 6 * sup|f'''| (Taylor, f in C^3):
    # vel vs d(pos): f''' = jerk; acc vs d(vel): f''' = snap (both exact bounds).
    tol_v = DT**2 / 6 * np.abs(r.jerk).max() + 1e-12
    tol_a = DT**2 / 6 * np.abs(r.snap).max() + 1e-12
    assert np.abs(central(r.pos) - r.vel[:, 1:-1]).max() <= tol_v
    assert np.abs(central(r.vel) - r.acc[:, 1:-1]).max() <= tol_a
    # jerk vs d(acc): f''' is the 5th derivative, estimated from the snap's differences
    # (margin 2 because a difference quotient under-estimates the sup).
    d5 = np.abs(np.diff(r.snap, axis=1)).max() / DT
    assert np.abs(central(r.acc) - r.jerk[:, 1:-1]).max() <= 2.0 * DT**2 / 6 * d5
    # snap vs d(jerk): the derivative of snap jumps at blend ends, so only 5 % of max|snap|
    assert np.abs(central(r.jerk) - r.snap[:, 1:-1]).max() <= 0.05 * np.abs(r.snap).max()
    assert np.abs(r.snap).max() > 0.1  # the comparison is not vacuous


def test_smooth_ramp_is_c4_and_exact_at_its_ends():
    x = np.linspace(-2.0, 2.0, 4001)
    g = refs.smooth_ramp(x, 1.0)
    assert np.allclose(g[0][x <= -1], 0.0) and np.allclose(g[0][x >= 1], x[x >= 1])
    assert np.allclose(g[1][x >= 1], 1.0) and np.allclose(g[1][x <= -1], 0.0)
    h = x[1] - x[0]
    for j in range(4):  # each returned derivative is the derivative of the previous one
        assert np.abs(np.gradient(g[j], h)[1:-1] - g[j + 1][1:-1]).max() < 5e-3 * max(1.0, np.abs(g[j + 1]).max())
    # no jumps anywhere, snap included: refining the grid 10x shrinks the largest step
    # between neighbouring samples about 10x (a jump would stay)
    fine = refs.smooth_ramp(np.linspace(-2.0, 2.0, 40001), 1.0)
    for j in range(5):
        assert np.abs(np.diff(fine[j])).max() < 0.2 * np.abs(np.diff(g[j])).max()


# --- differential flatness -----------------------------------------------------------------
@pytest.mark.parametrize("shape", refs.SHAPES)
def test_rotation_thrust_and_yaw_are_consistent(families, shape):
    r = families[shape]
    assert orthonormality_error(r.rotation).max() < 1e-12
    assert np.allclose(np.linalg.det(r.rotation), 1.0, atol=1e-12)
    thrust_vector = r.mass * (GRAVITY * E3 - r.acc)  # m (g e3 - a) = f R e3
    assert np.allclose(thrust_vector, r.thrust[..., None] * r.rotation[..., :, 2], atol=1e-10)
    _, _, yaw = euler_from_rotation(r.rotation)
    assert np.abs(np.angle(np.exp(1j * (yaw - r.yaw)))).max() < 1e-9


@pytest.mark.parametrize("shape", refs.SHAPES)
def test_body_rate_and_body_acc_match_finite_differences(families, shape):
    r = families[shape]
    rot = r.rotation
    dR = (rot[:, 2:] - rot[:, :-2]) / (2 * DT)
    omega_fd = vee(np.swapaxes(rot[:, 1:-1], -1, -2) @ dR)
    scale = np.abs(r.body_rate).max()
    assert scale > 0.05
    assert np.abs(omega_fd - r.body_rate[:, 1:-1]).max() < 5e-3 * scale + 1e-6
    assert np.abs(central(r.body_rate) - r.body_acc[:, 1:-1]).max() < 0.05 * np.abs(r.body_acc).max()


def test_flatness_closed_forms():
    # hover with yaw psi: R = Rz(psi), f = m g, no rates
    flat = refs.differential_flatness(np.zeros(3), np.zeros(3), np.zeros(3), 0.7)
    c, s = np.cos(0.7), np.sin(0.7)
    assert np.allclose(flat.rotation, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
    assert np.isclose(flat.thrust, refs.DEFAULT_MASS * GRAVITY)
    assert np.allclose(flat.body_rate, 0) and np.allclose(flat.body_acc, 0)
    # pure yaw rotation at rate 0.4 rad/s and 0.1 rad/s^2: Omega = (0, 0, 0.4), dOmega = (0, 0, 0.1)
    flat = refs.differential_flatness(np.zeros(3), np.zeros(3), np.zeros(3), 0.2, 0.4, 0.1)
    assert np.allclose(flat.body_rate, [0, 0, 0.4]) and np.allclose(flat.body_acc, [0, 0, 0.1])
    # level circle of radius r at rate w, yaw 0: tilt atan(r w^2 / g), thrust m sqrt(g^2 + (r w^2)^2)
    rad, w = 2.0, 1.3
    t = np.linspace(0, 5, 11)
    ph = w * t
    acc = -rad * w**2 * np.stack([np.cos(ph), np.sin(ph), 0 * ph], axis=-1)
    jerk = rad * w**3 * np.stack([np.sin(ph), -np.cos(ph), 0 * ph], axis=-1)
    snap = rad * w**4 * np.stack([np.cos(ph), np.sin(ph), 0 * ph], axis=-1)
    flat = refs.differential_flatness(acc, jerk, snap, np.zeros_like(t))
    assert np.allclose(flat.thrust, refs.DEFAULT_MASS * np.hypot(GRAVITY, rad * w**2))
    tilt = np.arccos(flat.rotation[:, 2, 2])
    assert np.allclose(tilt, np.arctan2(rad * w**2, GRAVITY))
    # b3 precesses about the vertical at rate w, so |db3/dt| = |(R Omega) x b3| = w sin(tilt)
    omega_world = np.einsum("nij,nj->ni", flat.rotation, flat.body_rate)
    assert np.allclose(np.linalg.norm(np.cross(omega_world, flat.rotation[:, :, 2]), axis=-1),
                       w * np.sin(tilt))
    with pytest.raises(InputError, match="free fall"):
        refs.differential_flatness(GRAVITY * E3, np.zeros(3), np.zeros(3), 0.0)


# --- families and data sets ----------------------------------------------------------------
def test_families_are_reproducible_and_seeds_differ():
    a = refs.sample_family("spiral", 5, seed=1)
    b = refs.sample_family("spiral", 5, seed=1)
    c = refs.sample_family("spiral", 5, seed=2)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.rotation, b.rotation)
    assert not np.allclose(a.pos, c.pos)
    with pytest.raises(InputError, match="unknown shape"):
        refs.sample_family("square", 3, seed=0)


@pytest.mark.parametrize("shape", refs.SHAPES)
def test_family_members_are_plausible(families, shape):
    r = families[shape]
    assert r.pos.shape == (40, 1000, 3) and r.rotation.shape == (40, 1000, 3, 3)
    assert np.all(r.shape == shape)
    assert np.allclose(r.t, np.arange(1000) * 0.01) and np.isclose(r.t[-1], 9.99)
    assert np.linalg.norm(r.acc, axis=-1).max() <= refs.MAX_ACCEL
    assert np.all(r.pos[..., 2] <= -refs.MIN_ALTITUDE + 1e-12)  # z down: above ground
    for field in ("vel", "acc", "jerk", "body_rate"):  # a hovering vehicle starts on it
        assert np.abs(getattr(r, field)[:, 0]).max() < 1e-12
    assert np.all(np.linalg.norm(r.pos - r.pos[:, :1], axis=-1).max(axis=1) > 0.5)  # it does move
    assert np.all(np.isfinite(r.body_acc))
    assert len({tuple(np.round(p, 9)) for p in r.pos[:, 500]}) == 40  # members differ


def test_zshape_is_three_legs_first_and_last_parallel(families):
    r = families["zshape"]
    for k in range(5):
        speed = np.linalg.norm(r.vel[k], axis=-1)
        cruise = (np.linalg.norm(r.acc[k], axis=-1) < 1e-9) & (speed > 1e-3)
        runs = np.flatnonzero(np.diff(np.concatenate([[0], cruise.astype(int), [0]])))
        legs = list(zip(runs[::2], runs[1::2]))
        assert len(legs) == 3  # three straight constant-velocity legs
        dirs = [r.vel[k, (a + b) // 2] / speed[(a + b) // 2] for a, b in legs]
        assert np.allclose(dirs[0], dirs[2]) and dirs[0] @ dirs[1] < 0  # Z: the diagonal goes back
        assert speed[-1] < 1e-12  # ends at rest


def test_circle_has_constant_radius_and_spiral_does_not(families):
    for shape, constant in (("circle", True), ("spiral", False)):
        r = families[shape]
        # the curvature centre c = p + n |v|^2 / |a_n| is fixed for a circle at cruise speed
        late = slice(600, 1000)  # after every ramp (2b <= 3 s)
        v, a = r.vel[:, late], r.acc[:, late]
        speed2 = np.sum(v * v, axis=-1)
        a_n = a - v * (np.sum(a * v, axis=-1) / speed2)[..., None]
        centre = r.pos[:, late] + a_n * (speed2 / np.sum(a_n * a_n, axis=-1))[..., None]
        spread = np.ptp(centre, axis=1).max(axis=-1)
        if constant:
            assert spread.max() < 1e-6
        else:
            assert np.median(spread) > 1e-2


def test_training_set_has_250_per_shape_of_1000_samples():
    train = refs.training_set(seed=0)
    assert len(train) == 1000 and train.pos.shape == (1000, 1000, 3)
    names, counts = np.unique(train.shape, return_counts=True)
    assert dict(zip(names, counts)) == {s: 250 for s in refs.SHAPES}
    assert np.isclose(train.dt, 0.01)


def test_test_set_counts_and_disjoint_from_training():
    train = refs.training_set(seed=0, n_samples=50, dt=0.2)
    test = refs.test_set(seed=0, n_samples=50, dt=0.2)
    assert len(test) == 800
    names, counts = np.unique(test.shape, return_counts=True)
    assert dict(zip(names, counts)) == {s: 200 for s in refs.SHAPES}
    # no test trajectory equals (or nearly equals) any training trajectory
    a = train.pos.reshape(1000, -1)
    b = test.pos.reshape(800, -1)
    dist2 = np.sum(a * a, 1)[:, None] + np.sum(b * b, 1)[None, :] - 2 * a @ b.T
    assert dist2.min() > 1e-6
    again = refs.test_set(seed=0, n_samples=50, dt=0.2)
    assert np.array_equal(again.pos, test.pos)
    assert not np.allclose(refs.test_set(seed=1, n_samples=50, dt=0.2).pos, test.pos)


def test_indexing_concatenate_and_desired_state(families):
    r = families["line"]
    one = r[3]
    assert len(one) == 1 and np.array_equal(one.pos[0], r.pos[3])
    both = refs.References.concatenate([r[:10], r[10:]])
    assert np.array_equal(both.rotation, r.rotation)
    sd = r.desired_state()
    assert sd.shape == (40, 1000, 18)
    assert np.array_equal(sd[..., 6:9], r.acc) and np.array_equal(sd[..., 9:].reshape(40, 1000, 3, 3), r.rotation)


# --- user references -----------------------------------------------------------------------
def analytic_circle(t, rad=1.5, w=0.8):
    ph = w * t
    c, s, z = np.cos(ph), np.sin(ph), np.zeros_like(ph)
    pos = np.stack([rad * c, rad * s, z - 2.0], axis=-1)
    vel = rad * w * np.stack([-s, c, z], axis=-1)
    acc = -rad * w**2 * np.stack([c, s, z], axis=-1)
    jerk = rad * w**3 * np.stack([s, -c, z], axis=-1)
    snap = rad * w**4 * np.stack([c, s, z], axis=-1)
    return pos, vel, acc, jerk, snap


def test_from_positions_recovers_circle_derivatives():
    t = np.arange(1000) * DT
    pos, vel, acc, jerk, snap = analytic_circle(t)
    r = refs.from_positions(t, pos, yaw=0.3)
    inner = slice(20, -20)  # the spline's not-a-knot ends are less accurate
    # stated tolerances (absolute, for a 1.5 m circle at 0.8 rad/s): 1e-8, 1e-6, 1e-4, 1e-2
    for got, want, tol in ((r.vel, vel, 1e-8), (r.acc, acc, 1e-6), (r.jerk, jerk, 1e-4), (r.snap, snap, 1e-2)):
        assert np.abs(got[0, inner] - want[inner]).max() < tol
    flat = refs.differential_flatness(acc, jerk, snap, 0.3)
    assert np.abs(r.rotation[0, inner] - flat.rotation[inner]).max() < 1e-7
    assert np.abs(r.body_rate[0, inner] - flat.body_rate[inner]).max() < 1e-5
    assert np.all(r.shape == "user") and np.allclose(r.yaw, 0.3)


def test_from_positions_recovers_a_generated_reference(families):
    ref = families["zshape"][0]
    back = refs.from_positions(ref.t, ref.pos, yaw=ref.yaw)
    inner = slice(20, -20)
    assert np.abs(back.vel - ref.vel)[:, inner].max() < 1e-5
    assert np.abs(back.acc - ref.acc)[:, inner].max() < 1e-3
    assert np.abs(back.yaw_rate - ref.yaw_rate)[:, inner].max() < 1e-4


@pytest.mark.parametrize(
    "t, pd, yaw, fragment",
    [
        (np.array([0.0, 0.1, 0.1, 0.3, 0.4, 0.5, 0.6]), np.zeros((7, 3)), None, "strictly increasing"),
        (np.array([0.0, 0.2, 0.1, 0.3, 0.4, 0.5, 0.6]), np.zeros((7, 3)), None, "strictly increasing"),
        (np.arange(7.0), np.zeros((2, 7, 2)), None, "shape"),
        (np.arange(7.0), np.zeros((2, 6, 3)), None, "shape"),
        (np.arange(7.0).reshape(7, 1), np.zeros((7, 3)), None, "1-D"),
        (np.arange(4.0), np.zeros((4, 3)), None, "at least 6"),
        (np.array([0, 1, 2, np.nan, 4, 5, 6.0]), np.zeros((7, 3)), None, "NaN"),
        (np.arange(7.0), np.where(np.eye(7, 3) > 0, np.nan, 0.0), None, "NaN"),
        (np.arange(7.0), np.zeros((7, 3)), np.zeros(5), "yaw"),
        (np.arange(7.0), 0.5 * GRAVITY * np.arange(7.0)[:, None] ** 2 * E3, None, "free fall"),
    ],
)
def test_from_positions_rejects_bad_input(t, pd, yaw, fragment):
    with pytest.raises(InputError, match=fragment):
        refs.from_positions(t, pd, yaw=yaw)


def test_load_reference_file(tmp_path):
    t = np.arange(200) * DT
    pos = analytic_circle(t)[0]
    good = tmp_path / "ref.npz"
    np.savez(good, t=t, pd=pos[None])
    r = refs.load_reference_file(good)
    assert len(r) == 1 and np.allclose(r.pos[0], pos)
    missing = tmp_path / "missing.npz"
    np.savez(missing, t=t)
    with pytest.raises(InputError, match="missing array 'pd'"):
        refs.load_reference_file(missing)
    backwards = tmp_path / "backwards.npz"
    np.savez(backwards, t=t[::-1], pd=pos[None])
    with pytest.raises(InputError, match="backwards.npz: t must be strictly increasing"):
        refs.load_reference_file(backwards)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"\x00\x01 not an archive")
    with pytest.raises(InputError, match="readable"):
        refs.load_reference_file(junk)
