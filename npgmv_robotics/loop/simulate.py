"""The closed loop: sample the plant, ask the controller for tau, pass it through the actuators
(saturation, then the actuation delay), hold it for Ts on the plant.

The loop knows neither which controller it runs (only `reset()`, `step()` and
`preview_samples`, see interfaces.py) nor which plant it drives (only the four methods of
`Plant`, beside `Controller` in interfaces.py), and imports no Pinocchio. Saturation, actuation delay and
measurement noise are the loop's, so every plant, simulated or real, gets them the same way.
"""

from __future__ import annotations

import collections
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from npgmv_robotics.errors import BadArgument, RunStopped, show
from npgmv_robotics.loop.interfaces import Controller, Plant, ReferenceLike, make_preview

_F64 = np.dtype(np.float64)
#: the longest actuation delay the loop holds (samples), as a design's (law.linear.MAX_DELAY)
MAX_ACTUATION_DELAY = 1000


class SimulationError(RunStopped):
    """The closed loop produced something unusable (a non-finite measurement or torque)."""


@dataclass(frozen=True)
class LoopOptions:
    """What the loop puts between the controller and the plant.

    tau_limit: (nv,) or scalar symmetric torque saturation (N·m or N; inf: none);
    actuation_delay: samples between a command and its effect on the plant (0: the command acts
    over the sample it was computed in; at most MAX_ACTUATION_DELAY); meas_noise_std: white
    noise added to the measured joint coordinates (rad or m); seed: of that noise.
    """

    tau_limit: np.ndarray | float = np.inf
    actuation_delay: int = 0
    meas_noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Each field checked once, here (one BadArgument naming it): tau_limit > 0 or inf
        (a scalar or a 1-D array, kept as a read-only float copy), actuation_delay an integer
        >= 0, meas_noise_std finite and >= 0, seed an integer >= 0."""
        limit = _real_array("tau_limit", self.tau_limit)
        if limit.ndim > 1 or limit.size == 0:
            raise BadArgument(
                "tau_limit", f"must be a scalar or one value per joint, got shape {limit.shape}"
            )
        if not np.all(limit > 0):  # NaN fails it too
            raise BadArgument(
                "tau_limit", f"must be > 0 (inf: no saturation), got {_shown(self.tau_limit)}"
            )
        if limit.ndim == 0:
            object.__setattr__(self, "tau_limit", float(limit))
        else:
            limit = limit.copy()
            limit.flags.writeable = False
            object.__setattr__(self, "tau_limit", limit)
        delay = _count("actuation_delay", self.actuation_delay)
        if delay > MAX_ACTUATION_DELAY:
            raise BadArgument(
                "actuation_delay",
                f"must be at most {MAX_ACTUATION_DELAY} samples, got {delay}",
            )
        object.__setattr__(self, "actuation_delay", delay)
        object.__setattr__(self, "seed", _count("seed", self.seed))
        noise = self.meas_noise_std
        if isinstance(noise, bool) or not isinstance(noise, (int, float, np.integer, np.floating)):
            raise BadArgument("meas_noise_std", f"must be a number >= 0, got {_shown(noise)}")
        if not (math.isfinite(noise) and noise >= 0):
            raise BadArgument("meas_noise_std", f"must be finite and >= 0, got {_shown(noise)}")
        object.__setattr__(self, "meas_noise_std", float(noise))


def _shown(value: object) -> str:
    return show(value, 80)


def _real_array(name: str, value: object) -> np.ndarray:
    """`value` as a float array when it is real numbers (not bool, complex, strings, objects);
    one BadArgument naming `name` otherwise."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = np.asarray(None, dtype=object)
    if raw.dtype.kind not in "iuf":
        raise BadArgument(name, f"must be real numbers, got {_shown(value)}")
    return np.asarray(raw, dtype=float)


def _count(name: str, value: object) -> int:
    """`value` as an integer >= 0 (bool refused); one BadArgument naming `name` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise BadArgument(name, f"must be an integer >= 0, got {_shown(value)}")
    return int(value)


@dataclass(frozen=True)
class SimulationResult:
    """Sampled closed-loop signals, row i at t = i Ts: q (joint coordinates, `Robot.coordinates`:
    the joint angles, also for continuous joints), v (true), q_ref, tau (applied after
    saturation and delay), tau_cmd (what the controller asked), step_time_s per control step,
    plant_time_s per plant sample (`plant.apply`; None where the loop did not time it),
    sample_time_s per whole sample of the loop (from the end of the previous sample's
    `plant.apply` to the end of this one's: the step, the apply and the loop's own work; None
    where the loop did not time it), horizon the NPGMV controller's prediction horizon N (its
    `horizon`, when the controller is named "npgmv"; None for the others and when not known),
    which `metrics` reports when not told another; q_hat, v_hat the controller's estimate of
    the joint coordinates and velocities after each step (its `estimate()`, for controllers that
    offer one: NPGMV's Kalman filter x^(t|t), the baselines' measurement and backward
    difference; None for the others)."""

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
    plant_time_s: np.ndarray | None = None
    sample_time_s: np.ndarray | None = None
    horizon: int | None = None
    q_hat: np.ndarray | None = None
    v_hat: np.ndarray | None = None


class ClosedLoop:
    """The body of `simulate`'s loop, one sample at a time: `command(i)` does everything up to
    `plant.apply` (measure, noise, the checks, the Preview, the timed controller step, saturation,
    delay, recording) and returns the torque to apply; `result(n, wall_s)` the first n samples.

    `simulate` is this loop run back to back; `npgmv_robotics.loop.realtime.run_realtime` runs
    it at a fixed rate. What can be decided once is decided here (the saturation's bounds,
    whether there is a delay line, the bound methods called every sample), and the arrays the
    run is recorded in are allocated here: a sample allocates only what the controller, the
    plant and the noise return, and the saturated torque handed to the plant."""

    def __init__(
        self,
        plant: Plant,
        controller: Controller,
        reference: ReferenceLike,
        options: LoopOptions,
        q0: np.ndarray | None,
    ) -> None:
        ts, T = reference.ts, reference.n_samples
        nv = reference.q.shape[1]
        if not isinstance(options, LoopOptions):
            raise BadArgument("options", f"must be a LoopOptions, got {_shown(options)}")
        delay = options.actuation_delay
        self.plant, self.controller, self.reference = plant, controller, reference
        self.ts, self.nv = ts, nv
        self.rng = np.random.default_rng(options.seed)
        plant.reset(np.array(reference.q[0] if q0 is None else q0, dtype=float), np.zeros(nv))
        limit = np.asarray(options.tau_limit, float)
        if limit.shape not in ((), (nv,)):
            raise BadArgument(
                "tau_limit", f"has {limit.size} values, the reference has {nv} joint coordinates"
            )
        self.limit = np.broadcast_to(limit, (nv,))
        # the commands still in the actuator, oldest first (a fixed-length FIFO)
        self.pending = collections.deque([np.zeros(nv)] * delay, maxlen=delay + 1)
        self.noise = options.meas_noise_std
        self.L = controller.preview_samples
        self.q, self.v = np.empty((T, nv)), np.empty((T, nv))
        self.tau, self.cmd, self.times = np.empty((T, nv)), np.empty((T, nv)), np.empty(T)
        self.plant_times: np.ndarray | None = None  # filled by simulate
        self.sample_times: np.ndarray | None = None  # filled by simulate
        self.step_start = self.step_end = 0.0  # perf_counter around the last controller step
        # the controller's estimate [q^, v^] after each step, when it offers `estimate()`
        estimate = getattr(controller, "estimate", None)
        self.estimate: Callable[[], np.ndarray] | None = estimate if callable(estimate) else None
        self.est = None if self.estimate is None else np.empty((T, 2 * nv))
        controller.reset()
        # command(i): everything up to plant.apply at sample i, returning the torque to apply
        self.command: Callable[[int], np.ndarray] = self._sampler()

    def _sampler(self) -> Callable[[int], np.ndarray]:
        """`command`, with everything it reads every sample bound once as a local."""
        from scipy.linalg.blas import ddot

        nv, noise, ts, L = self.nv, self.noise, self.ts, self.L
        # Finite or not, in one BLAS call: ddot(x, 0) is 0 for finite x and NaN when x holds a NaN
        # or an infinity (0 inf is NaN). A sum could overflow on finite values, and NumPy's dot
        # warns on 0 inf; BLAS's does not. For float64 vectors of nv values (the recorded rows
        # always; the measurement when it is one); np.isfinite otherwise, and to say where.
        zeros, isfinite, ndarray, f64, shape = np.zeros(nv), np.isfinite, np.ndarray, _F64, (nv,)
        measure, state, step = self.plant.measure, self.plant.state, self.controller.step
        normal, sample, window = self.rng.normal, self.reference.sample, self.reference.window
        times, q_rec, v_rec, tau_rec, cmd_rec = self.times, self.q, self.v, self.tau, self.cmd
        # saturation as maximum then minimum: np.clip's arithmetic (the bounds are never 0)
        # without its Python wrapper, and the negated limit computed once
        upper = np.array(self.limit, dtype=float)
        lower = -upper
        delayed, pending = len(self.pending) > 0, self.pending
        maximum, minimum, clock = np.maximum, np.minimum, time.perf_counter
        estimate = self.estimate
        est_rec = np.empty((0, 2 * nv)) if self.est is None else self.est

        def command(i: int) -> np.ndarray:
            theta = measure()
            if i == 0 and np.shape(theta) != (nv,):
                raise BadArgument(
                    "plant",
                    f"measure() returned shape {np.shape(theta)}, the "
                    f"reference has {nv} joint coordinates",
                )
            meas = theta + normal(0.0, noise, nv) if noise else theta
            if not (
                meas.__class__ is ndarray
                and meas.dtype is f64
                and meas.shape == shape
                and ddot(meas, zeros) == 0.0
            ) and not np.all(isfinite(meas)):
                raise SimulationError(
                    f"non-finite measurement at t = {i * ts:.4f} s; the run was stopped"
                )
            _, v_d, a_d = sample(i)
            preview = make_preview(i, i * ts, window(i, L), v_d, a_d)
            t0 = clock()
            tau_cmd = step(meas, preview)
            t1 = clock()
            times[i] = t1 - t0
            self.step_start, self.step_end = t0, t1
            cmd_rec[i] = tau_cmd
            cmd = cmd_rec[i]
            if estimate is not None:
                believed = estimate()
                if i == 0:
                    self._check_estimate(believed)
                est_rec[i] = believed
            if ddot(cmd, zeros) != 0.0 and not np.all(isfinite(tau_cmd)):
                raise SimulationError(
                    f"{self.controller.name}: non-finite torque at t = {i * ts:.4f} s; "
                    "the run was stopped"
                )
            tau = maximum(cmd, lower)
            minimum(tau, upper, out=tau)
            if delayed:
                pending.append(tau)
                tau = pending.popleft()
            q, v = state()
            q_rec[i], v_rec[i], tau_rec[i] = q, v, tau
            if ddot(q_rec[i], zeros) + ddot(v_rec[i], zeros) != 0.0:
                self._stop_on_state(i)
            return tau

        return command

    def _check_estimate(self, value: np.ndarray) -> None:
        """The controller's first estimate must be 2 nv numbers ([q^, v^]): one BadArgument
        naming the controller otherwise (a NumPy broadcast error would say neither)."""
        if np.shape(value) != (2 * self.nv,):
            raise BadArgument(
                "controller",
                f"{self.controller.name}: estimate() returned shape {np.shape(value)}, "
                f"expected ({2 * self.nv},): the joint coordinates and velocities",
            )

    def _stop_on_state(self, i: int) -> None:
        """The SimulationError of a non-finite recorded state at sample i, naming which part."""
        what = "joint coordinates" if not np.all(np.isfinite(self.q[i])) else "velocities"
        raise SimulationError(
            f"the plant's state (its {what}) is non-finite at t = {i * self.ts:.4f} s; "
            "the run was stopped"
        )

    def result(self, n: int, wall_s: float) -> SimulationResult:
        r = self.reference
        if n == r.n_samples:  # the arrays themselves, as simulate returns them
            return SimulationResult(
                self.controller.name,
                self.ts,
                r.times,
                self.q,
                self.v,
                r.q,
                self.tau,
                self.cmd,
                self.times,
                wall_s,
                self.plant_times,
                self.sample_times,
                self._horizon(),
                *self._estimates(n),
            )
        return SimulationResult(
            self.controller.name,
            self.ts,
            r.times[:n],
            self.q[:n],
            self.v[:n],
            r.q[:n],
            self.tau[:n],
            self.cmd[:n],
            self.times[:n],
            wall_s,
            None if self.plant_times is None else self.plant_times[:n],
            None if self.sample_times is None else self.sample_times[:n],
            self._horizon(),
            *self._estimates(n),
        )

    def _estimates(self, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(q_hat, v_hat) of the first n samples, or (None, None) without an estimate."""
        if self.est is None:
            return None, None
        return self.est[:n, : self.nv], self.est[:n, self.nv :]

    def _horizon(self) -> int | None:
        """The NPGMV controller's horizon N, else None (`SimulationResult.horizon`)."""
        horizon = getattr(self.controller, "horizon", None)
        if self.controller.name != "npgmv" or isinstance(horizon, bool):
            return None
        return int(horizon) if isinstance(horizon, (int, np.integer)) else None


def simulate(
    plant: Plant,
    controller: Controller,
    reference: ReferenceLike,
    options: LoopOptions = LoopOptions(),
    q0: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Run the closed loop over the whole reference (one control step per reference sample)
    against `plant` (anything with the `Plant` methods).

    The reference and the measurements are in joint coordinates (nv); the plant starts at q0
    (default: the reference's first sample), at rest. BLAS is held to one thread for the run:
    the step's small matrices gain nothing from threads, and on a loaded machine a second
    OpenBLAS thread made a 24-joint step ten times slower.
    """
    from npgmv_robotics.loop.blas import one_blas_thread

    loop = ClosedLoop(plant, controller, reference, options, q0)
    ts, T = reference.ts, reference.n_samples
    loop.plant_times = plant_times = np.empty(T)
    loop.sample_times = sample_times = np.empty(T)
    command, apply, clock = loop.command, plant.apply, time.perf_counter
    with one_blas_thread():
        wall0 = end = clock()
        for i in range(T):
            start = end
            tau = command(i)
            t0 = clock()
            apply(tau, ts)
            end = clock()
            plant_times[i] = end - t0
            sample_times[i] = end - start
            if progress is not None:
                progress(i + 1, T)
        wall = clock() - wall0
    return loop.result(T, wall)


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
