"""Tests of uav.controllers (shared interface, geometric, cascaded PID, neural-tracker I/O)
and uav.power."""

import numpy as np
import pytest

from uav.controllers import (
    OBSERVATION_LAYOUT,
    CascadedPID,
    GeometricController,
    PolicyController,
    ReferenceSample,
    TrackerObservation,
    command_from_output,
    output_from_command,
    output_scaling,
)
from uav.dynamics import Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.power import hover_power, rotor_power
from uav.references import sample_family
from uav.so3 import rotation_from_euler

PARAMS = QuadrotorParams()
DT = 0.01


def hover_policy(obs):
    """A fixed policy: hover thrust, no torque (exercises the adapter, flies nothing well)."""
    offset, gain = output_scaling(PARAMS)
    y = np.empty((obs.shape[0], 4))
    y[:, 0] = PARAMS.hover_thrust / gain[0]
    y[:, 1:] = 0.5
    return y


def make_controllers():
    return [GeometricController(), CascadedPID(),
            PolicyController(hover_policy, TrackerObservation(extended=True))]


def fly(controller, refs, state, steps=None):
    """Closed loop over `refs` (K trajectories) from `state`; returns position errors (K, T) m."""
    quad = Quadrotor()
    k, t_len = refs.pos.shape[:2]
    steps = steps or t_len
    controller.reset(k)
    err = np.empty((k, steps))
    for n in range(steps):
        ref = ReferenceSample.at(refs, n)
        err[:, n] = np.linalg.norm(state.position - ref.pos, axis=1)
        f, tau = controller.update(n * DT, state, ref)
        state = quad.step(state, f, tau, DT)
    return err, state


def start_on(refs):
    s = QuadState.hover(len(refs), refs.pos[:, 0])
    s.rotation[:] = refs.rotation[:, 0]
    return s


@pytest.fixture(scope="module")
def lines():
    return sample_family("line", 12, seed=7, n_samples=600)


# --- interface ---------------------------------------------------------------------------
@pytest.mark.parametrize("controller", make_controllers(), ids=lambda c: c.name)
def test_interface_shapes_limits_and_errors(controller):
    rng = np.random.default_rng(0)
    b = 7
    state = QuadState.hover(b, rng.uniform(-1, 1, (b, 3)))
    state.rotation[:] = rotation_from_euler(rng.uniform(-1, 1, b), rng.uniform(-1, 1, b), rng.uniform(-3, 3, b))
    state.velocity[:] = rng.normal(0, 3, (b, 3))
    state.body_rate[:] = rng.normal(0, 3, (b, 3))
    ref = ReferenceSample.hover(b, position=rng.uniform(-5, 5, (b, 3)), yaw=rng.uniform(-3, 3, b))
    controller.reset(b)
    thrust, torque = controller.update(0.0, state, ref)
    assert thrust.shape == (b,) and torque.shape == (b, 3)
    assert np.isfinite(thrust).all() and np.isfinite(torque).all()
    assert (thrust >= PARAMS.thrust_min).all() and (thrust <= PARAMS.thrust_max).all()
    assert (np.abs(torque) <= np.asarray(PARAMS.torque_max) + 1e-12).all()
    with pytest.raises(InputError, match="batch"):
        controller.update(0.0, state, ReferenceSample.hover(b + 1))
    with pytest.raises(ValueError, match="QuadState"):
        controller.update(0.0, state.to_vector(), ref)
    # a new batch size resets the controller instead of failing
    t2, _ = controller.update(0.01, QuadState.hover(3), ReferenceSample.hover(3))
    assert t2.shape == (3,)


@pytest.mark.parametrize("cls", [GeometricController, CascadedPID])
def test_hover_is_stabilised_from_an_offset_and_a_tilt(cls):
    b = 6
    rng = np.random.default_rng(1)
    state = QuadState.hover(b, rng.uniform(-0.5, 0.5, (b, 3)) + [0, 0, -2])
    state.rotation[:] = rotation_from_euler(rng.uniform(-0.3, 0.3, b), rng.uniform(-0.3, 0.3, b), 0.0)
    target = np.array([0.0, 0.0, -2.0])
    refs_pos = ReferenceSample.hover(b, target)
    quad, ctrl = Quadrotor(), cls()
    for n in range(500):  # 5 s
        f, tau = ctrl.update(n * DT, state, refs_pos)
        state = quad.step(state, f, tau, DT)
    assert np.linalg.norm(state.position - target, axis=1).max() < 0.01  # m
    assert np.linalg.norm(state.velocity, axis=1).max() < 0.01  # m/s
    assert np.abs(state.rotation - np.eye(3)).max() < 0.01


@pytest.mark.parametrize("cls,bound", [(GeometricController, 0.005), (CascadedPID, 0.05)])
def test_tracks_lines_within_stated_error(cls, lines, bound):
    """Starting on the reference, the position error stays below `bound` m all along:
    5 mm for the geometric controller (exact model), 5 cm for the PID."""
    err, _ = fly(cls(), lines, start_on(lines))
    assert err.max() < bound, err.max()


def test_geometric_feedforward_is_exact_on_the_reference():
    """At zero tracking error the geometric command equals the flat feed-forward:
    thrust f_d and torque J dOmega_d + Omega_d x J Omega_d."""
    refs = sample_family("circle", 5, seed=3, n_samples=400)
    n = 250
    ref = ReferenceSample.at(refs, n)
    state = QuadState(ref.pos.copy(), ref.vel.copy(), ref.rotation.copy(), ref.body_rate.copy())
    ctrl = GeometricController()
    f, tau = ctrl.update(0.0, state, ref)
    j = np.asarray(PARAMS.inertia)
    expected = j * ref.body_acc + np.cross(ref.body_rate, j * ref.body_rate)
    np.testing.assert_allclose(f, ref.thrust, rtol=1e-12)
    np.testing.assert_allclose(tau, expected, atol=1e-9)


def test_pid_cascade_is_stateful_and_reset_clears_it():
    b = 2
    state = QuadState.hover(b, [0.01, 0.0, -1.0])
    ref = ReferenceSample.hover(b, [0.0, 0.0, -1.0])
    ctrl = CascadedPID()
    first = ctrl.update(0.0, state, ref)
    for _ in range(20):
        ctrl.update(0.0, state, ref)
    later = ctrl.update(0.0, state, ref)
    assert not np.allclose(first[1], later[1])  # integrators moved
    ctrl.reset(b)
    again = ctrl.update(0.0, state, ref)
    np.testing.assert_allclose(again[0], first[0])
    np.testing.assert_allclose(again[1], first[1])


# --- neural tracker I/O ------------------------------------------------------------------
def test_observation_layout_and_invariance():
    rng = np.random.default_rng(2)
    b = 5
    obs = TrackerObservation(extended=True)
    assert obs.size == 42 and TrackerObservation().size == 36
    assert OBSERVATION_LAYOUT[-1][2] == 42 and OBSERVATION_LAYOUT[7][2] == 36
    state = QuadState.hover(b, rng.normal(size=(b, 3)))
    state.rotation[:] = rotation_from_euler(rng.uniform(-0.5, 0.5, b), rng.uniform(-0.5, 0.5, b), rng.uniform(-3, 3, b))
    state.velocity[:] = rng.normal(size=(b, 3))
    state.body_rate[:] = rng.normal(size=(b, 3))
    refs = sample_family("spiral", b, seed=4, n_samples=300)
    ref = ReferenceSample.at(refs, 120)
    acc = rng.normal(size=(b, 3))
    x = obs.build(state, ref, acc)
    assert np.all(x[:, 18:21] == 0.0)  # position slot: the vehicle relative to itself
    np.testing.assert_allclose(x[:, 36:39], ref.body_rate)
    # translate and yaw-rotate the whole scene: the observation must not change
    psi = 1.1
    rz = rotation_from_euler(0.0, 0.0, psi)
    shift = np.array([3.0, -2.0, 0.5])
    moved_state = QuadState(state.position @ rz.T + shift, state.velocity @ rz.T, rz @ state.rotation, state.body_rate)
    moved_ref = ReferenceSample(**{**ref.__dict__, "pos": ref.pos @ rz.T + shift, "vel": ref.vel @ rz.T,
                                   "acc": ref.acc @ rz.T, "rotation": rz @ ref.rotation})
    np.testing.assert_allclose(obs.build(moved_state, moved_ref, acc @ rz.T), x, atol=1e-12)
    # the acceleration slot is the velocity backward difference
    obs.reset()
    first = obs(state, ref)
    assert np.all(first[:, 24:27] == 0.0)
    state.velocity[:] += np.array([0.1, 0.0, 0.0]) @ rz.T
    second = obs(state, ref)
    np.testing.assert_allclose(np.linalg.norm(second[:, 24:27], axis=1), 0.1 / DT, rtol=1e-12)


def test_output_scaling_maps_unit_interval_to_limits_and_inverts():
    y = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [0.5, 0.5, 0.5, 0.5], [-3.0, 2.0, -1.0, 7.0]])
    f, tau = command_from_output(y)
    t = np.asarray(PARAMS.torque_max)
    np.testing.assert_allclose(f, [0.0, PARAMS.thrust_max, PARAMS.thrust_max / 2, 0.0])
    np.testing.assert_allclose(tau, [-t, t, 0 * t, [t[0], -t[1], t[2]]])
    rng = np.random.default_rng(5)
    f = rng.uniform(0, PARAMS.thrust_max, 9)
    tau = rng.uniform(-1, 1, (9, 3)) * t
    y = output_from_command(f, tau)
    f2, tau2 = command_from_output(y)
    np.testing.assert_allclose(f2, f)
    np.testing.assert_allclose(tau2, tau)
    hover_y = output_from_command(np.array([PARAMS.hover_thrust]), np.zeros((1, 3)))
    np.testing.assert_allclose(hover_y, [[PARAMS.hover_thrust / PARAMS.thrust_max, 0.5, 0.5, 0.5]])


def test_policy_controller_uses_the_observation_and_scaling():
    seen = {}

    def policy(obs):
        seen["obs"] = obs.copy()
        return np.tile([0.6, 0.5, 0.75, 0.25], (obs.shape[0], 1))

    ctrl = PolicyController(policy, TrackerObservation())
    f, tau = ctrl.update(0.0, QuadState.hover(3), ReferenceSample.hover(3, [1.0, 0.0, 0.0]))
    assert seen["obs"].shape == (3, 36)
    np.testing.assert_allclose(seen["obs"][:, 0:3], [[1.0, 0.0, 0.0]] * 3)
    np.testing.assert_allclose(f, 0.6 * PARAMS.thrust_max)
    np.testing.assert_allclose(tau, [[0.0, 0.5 * PARAMS.torque_max[1], -0.5 * PARAMS.torque_max[2]]] * 3)
    with pytest.raises(InputError, match="policy must return"):
        PolicyController(lambda o: o[:, :3], TrackerObservation()).update(0.0, QuadState.hover(2),
                                                                          ReferenceSample.hover(2))


# --- power -------------------------------------------------------------------------------
def test_hover_power_matches_momentum_theory():
    per_rotor = PARAMS.hover_thrust / 4
    expected = 4 * per_rotor**1.5 / (0.7 * np.sqrt(2 * 1.225 * np.pi * PARAMS.rotor_radius**2))
    assert hover_power() == pytest.approx(expected, rel=1e-12)
    assert 300 < hover_power() < 450  # W, plausible for a 4.3 kg quadrotor


def test_torque_costs_power_at_constant_thrust():
    f = np.full(4, PARAMS.hover_thrust)
    tau = np.array([[0, 0, 0], [1.0, 0, 0], [0, 0, 0.02], [0, 0, 0.034]])
    p = rotor_power(f, tau)
    assert p[0] < p[1] and p[0] < p[2] < p[3]
    # a rotor cannot push: thrusts below zero are dropped, never negative power
    assert rotor_power(np.array([1.0]), np.array([[6.0, 0, 0]]))[0] > 0
    with pytest.raises(InputError):
        rotor_power(np.array([1.0, np.nan]), np.zeros((2, 3)))
    with pytest.raises(InputError):
        rotor_power(np.ones(3), np.zeros((2, 3)))


def test_power_grows_with_thrust_like_three_halves():
    f = np.array([20.0, 40.0, 80.0])
    p = rotor_power(f, np.zeros((3, 3)))
    np.testing.assert_allclose(p[1:] / p[:-1], 2**1.5, rtol=1e-12)


def test_controllers_and_evaluation_import_without_torch():
    """The flight side flies these controllers where only numpy exists."""
    import subprocess
    import sys

    code = ("import sys, uav.controllers, uav.power, uav.rollout, uav.metrics, train.eval_tracker; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
