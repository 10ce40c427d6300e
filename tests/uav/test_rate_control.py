"""Tests of uav/rate_control.py (the PX4 rate loop), uav/ctbr.py and the rates action space."""

import numpy as np
import pytest

from uav.controllers import PolicyController, TrackerObservation
from uav.ctbr import ALL_CONTROLLERS, GeometricRates
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.rate_control import (
    RATE_DEFAULTS,
    BatchRateController,
    output_from_rates,
    rate_control,
    rate_limits,
    rates_from_output,
)
from uav.references import sample_family
from uav.rollout import evaluate


def test_scalar_and_batched_rate_loops_give_identical_floats():
    rng = np.random.default_rng(0)
    tmax = QuadrotorParams().torque_max
    batch = BatchRateController(tmax)
    b = 6
    integ = [[0.0, 0.0, 0.0] for _ in range(b)]
    dgyro = [[0.0, 0.0, 0.0] for _ in range(b)]
    prev = None
    dt = 0.004
    for _ in range(30):
        sp, gyro = rng.normal(size=(b, 3)), rng.normal(size=(b, 3))
        got = batch.step(sp, gyro, dt)
        for i in range(b):
            g_prev = gyro[i] if prev is None else prev[i]
            alpha = min(1.0, dt * 2.0 * np.pi * 30.0)
            for j in range(3):
                dgyro[i][j] += alpha * ((float(gyro[i, j]) - float(g_prev[j])) / dt - dgyro[i][j])
            want = rate_control(tuple(sp[i]), tuple(gyro[i]), dgyro[i], integ[i], RATE_DEFAULTS, tmax, dt, False)
            assert tuple(got[i]) == want
        prev = gyro.copy()
    assert np.abs(got).max() <= max(tmax)


def test_sitl_controller_uses_the_shared_rate_loop():
    from firmware_sim.sitl.control import Controller
    from firmware_sim.sitl.params import ParamStore

    store = ParamStore()
    values = {k: store.values[k] for k in RATE_DEFAULTS}
    assert values == pytest.approx(RATE_DEFAULTS)  # the vehicle's defaults are the shared ones
    ctrl = Controller(QuadrotorParams(), dict(store.values))
    out = ctrl.rate_control((0.5, -0.2, 0.1), (0.0, 0.0, 0.0), 0.004, False)
    integ = [0.0, 0.0, 0.0]
    assert out == rate_control((0.5, -0.2, 0.1), (0.0, 0.0, 0.0), [0.0, 0.0, 0.0], integ, values,
                               QuadrotorParams().torque_max, 0.004, False)


def test_rates_scaling_round_trips_and_clips():
    p = QuadrotorParams()
    thrust, rates = np.array([10.0, 40.0]), np.array([[0.5, -1.0, 0.2], [3.0, 0.0, -2.0]])
    y = output_from_rates(thrust, rates, p)
    f, w = rates_from_output(y, p)
    np.testing.assert_allclose(f, thrust)
    np.testing.assert_allclose(w, rates)
    f, w = rates_from_output(np.array([[2.0, 2.0, -1.0, 0.5]]), p)
    assert f[0] == p.thrust_max and w[0, 0] == rate_limits()[0] and w[0, 1] == -rate_limits()[1] and w[0, 2] == 0


def test_geometric_rates_tracks_and_the_rates_policy_reproduces_it():
    refs = sample_family("circle", 2, seed=3, n_samples=300)
    res, _ = evaluate(GeometricRates(), refs, seed=1)
    assert res["mean"]["crashed"] == 0 and res["mean"]["pos_err_l1"] < 0.2  # 3 s flights: mostly the joining transient
    assert "geometric-rates" in ALL_CONTROLLERS
    teacher = GeometricRates()

    class Oracle:  # a "policy" that returns the teacher's CTBR command as y: same flight
        def __init__(self):
            self.state = self.ref = None

        def __call__(self, obs):
            f, w = teacher.geometric.rates_command(self.state, self.ref)
            return output_from_rates(f, np.clip(w, -np.array(rate_limits()), np.array(rate_limits())))

    oracle = Oracle()
    ctrl = PolicyController(oracle, TrackerObservation(extended=True), action="rates")
    inner = ctrl._control

    def control(t, state, ref):
        oracle.state, oracle.ref = state, ref
        return inner(t, state, ref)

    ctrl._control = control
    got, _ = evaluate(ctrl, refs, seed=1)
    assert got["mean"]["pos_err_l1"] == pytest.approx(res["mean"]["pos_err_l1"], rel=1e-6)
    with pytest.raises(InputError):
        PolicyController(oracle, TrackerObservation(), action="thrust")
