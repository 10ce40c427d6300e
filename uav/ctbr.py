"""The geometric controller flown as collective thrust + body rates (CTBR).

Owns `GeometricRates` (the rates actor's teacher, also a baseline: `GeometricController.
rates_command` through the PX4 rate loop of `uav.rate_control`) and `ALL_CONTROLLERS`
(the model-based controllers by CLI name, torque and rates). Must not: import anything
beyond numpy and `uav`.
"""

from __future__ import annotations

import numpy as np

from uav.controllers import CONTROLLERS, DEFAULT_DT, Controller, GeometricController
from uav.dynamics import QuadrotorParams
from uav.rate_control import BatchRateController, rate_limits

__all__ = ["GeometricRates", "ALL_CONTROLLERS"]


class GeometricRates(Controller):
    """The geometric controller as a CTBR command (`GeometricController.rates_command`)
    through the PX4 rate loop: the rates actor's teacher, flown as a baseline."""

    name = "geometric-rates"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT, rate_params=None):
        super().__init__(params, dt)
        self.geometric = GeometricController(self.params, dt)
        self.rate_loop = BatchRateController(self.params.torque_max, rate_params)
        self.limits = np.asarray(rate_limits(self.rate_loop.params))

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.rate_loop.reset(batch)

    def _control(self, t, state, ref):
        thrust, rates = self.geometric.rates_command(state, ref)
        return thrust, self.rate_loop.step(np.clip(rates, -self.limits, self.limits), state.body_rate, self.dt)


ALL_CONTROLLERS = {**CONTROLLERS, "geometric-rates": GeometricRates}
"""Model-based controllers by CLI name, including the CTBR form of the geometric one."""
