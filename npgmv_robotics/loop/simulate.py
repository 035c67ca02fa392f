"""The closed loop: sample q, ask the controller for tau, hold it for Ts through the actuators
(saturation, optional transport delay), integrate Pinocchio's forward dynamics with RK4.

The simulator knows nothing about which controller it runs: only `reset()`, `step()` and
`preview_samples` (see interfaces.py).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import ConfigError, RunStopped
from npgmv_robotics.loop.interfaces import Controller, Preview
from npgmv_robotics.loop.reference import Reference


class SimulationError(RunStopped):
    """The closed loop produced something unusable (a non-finite measurement or torque)."""


@dataclass(frozen=True)
class PlantOptions:
    """The simulated actuators and sensors.

    tau_limit: (nv,) symmetric torque saturation (N·m or N); actuation_delay: samples between a
    command and its effect; substeps: RK4 steps per Ts; meas_noise_std: white noise on the
    measured q (rad); seed: of that noise; viscous_friction (N·m·s/rad) and coulomb_friction
    (N·m) per joint: the joint torque is tau - b v - c tanh(v / 1e-3).
    """

    tau_limit: np.ndarray
    actuation_delay: int = 0
    substeps: int = 4
    meas_noise_std: float = 0.0
    seed: int = 0
    viscous_friction: np.ndarray | float = 0.0
    coulomb_friction: np.ndarray | float = 0.0


@dataclass(frozen=True)
class SimulationResult:
    """Sampled closed-loop signals, row i at t = i Ts: q (joint coordinates, `Robot.coordinates`:
    the joint angles, also for continuous joints), v (true), q_ref, tau (applied after
    saturation and delay), tau_cmd (what the controller asked), step_time_s per control step."""

    controller: str
    ts: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_ref: np.ndarray
    tau: np.ndarray
    tau_cmd: np.ndarray
    step_time_s: np.ndarray
    wall_s: float


COULOMB_SMOOTHING = 1e-3  # rad/s: Coulomb friction as c tanh(v / this), smooth for RK4


def rk4_step(robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, h: float,
             viscous: np.ndarray | float = 0.0, coulomb: np.ndarray | float = 0.0):
    """One RK4 step of q_dot = v, v_dot = aba(q, v, tau - friction(v)), positions through
    pinocchio.integrate (plain addition for an arm of revolute and prismatic joints)."""
    model, data = robot.model, robot.data
    if np.any(viscous) or np.any(coulomb):
        def aba(model, data, q, v, tau):
            return pin.aba(model, data, q, v,
                           tau - viscous * v - coulomb * np.tanh(v / COULOMB_SMOOTHING))
    else:
        aba = pin.aba
    integ = (lambda q0, dq: q0 + dq) if robot.is_euclidean else robot.integrate
    half = 0.5 * h
    a1 = aba(model, data, q, v, tau)
    v2 = v + half * a1
    a2 = aba(model, data, integ(q, half * v), v2, tau)
    v3 = v + half * a2
    a3 = aba(model, data, integ(q, half * v2), v3, tau)
    v4 = v + h * a3
    a4 = aba(model, data, integ(q, h * v3), v4, tau)
    sixth = h / 6.0
    return integ(q, sixth * (v + 2.0 * (v2 + v3) + v4)), v + sixth * (a1 + 2.0 * (a2 + a3) + a4)


def simulate(robot, controller: Controller, reference: Reference, plant: PlantOptions,
             q0: np.ndarray | None = None, progress: Callable[[int, int], None] | None = None
             ) -> SimulationResult:
    """Run the closed loop over the whole reference (one control step per reference sample).

    The reference and the measurements are in joint coordinates (nv, see `Robot.coordinates`);
    q0 (joint coordinates) defaults to the reference's first sample, at rest.
    """
    ts, T, nv = reference.ts, reference.n_samples, robot.nv
    if plant.substeps < 1:
        raise ConfigError("plant.substeps", f"must be >= 1, got {plant.substeps}")
    rng = np.random.default_rng(plant.seed)
    # theta: the joint coordinates a multi-turn encoder would read; q: Pinocchio's configuration
    theta = np.array(reference.q[0] if q0 is None else q0, dtype=float)
    q = robot.configuration(theta)
    v = np.zeros(nv)
    limit = np.asarray(plant.tau_limit, float)
    pending = [np.zeros(nv)] * plant.actuation_delay  # commands still in the actuator
    h = ts / plant.substeps
    L = controller.preview_samples
    out_q, out_v = np.empty((T, nv)), np.empty((T, nv))
    out_tau, out_cmd, times = np.empty((T, nv)), np.empty((T, nv)), np.empty(T)
    controller.reset()
    wall0 = time.perf_counter()
    for i in range(T):
        meas = theta + rng.normal(0.0, plant.meas_noise_std, nv) if plant.meas_noise_std else theta
        if not np.all(np.isfinite(meas)):
            raise SimulationError(f"non-finite measurement at t = {i * ts:.4f} s; the run was "
                                  "stopped")
        q_d, v_d, a_d = reference.sample(i)
        preview = Preview(i, i * ts, reference.window(i, L), v_d, a_d)
        t0 = time.perf_counter()
        tau_cmd = controller.step(meas, preview)
        times[i] = time.perf_counter() - t0
        if not np.all(np.isfinite(tau_cmd)):
            raise SimulationError(f"{controller.name}: non-finite torque at t = {i * ts:.4f} s; "
                                  "the run was stopped")
        tau = np.clip(tau_cmd, -limit, limit)
        if pending:
            pending.append(tau)
            tau = pending.pop(0)
        out_q[i], out_v[i], out_tau[i], out_cmd[i] = theta, v, tau, tau_cmd
        q_start = q
        for _ in range(plant.substeps):
            q, v = rk4_step(robot, q, v, tau, h, plant.viscous_friction, plant.coulomb_friction)
        theta = q if robot.is_euclidean else theta + robot.difference(q_start, q)
        if progress is not None:
            progress(i + 1, T)
    wall = time.perf_counter() - wall0
    return SimulationResult(controller.name, ts, reference.times, out_q, out_v, reference.q,
                            out_tau, out_cmd, times, wall)


def stderr_progress(label: str) -> Callable[[int, int], None]:
    """A progress callback for stderr: a bar redrawn every 5 % on a terminal, a line every 25 %
    otherwise (so logs stay readable)."""
    tty = sys.stderr.isatty()
    every = 5 if tty else 25
    state = {"last": -1}

    def report(i: int, total: int) -> None:
        pct = (100 * i) // total
        if pct // every == state["last"]:
            return
        state["last"] = pct // every
        bar = "#" * (pct // 5) + "." * (20 - pct // 5)
        end = "\n" if (i == total or not tty) else "\r"
        print(f"{label:>16s} [{bar}] {pct:3d}%", end=end, file=sys.stderr, flush=True)

    return report
