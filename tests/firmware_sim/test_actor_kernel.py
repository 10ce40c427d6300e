"""The golden backend's batch-1 pieces give the reference numbers bit for bit: the compiled
actor (controller.actor_kernel) the codes of export.golden_fast, and the scalar output
scaling uav.controllers.command_from_output's thrust and torques."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from export.golden_fast import DenseFastPath
from firmware_sim import compiled as jit
from firmware_sim.controller.actor_kernel import DenseChainKernel, dense_chain
from firmware_sim.controller.backends import load_tracker_model, make_backend
from uav.controllers import command_from_output
from uav.errors import InputError

SHIPPED_TRACKER = Path(__file__).resolve().parents[2] / "artifacts" / "tracker.ef16"
needs_tracker = pytest.mark.skipif(not SHIPPED_TRACKER.is_file(), reason="no shipped tracker bundle")


def _inputs(size: int, n: int):
    rng = np.random.default_rng(5)
    for k in range(n):  # small to far past saturation, and exact zeros
        x = rng.normal(0, 1, size) * [0.01, 0.3, 1.0, 4.0, 30.0, 1e6][k % 6]
        if k % 7 == 0:
            x[rng.integers(0, size, 5)] = 0.0
        yield x


@needs_tracker
def test_python_kernel_equals_the_fast_path():
    fast = DenseFastPath(load_tracker_model(SHIPPED_TRACKER))
    kernel = DenseChainKernel(fast, dense_chain)  # the Python function, uncompiled
    for x in _inputs(fast.size, 60):
        assert kernel.predict_raw(x).tobytes() == fast.predict_raw(x).tobytes()


@needs_tracker
@pytest.mark.skipif(not jit.available(), reason="no numba")
def test_compiled_kernel_equals_the_fast_path():
    fast = DenseFastPath(load_tracker_model(SHIPPED_TRACKER))
    kernel = DenseChainKernel.build(fast)
    assert kernel is not None
    for x in _inputs(fast.size, 3000):
        assert kernel.predict_raw(x).tobytes() == fast.predict_raw(x[None]).tobytes()
    bad = np.zeros(fast.size)
    bad[3] = np.nan
    with pytest.raises(InputError):
        kernel.predict_raw(bad)
    with pytest.raises(InputError):
        kernel.predict_raw(np.zeros(fast.size + 1))
    assert make_backend("golden", SHIPPED_TRACKER).info()["golden_compiled"]


@needs_tracker
def test_scalar_output_scaling_equals_command_from_output():
    backend = make_backend("golden", SHIPPED_TRACKER)
    rng = np.random.default_rng(9)
    for k in range(2000):  # inside [0, 1], on the edges, and saturated on both sides
        y = rng.uniform(-0.6, 1.6, (1, 4)) if k % 5 else rng.choice([-0.1, 0.0, 0.5, 1.0, 1.1], (1, 4))
        thrust, torque = backend._command_from_output(y)
        want_thrust, want_torque = command_from_output(y, backend.params)
        assert isinstance(thrust, float) and thrust == float(want_thrust[0])
        assert torque.dtype == np.float64 and torque.tobytes() == want_torque[0].tobytes()
