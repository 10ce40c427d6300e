"""Several simulated vehicles in one process, on PX4's multi-instance SITL convention.

Owns `Fleet`: N `SitlServer`s sharing one event loop and one world, and `instance_config`,
the PX4 convention for instance i (0-based): MAVLink system id 1 + i, offboard link bound to
14580 + i and sending to 14540 + i (MAVSDK / `edgeflight fly` of that vehicle), GCS link
bound to 18570 + i and sending to 14550 (one ground station sees every vehicle by system
id), seed + i, home `spacing` metres east of the previous instance's (each vehicle's local
NED frame has its own home as origin, as in PX4 where home is where the vehicle starts).
A base port of 0 (any free port) stays 0 for every instance.

The world: vehicle i's world position is its home offset plus its local position. After
every physics step of the fleet the pairwise distances are checked; two vehicles whose
centres come closer than `collision_distance` (twice the rotor-tip radius, arm length +
propeller radius of `QuadrotorParams`) collide: counted, recorded (sim time, the two system
ids, distance) and announced on both vehicles' links with a STATUSTEXT; contact ends when
they separate (a new contact is a new collision). Collisions are reported, not resolved.

Physics: the autopilots run per vehicle; the rigid bodies are integrated either each on
its scalar path (`uav.quad_scalar`) or all in one batched `uav.dynamics.Quadrotor.step`
(`step_all`): batched from BATCH_FROM vehicles on when the scalar integrator runs as
Python, where one batched step beats N scalar ones; never by default when it runs compiled
(numba), which beats the batched step with its gather and scatter at 100 vehicles
(benchmarks/bench_sitl_fleet.py measures both, `sitl_fleet`). Both give the same
states to rounding (tests/firmware_sim/test_sitl_fleet.py).
Loops (one thread, the same rules as `loop.py` per vehicle): real time, every vehicle
stepped to the wall clock each pass; lockstep, every vehicle's frame sent, the world
advanced when every vehicle's controller has answered (or its `lockstep_timeout_s` ran out),
as a multi-vehicle PX4 lockstep simulator does.
Must not: build or interpret messages (the servers' modules do), address anything but
127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import math
import select
import threading
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl.config import SitlConfig
from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.lifecycle import ThreadedRunner
from firmware_sim.sitl.loop import (
    _RESEND_S,
    after_step,
    control_step,
    housekeeping,
    physics_step,
    send_frame,
    wall_heartbeat,
)
from firmware_sim.sitl.messages import dispatch
from firmware_sim.sitl.server import SitlServer
from uav.dynamics import Quadrotor, QuadState
from uav.errors import InputError

__all__ = ["Fleet", "instance_config", "MAX_INSTANCES"]

MAX_INSTANCES = 250  # MAVLink system ids 1..250
BATCH_FROM = 32  # vehicles from which the rigid-body step is batched, integrator as Python (sitl_fleet)
_BATCH = 50


def instance_config(base: SitlConfig, index: int, spacing: float | None = None) -> SitlConfig:
    """The config of instance `index` of a fleet built from `base` (PX4's convention), a
    single vehicle (instances = 1)."""
    spacing = base.instance_spacing if spacing is None else spacing

    def port(p: int | None) -> int | None:
        return None if p is None else (p + index if p else 0)

    home = base.home
    if index:
        lat, lon, alt = base.home.to_geodetic(0.0, spacing * index, 0.0)
        home = Home(lat, lon, alt)
    return dataclasses.replace(
        base, instances=1, system_id=base.system_id + index, seed=base.seed + index, home=home,
        offboard_port=port(base.offboard_port), offboard_local_port=port(base.offboard_local_port),
        gcs_local_port=port(base.gcs_local_port))


class Fleet(ThreadedRunner):
    """N simulated vehicles in one world. `run()` blocks, `start()` runs it in a thread,
    `stop()` ends it; `status()` is a dict with every vehicle's status and the collisions."""

    def __init__(self, base: SitlConfig, instances: int | None = None, spacing: float | None = None,
                 batched_physics: bool | None = None):
        instances = base.instances if instances is None else instances
        spacing = base.instance_spacing if spacing is None else spacing
        if isinstance(instances, bool) or not isinstance(instances, int) or not 1 <= instances <= MAX_INSTANCES:
            raise InputError(f"instances must be an integer in 1..{MAX_INSTANCES}, got {instances!r}")
        if base.system_id + instances - 1 > 250:
            raise InputError(f"system ids {base.system_id}..{base.system_id + instances - 1} exceed 250")
        if not (math.isfinite(spacing) and spacing >= 1.5):
            raise InputError(f"spacing between vehicles must be >= 1.5 m, got {spacing!r}")
        self.base, self.spacing = base, float(spacing)
        self.servers: list[SitlServer] = []
        try:
            for i in range(instances):
                self.servers.append(SitlServer(instance_config(base, i, spacing)))
        except Exception:
            self.close()
            raise
        q = base.quad
        self.collision_distance = 2.0 * (q.arm_length + q.rotor_radius)  # m, rotor tips touching
        self.offsets = np.array([[0.0, spacing * i, 0.0] for i in range(instances)])
        self.collisions: list[dict] = []
        self._touching: set[tuple[int, int]] = set()
        self._link_owner = {link: s for s in self.servers for link in s.links}
        # the rigid body of all vehicles in one uav.dynamics step, or each on its scalar path
        if batched_physics is None:  # the compiled scalar step beats the batched one at 100 vehicles (sitl_fleet)
            batched_physics = instances >= BATCH_FROM and not self.servers[0].vehicle.dynamics.compiled
        self.batched_physics = bool(batched_physics)
        self._dynamics = Quadrotor(base.quad, base.integrator)
        self._state = QuadState.hover(instances)
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.wall_elapsed = 0.0
        self.cpu_time_s = 0.0

    # ------------------------------------------------------------------ world
    @property
    def t(self) -> float:
        return self.servers[0].vehicle.t

    def world_positions(self) -> np.ndarray:
        """(N, 3) true positions in the world frame (NED at instance 0's home) [m]."""
        return self.offsets + np.array([s.vehicle.physics.position for s in self.servers])

    def check_collisions(self) -> None:
        p = self.world_positions()
        n = len(p)
        if n < 2:
            return
        d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
        close = np.argwhere(np.triu(d < self.collision_distance, 1))
        now = {(int(i), int(j)) for i, j in close}
        for i, j in sorted(now - self._touching):
            a, b = self.servers[i], self.servers[j]
            self.collisions.append({"t": a.vehicle.t, "systems": [a.system_id, b.system_id],
                                    "distance_m": float(d[i, j])})
            for s, other in ((a, b), (b, a)):
                with s.lock:
                    s.counters["collisions"] += 1
                    s.text(M.MAV_SEVERITY_CRITICAL, f"Collision with vehicle {other.system_id}")
        self._touching = now

    def step_all(self) -> None:
        """One physics step of every vehicle (each under its lock), autopilots first; the
        rigid bodies batched in one `Quadrotor.step` when `batched_physics`."""
        servers = self.servers
        if not self.batched_physics:
            for s in servers:
                with s.lock:
                    physics_step(s)
            return
        commands, forces = [], []
        for s in servers:
            with s.lock:
                commands.append(control_step(s))
                forces.append(s.vehicle.begin_step())
        st = self._state
        phys = [s.vehicle.physics for s in servers]
        st.position[:] = [p.position for p in phys]
        st.velocity[:] = [p.velocity for p in phys]
        st.rotation.reshape(len(phys), 9)[:] = [p.rotation for p in phys]
        st.body_rate[:] = [p.body_rate for p in phys]
        thrust = np.array([c[0] for c in commands], dtype=float)
        torque = np.array([c[1] for c in commands], dtype=float)
        force = None
        if any(f is not None for f in forces):
            force = np.array([(0.0, 0.0, 0.0) if f is None else f for f in forces], dtype=float)
        self._dynamics.step(st, thrust, torque, servers[0].vehicle.dt, force=force, out=st)
        saturated = self._dynamics.last_saturated.tolist()
        for i, s in enumerate(servers):
            with s.lock:
                s.vehicle.set_integrated(st, i, commands[i][0], commands[i][1], saturated[i])
                s.vehicle.finish_step()
                after_step(s)

    # ------------------------------------------------------------------ lifecycle
    # start() / stop() / with: ThreadedRunner's
    thread_name = "edgeflight-sitl-fleet"

    def _mark_running(self) -> None:
        for s in self.servers:
            s._running = True

    def close(self) -> None:
        for s in self.servers:
            s.close()

    def run(self, duration: float | None = None) -> None:
        """Run every vehicle until stop() (or `duration` sim seconds)."""
        cpu0, wall0 = time.thread_time(), time.monotonic()
        for s in self.servers:
            with s.lock:
                s._running = True
        try:
            if self.base.lockstep:
                self._run_lockstep(duration)
            else:
                self._run_realtime(duration)
        finally:
            self.wall_elapsed = time.monotonic() - wall0
            self.cpu_time_s += time.thread_time() - cpu0
            for s in self.servers:
                s.wall_elapsed, s.cpu_time_s = self.wall_elapsed, self.cpu_time_s / len(self.servers)
                with s.lock:
                    s._running = False
                    s.lock.notify_all()

    # ------------------------------------------------------------------ loops
    def _poll(self, timeout: float) -> None:
        links = list(self._link_owner)
        try:
            ready, _, _ = select.select(links, [], [], timeout)
        except (OSError, ValueError):
            return
        for link in ready:
            s = self._link_owner[link]
            with s.lock:
                for msg, addr in link.receive(64):
                    try:
                        dispatch(s, link, addr, msg)
                    except Exception:  # a handler must never take the vehicle down
                        s.counters["messages_ignored"] += 1
                s.publish()

    def _run_realtime(self, duration) -> None:
        speed, servers = self.base.speed, self.servers
        dt = servers[0].vehicle.dt
        end = duration - 1e-9 if duration is not None else float("inf")
        t0 = time.monotonic() - self.t / speed
        while not self.stopping.is_set() and self.t < end:
            target = (time.monotonic() - t0) * speed
            n = 0
            while self.t + dt <= target + 1e-9 and n < _BATCH and self.t < end:
                self.step_all()
                self.check_collisions()
                n += 1
            if n == _BATCH and target - self.t > 0.1:  # far behind: drop the backlog
                for s in servers:
                    s.counters["realtime_overruns"] += 1
                t0 = time.monotonic() - self.t / speed
            for s in servers:
                with s.lock:
                    s.streams.send_due(s)
                    housekeeping(s)
                    s.publish()
            self._poll(max(0.0, (self.t + dt - (time.monotonic() - t0) * speed) / speed))

    def _run_lockstep(self, duration) -> None:
        servers = self.servers
        end = duration - 1e-9 if duration is not None else float("inf")
        timeout = self.base.lockstep_timeout_s
        for s in servers:
            s.streams.hold = True
        try:
            while not self.stopping.is_set() and self.t < end:
                for s in servers:
                    with s.lock:
                        s.frame.answered = False
                        send_frame(s)
                        s.publish()
                waited_from = time.monotonic()
                resend_at = waited_from + _RESEND_S
                timed_out = False
                while not all(s.frame.answered for s in servers) and not self.stopping.is_set():
                    now = time.monotonic()
                    if timeout and now - waited_from >= timeout:
                        timed_out = True
                        break
                    if now >= resend_at:
                        for s in servers:
                            if not s.frame.answered:
                                with s.lock:
                                    wall_heartbeat(s, force=True)
                                    send_frame(s)
                                    s.publish()
                        resend_at = now + _RESEND_S
                    self._poll(min(0.05, max(0.0, resend_at - now)))
                if self.stopping.is_set():
                    break
                steps = servers[0].frame.steps
                for s in servers:
                    with s.lock:
                        if timed_out and not s.frame.answered:
                            s.counters["lockstep_timeouts"] += 1
                        s.counters["lockstep_frames"] += 1
                for _ in range(steps):
                    self.step_all()
                    for s in servers:
                        with s.lock:
                            s.streams.send_due(s)
                    self.check_collisions()
                for s in servers:
                    with s.lock:
                        housekeeping(s)
                        s.publish()
        finally:
            for s in servers:
                s.streams.hold = False

    # ------------------------------------------------------------------ status
    def status(self) -> dict:
        wall = self.wall_elapsed
        return {"instances": len(self.servers), "sim_time_s": self.t, "wall_time_s": wall,
                "real_time_factor": self.t / wall if wall > 0 else None, "cpu_time_s": self.cpu_time_s,
                "collision_distance_m": self.collision_distance, "collisions": list(self.collisions),
                "vehicles": [s.status() for s in self.servers],
                "error": repr(self.error) if self.error else None}
