"""The bench's row for many runs at once (issue 22, target 4): does stepping the plants of K
uncertainty corners together pay?

A design trial simulates one design under several corners (analysis/tune.py: the nominal plant
and the heaviest corner; benchmarks/robust_validation.py: every corner). Each corner is its own
plant model (`Robot.with_model_error`: every link's mass and inertia x mass_scale, a payload on
the last link), and the K closed loops can run in lock step (`loop.together.simulate_together`)
with the plants advanced by one call per control sample:

* MuJoCo: `RolloutBatch` here, one `mujoco.rollout.Rollout` call (nstep = the plant's substeps,
  the torque held in qfrc_applied) on the calling thread or on a pool of 2 (the GIL released);
* rk4: `npgmv_robotics.plants.rk4_batch.RK4Batch`, the corners' states as rows of one array, K
  `pinocchio.aba` calls per RK4 stage (aba takes one model) and the rest of the substep in one
  NumPy expression over the K rows.

`measure_batch` times, side by side in one run (medians over alternating repetitions, µs per
control sample for all K corners, in wall time and in CPU time: `time.process_time`, every thread
of the process, the work, which the other sessions' load on a shared machine does not inflate):

* plants only, each corner's recorded torques replayed: K `apply` calls one after another, and
  the batch;
* the whole closed loop of K NPGMV N = 10 controllers and K plants: K `simulate` runs one after
  another (what a trial does), the K loops in lock step with K `apply` calls (what lock step alone
  changes), and in lock step with the batch.

Every way's runs are checked equal to the `simulate` runs (states and torques, to
BATCH_TOLERANCE; both batches are equal bit for bit without constraints). A batch pays when its
whole loop is PAYS_RATIO faster than K `simulate` runs in wall time AND in CPU time: a second
thread that is faster only by taking the core a second trial would use (a tuning search runs a
trial per core, target 3) does not count.

What was measured (benchmarks/batched_plants.py, Panda and the two-link arm, K = 2, 4, 8, two runs
on 2 cores at load 2.2-5.4; the smaller of the wall and CPU ratios): MuJoCo does not pay, 0.93x
to 1.20x on one thread and 0.7x to 1.1x on two: the rollout saves only `apply`'s Python around
mj_step; the C work of the steps, the K controllers' steps and the loops' own work stay. RK4Batch
pays from about K = 4: 1.1x-1.2x at K = 2, 1.2x-1.4x at K = 4, 1.4x-1.8x at K = 8, since the rk4
plant's apply is mostly Python around its aba calls (Panda: 8 aba calls, 23 of its 57 µs).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from npgmv_robotics.errors import BadArgument, one_line, show
from npgmv_robotics.loop.blas import one_blas_thread
from npgmv_robotics.loop.reference import Reference
from npgmv_robotics.loop.simulate import LoopOptions, simulate
from npgmv_robotics.loop.together import simulate_together
from npgmv_robotics.plants.base import PlantStopped, checked_vector

__all__ = [
    "BATCH_ENGINES",
    "BATCH_ROBOT",
    "BATCH_TOLERANCE",
    "PAYS_RATIO",
    "RolloutBatch",
    "batch_row",
    "batch_text",
    "corner_errors",
    "corner_setup",
    "measure_batch",
    "measurement_text",
]

#: the bench arm (scenario, overrides), as app/bench.py's BENCH_ROBOTS["panda"]
BATCH_ROBOT: tuple[str, str, tuple[str, ...]] = ("panda", "arm", ("robot.model=panda",))
BATCH_HORIZON = 10
PAYS_RATIO = 1.3  # the whole-loop speed-up that would make the batch worth its code
BATCH_TOLERANCE = 1e-12  # the largest difference allowed from the simulate runs (rad, rad/s, N·m)
THREADS = (0, 2)  # rollout on the calling thread, and on a pool of 2
BATCH_ENGINES = ("mujoco", "rk4")
# (corners, samples, repeats): quick, full
QUICK = (8, 80, 3)
FULL = (8, 600, 5)


def corner_errors(robot: Any, k: int) -> list[dict[str, float]]:
    """K model errors for `Robot.with_model_error`: mass_scale evenly over [0.8, 1.25] and a
    payload of 2 %..10 % of the arm's moving mass (every corner has one: MuJoCo's rollout steps
    models of one size signature, and a payload is one more body)."""
    model = robot.model
    moving = float(sum(model.inertias[i].mass for i in range(1, model.njoints)))
    scales = np.linspace(0.8, 1.25, k)
    payloads = np.linspace(0.02, 0.10, k) * moving
    return [{"mass_scale": float(s), "payload_kg": float(p)} for s, p in zip(scales, payloads)]


def corner_setup(
    spec: str, overrides: Sequence[str], k: int, samples: int, engine: str = "mujoco"
) -> tuple[Any, Any, list[Any], Callable[[], Any]]:
    """(setup, reference cut at `samples`, K corner plants on `engine`, a maker of NPGMV
    N = BATCH_HORIZON controllers) for the scenario `spec` with `overrides`."""
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup, build_controller, build_plant

    config = load_config(spec, [*overrides, f"plant.engine={engine}"])
    setup = Setup.from_config(config)
    ref = setup.reference
    if isinstance(ref, Reference) and ref.n_samples > samples:
        ref = Reference(ts=ref.ts, q=ref.q[:samples], v=ref.v[:samples], a=ref.a[:samples])
    robot = setup.robot
    plants = [
        build_plant(
            config, robot.with_model_error(mass_scale=e["mass_scale"], payload_kg=e["payload_kg"])
        )
        for e in corner_errors(robot, k)
    ]
    return setup, ref, plants, lambda: build_controller(config, robot, "npgmv", BATCH_HORIZON)


# ------------------------------------------------------------------ the batch


class RolloutBatch:
    """K `MuJoCoPlant`s (one size signature, the same substeps) advanced together: `plants[k]`
    is corner k's plant view (`reset`, `measure`, `state`; `apply` records the torque) and
    `step()` takes one control sample of `duration` s for all of them in one MuJoCo rollout call
    (mj_setState of each corner's FULLPHYSICS state, its substeps of mj_step under qfrc_applied,
    as `MuJoCoPlant.apply`), on the calling thread (threads = 0) or a pool of `threads`.

    Without constraints every corner's states equal its plant's own `apply` bit for bit; with
    Coulomb friction (MuJoCo's frictionloss rows) they differ at the solver's tolerance: the
    rollout starts each sample's solver cold (qacc_warmstart is not in the state it returns).
    MuJoCo's rollout clears the warning counters, so its warnings are collected around the call
    and raise `PlantStopped`, as does a non-finite state."""

    _SIGNATURE = ("nq", "nv", "nu", "na", "nbody", "neq", "nmocap", "nsensordata", "nuserdata")

    def __init__(self, plants: Sequence[Any], duration: float, threads: int = 0) -> None:
        import mujoco
        from mujoco import rollout

        from npgmv_robotics.plants.mujoco import MuJoCoPlant

        plants = list(plants)
        if not plants or not all(isinstance(p, MuJoCoPlant) for p in plants):
            raise BadArgument("plants", f"must be one or more MuJoCoPlants, got {show(plants)}")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
            raise BadArgument("threads", f"must be an integer >= 0, got {show(threads)}")
        first = plants[0].mj_model
        for k, p in enumerate(plants[1:], 1):
            differ = [
                f"{a} ({getattr(p.mj_model, a)} vs {getattr(first, a)})"
                for a in self._SIGNATURE
                if getattr(p.mj_model, a) != getattr(first, a)
            ]
            if differ:
                raise BadArgument(
                    "plants",
                    f"corner {k}'s MuJoCo model differs from corner 0's in {', '.join(differ)}: "
                    "MuJoCo's rollout steps models of one size signature (a payload is one "
                    "more body)",
                )
        substeps = {p.substeps_for(duration) for p in plants}
        if len(substeps) != 1:
            raise BadArgument("plants", f"take different substeps per sample ({sorted(substeps)})")
        for p in plants:  # the time step (and friction's solref) for this duration, as apply
            p._set_duration(duration)
        self._mujoco = mujoco
        self.duration, self.substeps, self.threads = float(duration), substeps.pop(), threads
        K, full = len(plants), mujoco.mjtState.mjSTATE_FULLPHYSICS.value
        nstate = mujoco.mj_stateSize(first, full)
        self._control_spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED.value
        self._q0 = mujoco.mj_stateSize(first, mujoco.mjtState.mjSTATE_TIME.value)
        self._v0 = self._q0 + first.nq
        self._template = np.empty(nstate)
        mujoco.mj_getState(first, mujoco.MjData(first), self._template, full)
        self.state0 = np.tile(self._template, (K, 1))  # each corner's state now
        self._out = np.empty((K, self.substeps, nstate))
        self._control = np.zeros((K, self.substeps, first.nv))
        self._models = [p.mj_model for p in plants]
        self._datas = [mujoco.MjData(first) for _ in range(max(threads, 1))]
        self._chunk = max(1, math.ceil(K / max(threads, 1)))
        self._rollout = rollout.Rollout(nthread=threads)
        self.plants = [_CornerView(self, k, p) for k, p in enumerate(plants)]

    def step(self) -> None:
        """Advance every corner one control sample under the torque its view was given."""
        mujoco = self._mujoco
        heard: list[str] = []
        previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(heard.append)
        try:
            self._rollout.rollout_.rollout(
                self._models,
                self._datas,
                self.substeps,
                self._control_spec,
                self.state0,
                None,
                self._control,
                self._out,
                None,
                self._chunk,
            )
        finally:
            mujoco.set_mju_user_warning(previous)
        last = self._out[:, -1]
        self.state0[:] = last
        if heard or not math.isfinite(float(last.sum())):
            bad = [k for k in range(len(self.plants)) if not np.all(np.isfinite(last[k]))]
            raise PlantStopped(
                f"mujoco plant (batched): unstable in corner(s) {bad or 'unknown'}: "
                + ("; ".join(one_line(h) for h in dict.fromkeys(heard)) or "non-finite state")
            )

    def close(self) -> None:
        """Stop the rollout's thread pool."""
        if self._rollout.rollout_ is not None:
            self._rollout.close()


class _CornerView:
    """Corner k of a `RolloutBatch` through the Plant methods; `apply` records the torque."""

    name = "mujoco"

    def __init__(self, batch: RolloutBatch, k: int, plant: Any) -> None:
        self.batch, self.nv = batch, plant.nv
        self._row = batch.state0[k]
        self._q = batch._q0 + plant.qpos_address
        self._v = batch._v0 + plant.dof_address
        self._tau = batch._control[k]
        nv = plant.nv
        self._dof = (
            slice(0, nv) if np.array_equal(plant.dof_address, np.arange(nv)) else plant.dof_address
        )

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        self._row[:] = self.batch._template
        self._row[self._q] = checked_vector("q0", q0, self.nv)
        self._row[self._v] = checked_vector("v0", v0, self.nv)

    def measure(self) -> np.ndarray:
        return self._row[self._q]

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._row[self._q], self._row[self._v]

    def apply(self, tau: np.ndarray, duration: float) -> None:
        if duration != self.batch.duration:
            raise BadArgument("duration", f"must be the batch's {self.batch.duration:g} s")
        self._tau[:, self._dof] = tau


class _Separate:
    """The plants themselves as a batch whose `step` does nothing (each `apply` steps)."""

    def __init__(self, plants: Sequence[Any]) -> None:
        self.plants = list(plants)

    def step(self) -> None:
        pass


# ------------------------------------------------------------------ the ways, and the row


def _plant_ways(plants, runs, ts: float, batches: dict[str, Any]):
    """The plants-only ways: each replays every corner's recorded torques from its start and
    returns the final states."""
    K, T = len(plants), len(runs[0].t)
    taus = np.stack([r.tau for r in runs])  # (K, T, nv)
    q0 = [r.q[0] for r in runs]
    zeros = np.zeros(plants[0].nv)

    def replay(views, step):
        def run():
            for view, q in zip(views, q0):
                view.reset(q, zeros)
            applies = [view.apply for view in views]
            for i in range(T):
                for k in range(K):
                    applies[k](taus[k, i], ts)
                if step is not None:
                    step()
            return [view.state() for view in views]

        return run

    ways = {"apply": replay(plants, None)}
    for label, batch in batches.items():
        ways[label] = replay(batch.plants, batch.step)
    return ways


def _loop_ways(plants, batches: dict[str, Any], controllers, ref, options: LoopOptions):
    """The whole-loop ways: K `simulate` runs, and the K loops in lock step
    (`simulate_together`; each run resets its corner's controller: `ClosedLoop` does)."""

    def separate():
        return [simulate(p, c, ref, options) for p, c in zip(plants, controllers)]

    def together(batch):
        return lambda: simulate_together(batch, controllers, ref, options)

    ways = {"simulate": separate, "lockstep_apply": together(_Separate(plants))}
    for label, batch in batches.items():
        ways[f"lockstep_{label}"] = together(batch)
    return ways


def _largest(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> float:
    return max(float(np.abs(np.asarray(x) - np.asarray(y)).max()) for x, y in zip(a, b))


def measure_batch(
    name: str,
    spec: str,
    overrides: Sequence[str],
    k: int,
    samples: int,
    repeats: int,
    engine: str = "mujoco",
) -> dict:
    """Every way for K corners of `spec`: wall and CPU (process) µs per control sample for all
    K corners (medians over `repeats` alternating repetitions), their ratios to K `apply` calls
    (plants) and to K `simulate` runs (the loop), the largest difference of any way's runs from
    `simulate`'s, and the verdict: the best lock-step batched way's smaller ratio of the two
    (wall, CPU) against PAYS_RATIO. engine "mujoco": `RolloutBatch` on THREADS; "rk4":
    `RK4Batch`."""
    from npgmv_robotics.plants.rk4_batch import RK4Batch

    setup, ref, plants, make = corner_setup(spec, overrides, k, samples, engine)
    ts, T = ref.ts, ref.n_samples
    load_before = os.getloadavg()[0]
    controllers = [make() for _ in plants]  # built once: their design is not what is timed
    batches: dict[str, Any] = (
        {"batched": RK4Batch(plants, ts)}
        if engine == "rk4"
        else {f"rollout{max(n, 1)}": RolloutBatch(plants, ts, threads=n) for n in THREADS}
    )
    # one BLAS thread throughout: idle OpenBLAS threads would spin on the CPU time measured
    with one_blas_thread():
        try:
            runs, finals = [], []
            for p, c in zip(plants, controllers):  # the truth: each corner's own run, and its
                runs.append(simulate(p, c, ref, setup.loop))  # state after the last apply
                finals.append(p.state())
            plant_ways = _plant_ways(plants, runs, ts, batches)
            loop_ways = _loop_ways(plants, batches, controllers, ref, setup.loop)
            diff = 0.0
            for way in plant_ways.values():
                diff = max(diff, max(_largest(s, f) for s, f in zip(way(), finals)))
            for way in loop_ways.values():
                for r, s in zip(way(), runs):
                    diff = max(diff, _largest((r.q, r.v, r.tau), (s.q, s.v, s.tau)))
            labels = [*plant_ways, *loop_ways]
            walls: dict[str, list[float]] = {label: [] for label in labels}
            cpus: dict[str, list[float]] = {label: [] for label in labels}
            for _ in range(repeats):  # the ways alternate: the load swings on them all alike
                for label, way in [*plant_ways.items(), *loop_ways.items()]:
                    w0, c0 = time.perf_counter(), time.process_time()
                    way()
                    walls[label].append(time.perf_counter() - w0)
                    cpus[label].append(time.process_time() - c0)
        finally:
            for batch in batches.values():
                getattr(batch, "close", lambda: None)()
    row: dict[str, Any] = {
        "robot": name,
        "corners": k,
        "samples": T,
        "repeats": repeats,
        "engine": engine,
        "substeps": plants[0].substeps_for(ts),
    }
    for group, ways, base in (("plants", plant_ways, "apply"), ("loop", loop_ways, "simulate")):
        for kind, times in (("us", walls), ("cpu_us", cpus)):
            us = {label: float(np.median(times[label])) / T * 1e6 for label in ways}
            row[f"{group}_{kind}"] = us
            ratio = {label: us[base] / max(value, 1e-300) for label, value in us.items()}
            row[f"{group}_{kind.replace('us', 'ratio')}"] = ratio
    # what pays: a way faster in wall time AND in CPU time (the work done: a second thread that
    # is faster only by taking a core a second trial would have used does not count)
    both = {
        label: min(row["loop_ratio"][label], row["loop_cpu_ratio"][label])
        for label in loop_ways
        if label in (f"lockstep_{b}" for b in batches)
    }
    best = max(both, key=both.__getitem__)
    row.update(
        largest_difference=diff,
        equal=diff <= BATCH_TOLERANCE,
        best_way=best,
        best_loop_ratio=both[best],
        pays=bool(diff <= BATCH_TOLERANCE and both[best] >= PAYS_RATIO),
        load=[load_before, os.getloadavg()[0]],
        cores=os.cpu_count(),
        error=None,
    )
    return row


def batch_row(quick: bool) -> dict:
    """The bench's row for target 4: on BATCH_ROBOT with QUICK or FULL's corners, samples and
    repeats, `measure_batch` of each engine in BATCH_ENGINES ("measurements", in that order; one
    that fails carries its error), and the engines whose batch pays ("paying")."""
    from npgmv_robotics.errors import ConfigError, RunStopped

    name, spec, overrides = BATCH_ROBOT
    k, samples, repeats = QUICK if quick else FULL
    measurements = []
    for engine in BATCH_ENGINES:
        try:
            measurements.append(measure_batch(name, spec, overrides, k, samples, repeats, engine))
        except (ConfigError, RunStopped, ImportError) as exc:
            measurements.append(
                {"robot": name, "corners": k, "engine": engine, "error": one_line(exc)}
            )
    return {
        "robot": name,
        "corners": k,
        "quick": quick,
        "measurements": measurements,
        "paying": [m["engine"] for m in measurements if m.get("pays")],
    }


_LABELS = {
    "apply": "K apply",
    "rollout1": "rollout, 1 thread",
    "rollout2": "rollout, 2 threads",
    "simulate": "K simulate",
    "lockstep_apply": "lock step + K apply",
    "lockstep_rollout1": "lock step + rollout, 1 thread",
    "lockstep_rollout2": "lock step + rollout, 2 threads",
    "batched": "batched state (RK4Batch)",
    "lockstep_batched": "lock step + batched state",
}


def batch_targets(row: dict | None) -> list[dict]:
    """Target 4 as a bench target: the rk4 plant's K corners in batched state (RK4Batch, the
    way that pays) take at most 1 / PAYS_RATIO of K separate simulate runs, whole loop; the
    MuJoCo plant's rollout, measured beside it and not used (it does not pay), in the basis."""
    if not row:
        return []
    done = {m["engine"]: m for m in row["measurements"] if not m.get("error")}
    rk4 = done.get("rk4")
    if rk4 is None:
        return []
    mujoco = done.get("mujoco")
    other = (
        f"; MuJoCo's rollout {mujoco['best_loop_ratio']:.2f}x: "
        f"{'pays' if mujoco['pays'] else 'does not pay, not used'}"
        if mujoco
        else ""
    )
    value = 1.0 / rk4["best_loop_ratio"]
    return [
        {
            "target": f"{row['robot']}: {row['corners']} corners of the rk4 plant in batched "
            "state, whole loop / as many simulate runs",
            "value": value,
            "limit": 1.0 / PAYS_RATIO,
            "unit": "",
            "met": value <= 1.0 / PAYS_RATIO,
            "basis": f"{rk4['samples']} samples, median of {rk4['repeats']}, wall and CPU" + other,
        }
    ]


def batch_text(row: dict) -> str:
    """`batch_row`'s row as text: each engine's measurement (`measurement_text`)."""
    return "\n".join(measurement_text(m) for m in row["measurements"])


def measurement_text(row: dict) -> str:
    """One engine's measurement as text: per-sample µs and ratios of each way, the check, the
    verdict."""
    head = (
        f"many runs at once (target 4): {row['robot']}, {row['engine']} plant, "
        f"K = {row['corners']} corners"
    )
    if row.get("error"):
        return f"{head}: not measured: {row['error']}"
    lines = [
        f"{head}, {row['samples']} samples, NPGMV N={BATCH_HORIZON}, "
        f"{row['substeps']} substeps; µs per control sample for all K corners, median of "
        f"{row['repeats']}; load {row['load'][0]:.1f} -> {row['load'][1]:.1f} on "
        f"{row['cores']} cores"
    ]
    lines.append(
        f"  {'':6s} {'way':32s} {'wall µs':>9s} {'ratio':>6s} {'CPU µs':>9s} {'ratio':>6s}"
    )
    for group in ("plants", "loop"):
        for label, value in row[f"{group}_us"].items():
            lines.append(
                f"  {group:6s} {_LABELS.get(label, label):32s} {value:9.1f} "
                f"{row[f'{group}_ratio'][label]:5.2f}x {row[f'{group}_cpu_us'][label]:9.1f} "
                f"{row[f'{group}_cpu_ratio'][label]:5.2f}x"
            )
    same = "equal" if row["equal"] else "NOT equal"
    lines.append(
        f"  every way's runs {same} to the simulate runs (largest difference "
        f"{row['largest_difference']:.1e}, tolerance {BATCH_TOLERANCE:.0e})"
    )
    verdict = "pays" if row["pays"] else "does not pay"
    lines.append(
        f"  best whole loop ({_LABELS[row['best_way']]}) {row['best_loop_ratio']:.2f}x in "
        f"both wall and CPU time vs {PAYS_RATIO:g}x wanted: stepping the corners together "
        f"{verdict}"
    )
    return "\n".join(lines)
