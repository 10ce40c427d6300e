"""Tests of uav/rollout.py (closed-loop flights under the evaluation protocol) and uav/metrics.py."""

import numpy as np
import pytest

from uav.controllers import CascadedPID, GeometricController, ReferenceSample
from uav.dynamics import Quadrotor
from uav.errors import InputError
from uav.metrics import TRACK_THRESHOLD, Flight, finite_mean, flight_metrics, relative_change, summarize
from uav.power import rotor_power
from uav.references import References, sample_family
from uav.rollout import CRASH_DISTANCE, GUST_EARLIEST, INITIAL_OFFSET, control_step, evaluate, fly, initial_state


@pytest.fixture(scope="module")
def refs():
    return References.concatenate([sample_family("circle", 2, seed=11, n_samples=400),
                                   sample_family("line", 1, seed=12, n_samples=400)])


def _fly_by_hand(controller, refs, seed):
    """The protocol spelled out with `Quadrotor.step` alone (no crash handling: none crash)."""
    quad = Quadrotor(controller.params)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(len(refs), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    state = initial_state(refs, seed)
    np.testing.assert_array_equal(state.position, refs.pos[:, 0] + INITIAL_OFFSET * d)
    controller.reset(len(refs))
    dist, power = [], []
    for n in range(refs.pos.shape[1]):
        ref = ReferenceSample.at(refs, n)
        dist.append(np.linalg.norm(state.position - ref.pos, axis=1))
        f, tau = quad.saturate(*controller.update(n * refs.dt, state, ref))[:2]
        power.append(rotor_power(f, tau, controller.params))
        state = quad.step(state, f, tau, refs.dt)
    return np.stack(dist, axis=1), np.stack(power, axis=1)


@pytest.mark.parametrize("make", [CascadedPID, GeometricController])
def test_fly_is_the_protocol_stepped_by_hand(refs, make):
    flight = fly(make(), refs, seed=3)
    dist, power = _fly_by_hand(make(), refs, seed=3)
    assert not flight.crashed.any() and np.all(flight.crash_step == refs.pos.shape[1])
    np.testing.assert_array_equal(flight.distance, dist)
    np.testing.assert_array_equal(flight.power, power)
    np.testing.assert_allclose(flight.distance[:, 0], INITIAL_OFFSET, rtol=1e-12)


def test_each_flight_is_independent_of_the_batch(refs):
    """Vehicle i of a batched flight follows the trace it has when flown alone from the same start."""
    together = fly(GeometricController(), refs, seed=5)
    start = initial_state(refs, 5)
    for i in range(len(refs)):
        one = refs[np.array([i])]
        ctrl, quad = GeometricController(), Quadrotor(GeometricController().params)
        ctrl.reset(1)
        state = initial_state(one, 0, offset=0.0)
        state.position[:] = start.position[i]
        dist = []
        for n in range(one.pos.shape[1]):
            ref = ReferenceSample.at(one, n)
            dist.append(np.linalg.norm(state.position - ref.pos, axis=1)[0])
            state, _, _ = control_step(ctrl, quad, n, one.dt, state, ref)
        np.testing.assert_allclose(together.distance[i], dist, rtol=0, atol=1e-12)


class _DropsFirst(GeometricController):
    """The geometric controller, except that vehicle 0 gets no thrust (it falls)."""

    def _control(self, t, state, ref):
        thrust, torque = super()._control(t, state, ref)
        thrust = thrust.copy()
        thrust[0] = 0.0
        return thrust, torque


def test_a_crash_is_detected_frozen_and_left_out_of_the_means(refs):
    flight = fly(_DropsFirst(), refs, seed=3)
    clean = fly(GeometricController(), refs, seed=3)
    assert flight.crashed.tolist() == [True, False, False]
    # 1-3 m of free fall (z = -1..-3 m) reaches the ground or CRASH_DISTANCE within 0.8 s
    assert 40 < flight.crash_step[0] < 80
    assert np.all(flight.distance[0, :flight.crash_step[0]] <= CRASH_DISTANCE)
    assert np.all(np.isfinite(flight.distance))
    np.testing.assert_array_equal(flight.distance[1:], clean.distance[1:])  # the others never notice
    m = flight_metrics(flight)
    assert np.isnan(m["pos_err_l1"][0]) and np.isnan(m["track_time"][0]) and m["crashed"][0] == 1.0
    s = summarize(m, np.asarray(refs.shape))
    assert s["mean"]["crashed"] == pytest.approx(1 / 3)
    assert s["mean"]["pos_err_l1"] == pytest.approx(flight_metrics(clean)["pos_err_l1"][1:].mean(), rel=1e-12)


def test_gusts_hit_after_the_joining_transient(refs):
    flight = fly(GeometricController(), refs, seed=2, gust="small")
    t_len = refs.pos.shape[1]
    assert np.all((flight.gust_onset >= GUST_EARLIEST) & (flight.gust_onset <= t_len - 100))
    np.testing.assert_allclose(np.linalg.norm(flight.gust_force, axis=1), 10.0)
    assert np.all(flight.gust_force[:, 2] == 0.0)  # horizontal
    m = flight_metrics(flight)
    assert np.all(m["peak_deviation"] > 0) and np.all(m["recovered"] == 1.0)
    with pytest.raises(InputError, match="at least"):
        fly(GeometricController(), sample_family("line", 1, seed=1, n_samples=350), gust="small")


def test_evaluate_pins_the_baseline_numbers(refs):
    """Known-good numbers of the protocol (PID and geometric on three fixed references)."""
    pid, _ = evaluate(CascadedPID(), refs, seed=0)
    geo, _ = evaluate(GeometricController(), refs, seed=0)
    assert list(pid) == ["line", "circle", "mean"] and pid["mean"]["flights"] == 3
    for res, want in ((pid, PINNED["pid"]), (geo, PINNED["geometric"])):
        for key, value in want.items():
            assert res["mean"][key] == pytest.approx(value, rel=1e-9), key
    assert geo["mean"]["steady_pos_err_l1"] < pid["mean"]["steady_pos_err_l1"]


PINNED = {  # known-good values of this protocol and these controllers: a change here is a changed result
    "pid": {"pos_err_l1": 0.07776102429557498, "vel_err_l1": 0.19851040197886183, "power": 468.0836673041343,
            "steady_pos_err_l1": 0.0027041384485791344, "track_time": 0.55},
    "geometric": {"pos_err_l1": 0.09242046024988936, "vel_err_l1": 0.2064586909195744, "power": 442.45648253733134,
                  "steady_pos_err_l1": 7.79789464871214e-05, "track_time": 0.66},
}


def test_protocol_input_checks(refs):
    with pytest.raises(InputError, match="differs from the controller period"):
        fly(GeometricController(dt=0.02), refs)
    with pytest.raises(InputError):
        fly(GeometricController(), refs, gust="medium")


def _flight(distance, onset=None):
    k, t = distance.shape
    z = np.zeros((k, t))
    return Flight(pos_err_l1=distance, vel_err_l1=z, distance=distance, power=z + 300.0,
                  crashed=np.zeros(k, bool), crash_step=np.full(k, t), dt=0.01,
                  gust_onset=None if onset is None else np.asarray(onset))


def test_track_time_peak_and_recovery_on_known_traces():
    t = 1000
    d = np.full((3, t), 0.01)
    d[0, :50] = 0.5  # joins after 50 steps
    d[1, :] = 0.5  # never tracks
    d[2, :20] = 0.5
    d[2, 600:640] = 0.2  # a gust at 600 pushes it out for 40 steps
    d[2, 640:700] = 0.015  # inside e_pre + 1 cm from 640 on
    m = flight_metrics(_flight(d, onset=[400, 400, 600]))
    np.testing.assert_allclose(m["track_time"], [0.5, 10.0, 6.4])
    np.testing.assert_allclose(m["tracked"], [1.0, 0.0, 1.0])
    np.testing.assert_allclose(m["peak_deviation"][2], 0.2)
    np.testing.assert_allclose(m["recovery_time"][2], 0.4)
    assert TRACK_THRESHOLD == 0.1
    s = summarize(m, np.array(["line", "line", "circle"]))
    assert s["line"]["flights"] == 2 and s["mean"]["flights"] == 3
    assert s["mean"]["power"] == pytest.approx(300.0)
    assert relative_change(0.42, 1.0) == pytest.approx(0.58)
    assert np.isnan(relative_change(1.0, 0.0))
    assert finite_mean(np.array([1.0, np.nan, 3.0])) == 2.0 and np.isnan(finite_mean(np.array([np.nan])))


class _YawLess(GeometricController):
    """Lee's law without any yaw torque: the heading drifts while the position is tracked."""

    def _control(self, t, state, ref):
        thrust, torque = super()._control(t, state, ref)
        return thrust, torque * np.array([1.0, 1.0, 0.0])


def test_yaw_error_is_recorded_and_sees_a_controller_that_drops_the_heading(refs):
    good = flight_metrics(fly(GeometricController(), refs, seed=2))
    bad = flight_metrics(fly(_YawLess(), refs, seed=2))
    assert np.all(good["yaw_err"] < np.radians(2.0))
    assert np.all(bad["yaw_err"] > 5 * good["yaw_err"])
    assert np.all((bad["yaw_err"] >= 0) & (bad["yaw_err"] <= np.pi))
