"""Inference backends of the ARM-side controller: what turns (state, desired state) into
thrust and torques.

Owns `TrackerBackend` (the interface), the four backends of `edgeflight fly --backend`:
- `golden`: the tracker actor's int16 bundle through `export.golden` (numpy integers, the
  bit-exact reference of docs/bundle-format.md);
- `rtl`: the same bundle on the simulated FPGA MAC array (`hdl`, Amaranth's simulator or
  Verilator), every inference also run on the golden model and compared code by code;
- `pid` and `geometric`: the model-based trackers of `uav.controllers`;
and `normalized_controls`, the vehicle's SET_ACTUATOR_CONTROL_TARGET scaling (torques in
[-1, 1] of the airframe's torque limits, thrust in [0, 1] of its maximum thrust).
Must not: talk MAVLink or import torch; hdl is imported only when the rtl backend is built.

Every backend takes a `uav.dynamics.QuadState` (batch 1, the estimate), a
`uav.controllers.ReferenceSample` (batch 1) and the estimated world acceleration (3,)
[m/s^2] and returns (thrust [N], torque (3,) [N m]) saturated to the vehicle's limits.
The actor's observation is `uav.controllers.TrackerObservation.build`'s vector (computed by
its batch-1 twin `uav.observation_scalar`) with that acceleration (the IMU's, instead of a
backward difference of velocities, which at 8-10 ms periods multiplies the velocity noise
by ~140).
"""

from __future__ import annotations

import numpy as np

from firmware_sim.controller.actor_kernel import DenseChainKernel
from uav.controllers import CascadedPID, GeometricController, TrackerObservation, output_scaling
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.observation_scalar import ScalarTrackerObservation
from uav.rate_control import rate_limits, rates_from_output

__all__ = ["TrackerBackend", "ControllerBackend", "ActorBackend", "BACKENDS", "make_backend", "normalized_controls",
           "load_tracker_model"]

BACKENDS = ("golden", "rtl", "pid", "geometric")


def normalized_controls(thrust: float, torque, params: QuadrotorParams) -> list[float]:
    """SET_ACTUATOR_CONTROL_TARGET group 0: [roll, pitch, yaw torque / torque_max (each in
    [-1, 1]), thrust / thrust_max (in [0, 1]), 0, 0, 0, 0]."""
    u = [min(max(float(q) / float(t), -1.0), 1.0) for q, t in zip(torque, params.torque_max)]
    f = min(max(float(thrust) / params.thrust_max, 0.0), 1.0)
    return [u[0], u[1], u[2], f, 0.0, 0.0, 0.0, 0.0]


class TrackerBackend:
    """Interface: `command(t, state, ref, acceleration) -> (thrust N, torque (3,) N m)`;
    `reset()` forgets controller memory; `info()` is a dict for the metrics."""

    name = "backend"

    def __init__(self, params: QuadrotorParams | None = None):
        self.params = params or QuadrotorParams()
        self.calls = 0

    def reset(self) -> None:
        pass

    action = "torque"
    """What `command` gives: 'torque' (thrust + body torques) or 'rates' (thrust + body rates)."""

    def command(self, t, state, ref, acceleration):
        raise NotImplementedError

    def rates_command(self, t, state, ref, acceleration):
        """(thrust N, body-rate setpoint (3,) rad/s) for SET_ATTITUDE_TARGET (CTBR offboard)."""
        raise InputError(f"the {self.name} tracker gives torques, not body rates: fly it with --offboard actuator")

    def info(self) -> dict:
        return {"backend": self.name, "inferences": self.calls, "action": self.action}


class ControllerBackend(TrackerBackend):
    """A `uav.controllers.Controller` (pid or geometric) as a backend."""

    def __init__(self, controller, params: QuadrotorParams | None = None):
        super().__init__(params or controller.params)
        self.controller = controller
        self.name = controller.name

    def reset(self) -> None:
        self.controller.reset(1)

    def command(self, t, state, ref, acceleration):
        self.calls += 1
        thrust, torque = self.controller.update(t, state, ref)
        return float(thrust[0]), torque[0]

    def rates_command(self, t, state, ref, acceleration):
        if not isinstance(self.controller, GeometricController):
            return super().rates_command(t, state, ref, acceleration)
        self.calls += 1
        thrust, rates = self.controller.rates_command(state, ref)
        lim = np.asarray(rate_limits())
        return float(thrust[0]), np.clip(rates[0], -lim, lim)


def load_tracker_model(path):
    """The golden model of a tracker actor bundle (InputError if the file is not one)."""
    from export.golden import GoldenModel

    model = GoldenModel.load(path)
    if model.bundle.kind != "tracker_actor":
        raise InputError(f"{path}: a {model.bundle.kind!r} bundle, not a tracker (tracker_actor)")
    if len(model.input_names) != 1:
        raise InputError(f"{path}: a tracker bundle takes one input, got {model.input_names}")
    shape = tuple(model.shapes[model.input_names[0]])
    if shape not in ((36,), (42,)):
        raise InputError(f"{path}: tracker input must be the 36- or 42-dim observation, got {shape}")
    out = model.output_names[0]
    if tuple(model.shapes[out]) != (4,):
        raise InputError(f"{path}: tracker output must be 4 values (thrust, 3 torques), got {model.shapes[out]}")
    return model


class ActorBackend(TrackerBackend):
    """The tracker actor from an int16 bundle: golden model, or the RTL with a golden check.

    y = actor(observation) is the bundle output's real value q * 2^-frac (before any output
    scaling in the bundle), and the command is `uav.controllers.command_from_output(y)`, the
    scaling the actor was trained with. The golden model runs on `export.golden_fast` (the
    same codes at batch 1, without the reference interpreter's per-call overhead) when the
    bundle is a dense chain, as one compiled call where numba is installed
    (`controller.actor_kernel`, the same codes); any other bundle runs on `export.golden`
    (`info()` says which).
    """

    def __init__(self, model, rtl: dict | None = None, params: QuadrotorParams | None = None, dt: float = 0.01):
        super().__init__(params)
        self.model = model
        self.input = model.input_names[0]
        self.output = model.output_names[0]
        size = int(model.shapes[self.input][0])
        self.observation = TrackerObservation(extended=size == 42, dt=dt)
        self.scalar_observation = ScalarTrackerObservation(extended=size == 42)
        from export.golden_fast import DenseFastPath, unsupported

        self._scaling = None  # (params, output scaling as floats), see _command_from_output
        self.fast_reason = unsupported(model)
        self.fast = DenseFastPath(model) if self.fast_reason is None else None
        # the same codes as one compiled call (None without numba): controller.actor_kernel
        self.kernel = DenseChainKernel.build(self.fast) if self.fast is not None and rtl is None else None
        self.name = "golden" if rtl is None else "rtl"
        source = model.bundle.meta.get("source_config", {}) if isinstance(model.bundle.meta, dict) else {}
        self.action = source.get("action", "torque") if isinstance(source, dict) else "torque"
        self.rtl = None
        self.mismatches = 0
        self.rtl_cycles: list[int] = []
        if rtl is not None:
            self._build_rtl(**rtl)

    def _build_rtl(self, lanes: int = 16, simulator: str = "verilator") -> None:
        from hdl.compiler import compile_bundle
        from hdl.params import ArrayConfig

        if simulator not in ("amaranth", "verilator"):
            raise InputError(f"RTL simulator must be amaranth or verilator, got {simulator!r}")
        program = compile_bundle(self.model.bundle, ArrayConfig(lanes=int(lanes)))
        if simulator == "verilator":
            from hdl import verilator

            if not verilator.available():  # a missing tool, not bad input
                raise RuntimeError("the rtl backend with --rtl-sim verilator needs verilator and a C++ compiler "
                                 "(Debian package 'verilator'); use --rtl-sim amaranth")
            run = _VerilatorRunner(program)
        else:
            from hdl.sim import simulate as run
        self.rtl = {"program": program, "run": run, "lanes": int(lanes), "simulator": simulator}

    def reset(self) -> None:
        self.observation.reset()

    def infer(self, obs: np.ndarray) -> np.ndarray:
        """Actor outputs y (B, 4) for observations (B, D)."""
        if self.fast is not None and self.rtl is None and obs.shape[0] == 1:
            return (self.kernel or self.fast).predict_raw(obs)
        codes = self.model.quantize_inputs({self.input: obs})
        golden = self.model.run_codes(codes)[self.output]
        if self.rtl is not None:
            res = self.rtl["run"](self.rtl["program"], codes)
            out = np.asarray(res.outputs[self.output])
            self.mismatches += int(np.count_nonzero(out != golden))
            self.rtl_cycles.extend(int(c) for c in res.cycles)
            golden = out
        return self.model.dequantize(self.output, golden)

    def command(self, t, state, ref, acceleration):
        self.calls += 1
        obs = self.scalar_observation.build(state, ref, acceleration)
        y = self.infer(obs)
        if self.action != "torque":
            raise InputError("this tracker bundle is a rates (CTBR) actor: fly it with --offboard rates")
        return self._command_from_output(y)

    def _command_from_output(self, y) -> tuple[float, np.ndarray]:
        """`uav.controllers.command_from_output` at batch 1 on Python floats: the same
        products, sums and clips of float64 numbers (numpy's clip is max-then-min), without
        the numpy calls of the batched form."""
        p = self.params
        scaling = self._scaling
        if scaling is None or scaling[0] is not p:
            offset, gain = output_scaling(p)
            scaling = self._scaling = (p, offset.tolist(), gain.tolist(), float(p.thrust_min), float(p.thrust_max),
                                       [float(t) for t in p.torque_max])
        _, offset, gain, lo, hi, t = scaling
        u = [o + g * v for o, g, v in zip(offset, gain, np.asarray(y, dtype=float)[0].tolist())]
        torque = np.array([min(max(u[i + 1], -t[i]), t[i]) for i in range(3)])
        return min(max(u[0], lo), hi), torque

    def rates_command(self, t, state, ref, acceleration):
        if self.action != "rates":
            return super().rates_command(t, state, ref, acceleration)
        self.calls += 1
        obs = self.scalar_observation.build(state, ref, acceleration)
        thrust, rates = rates_from_output(self.infer(obs), self.params)
        return float(thrust[0]), rates[0]

    def info(self) -> dict:
        out = super().info()
        out["observation"] = self.observation.size
        out["golden_path"] = "export.golden_fast" if self.fast is not None else f"export.golden ({self.fast_reason})"
        out["golden_compiled"] = self.kernel is not None  # export.golden_fast's arithmetic as one numba call
        if self.rtl is not None:
            cyc = self.rtl_cycles
            out.update(rtl_simulator=self.rtl["simulator"], rtl_lanes=self.rtl["lanes"],
                       rtl_mismatched_codes=self.mismatches,
                       rtl_cycles_per_inference=int(np.median(cyc)) if cyc else None)
        return out


class _VerilatorRunner:
    """One inference per call on the Verilator model of the array, built once.

    `hdl.verilator.simulate` regenerates the Verilog (to find its cached build) on every call,
    seconds each; in the loop the executable is built (or found) once here and then run per
    control step with the host driver's own input format (the one `hdl.verilator.simulate`
    writes: "B n_in n_out", the input slots, the output slots, then one line of input codes
    per vector; it answers "cycles out..." per vector and a "ticks" line).
    """

    def __init__(self, program):
        import tempfile

        from hdl.verilator import build

        self.exe = str(build(program))
        self.program = program
        self.inputs = list(program.inputs)
        self.outputs = list(program.outputs)
        islots = np.concatenate([program.input_slots(n) for n in self.inputs])
        oslots = np.concatenate([program.output_slots(n) for n in self.outputs])
        self.out_sizes = [program.output_slots(n).size for n in self.outputs]
        self.header = (f"1 {islots.size} {oslots.size}\n" + " ".join(map(str, islots.tolist())) + "\n"
                       + " ".join(map(str, oslots.tolist())) + "\n")
        self.dir = tempfile.mkdtemp(prefix="edgeflight_rtl_")

    def __call__(self, program, codes: dict):
        import os
        import subprocess
        from types import SimpleNamespace

        vec = np.concatenate([np.asarray(codes[n]).reshape(-1) for n in self.inputs])
        fin, fout = os.path.join(self.dir, "in.txt"), os.path.join(self.dir, "out.txt")
        with open(fin, "w") as f:
            f.write(self.header + " ".join(map(str, vec.astype(np.int64).tolist())) + "\n")
        proc = subprocess.run([self.exe, fin, fout], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"verilator model failed with status {proc.returncode}: {proc.stderr.strip()[:200]}")
        with open(fout) as f:
            row = [int(v) for v in f.readline().split()]
        outs, pos = {}, 1
        for name, size in zip(self.outputs, self.out_sizes):
            outs[name] = np.array(row[pos:pos + size], dtype=np.int64).reshape((1,) + tuple(program.shapes[name]))
            outs[name] = outs[name].astype(np.int16)
            pos += size
        return SimpleNamespace(outputs=outs, cycles=[row[0]])


def make_backend(name: str, tracker_path=None, params: QuadrotorParams | None = None, dt: float = 0.01,
                 rtl_lanes: int = 16, rtl_sim: str = "verilator") -> TrackerBackend:
    """The backend `name` (one of BACKENDS); golden and rtl need the tracker bundle path."""
    params = params or QuadrotorParams()
    if name == "geometric":
        return ControllerBackend(GeometricController(params, dt=dt), params)
    if name == "pid":
        return ControllerBackend(CascadedPID(params, dt=dt), params)
    if name in ("golden", "rtl"):
        if tracker_path is None:
            raise InputError(f"the {name} backend needs a tracker bundle (--tracker FILE.ef16)")
        model = load_tracker_model(tracker_path)
        rtl = {"lanes": rtl_lanes, "simulator": rtl_sim} if name == "rtl" else None
        return ActorBackend(model, rtl=rtl, params=params, dt=dt)
    raise InputError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")
