"""The benchmark: NPGMV against PD, computed torque and a crocoddyl NMPC, side by side in one run.

For each arm (panda with its fingers locked, ur5, the paper's two-link arm) and each horizon, every
controller runs the same closed loop (`simulate.simulate`, same reference, same plant) and we
record

* the controller's step time (median and 99th percentile over the run's steps, Python call
  included), in µs and as a ratio to one `pinocchio.aba` call on the same arm measured in the
  same run (median of many timed calls at a random state), so the figures compare across
  machines;
* the tracking RMS error per joint (rad);
* the closed-loop simulation's real-time factor (simulated time / wall time of the whole loop:
  controller, saturation and the RK4 plant).

The scenarios are the shipped ones: `paper-two-link` for the two-link arm, `arm` with
`robot.model=panda` / `ur5` for the others (a ruckig reference from the reference pose, every
joint moved 0.3 rad and back, in gravity), with the hold at the end extended so a full run has at
least `MIN_STEPS` steps. The NMPC rows (1 FDDP iteration per step, and up to convergence) are
there when crocoddyl is installed and passes the start-up check against pinocchio.aba on that
arm (see nmpc.py); otherwise the report says why they were skipped.

`run_bench()` returns a JSON-ready dict; `format_table()` renders it.
"""

from __future__ import annotations

import os
import platform
import re
import time
import tracemalloc
import types
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, cast

import numpy as np
import pinocchio as pin

from npgmv_robotics.app import bench_floor
from npgmv_robotics.app.side_by_side import (
    ABA_CALLS_PER_SAMPLE,
    RecordingController,
    aba_entrant,
    controller_entrant,
    interleaved_times,
)
from npgmv_robotics.arm.controller import ArmNPGMVController
from npgmv_robotics.errors import ConfigError, DependencyError, RunStopped, one_line
from npgmv_robotics.loop.interfaces import Controller
from npgmv_robotics.loop.reference import Reference
from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

if TYPE_CHECKING:
    from npgmv_robotics.arm.nmpc import CrocoddylNMPC

__all__ = [
    "run_bench",
    "format_table",
    "format_markdown",
    "time_aba",
    "BENCH_ROBOTS",
    "TUNED_OVERRIDES",
    "HORIZONS",
    "QUICK_HORIZONS",
    "MIN_STEPS",
    "QUICK_STEPS",
    "NMPC_CONVERGED_ITERATIONS",
]

HORIZONS = (1, 5, 10, 20)
QUICK_HORIZONS = (1, 10)
# arms benched at other horizons than HORIZONS / QUICK_HORIZONS: panda also at a long horizon,
# the 24-joint chain where its size matters (full run, quick run)
ROBOT_HORIZONS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "panda": ((*HORIZONS, 100), QUICK_HORIZONS),
    "chain24": ((10, 50), (10, 50)),
}
UNTUNED = ("chain24",)  # no tuned rows: TUNED_OVERRIDES were tuned on the two-link arm
NMPC_ONE_ITERATION_ONLY = ("chain24",)  # 24 joints, 50 knots: FDDP to convergence is too slow
# the targets' step times are measured side by side on this arm, on one recorded closed loop
SIDE_BY_SIDE_ROBOT = "panda"
SIDE_BY_SIDE_LABELS = ("NPGMV N=10", "NPGMV N=100", "NMPC N=10 1 it")
NUMPY_STEP_LABEL = "NPGMV N=10 NumPy step"  # the same design without the compiled kernel
MIN_STEPS = 2000  # steps of a full run, at least (the reference's hold is extended)
QUICK_STEPS = 400  # steps of a quick run (the reference is cut there)
NMPC_CONVERGED_ITERATIONS = 50
ABA_CALLS = 20000  # timed pinocchio.aba calls per arm (5000 quick)

# bench name -> (shipped scenario, overrides)
BENCH_ROBOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "panda": ("arm", ("robot.model=panda",)),
    "ur5": ("arm", ("robot.model=ur5",)),
    "two_link": ("paper-two-link", ()),
    # a 24-joint chain of our own (urdf/chain24.urdf); rho = 0.1: at rho = 1 the default design
    # lags the long chain's motion by more than 0.1 rad
    "chain24": ("arm", ("robot.urdf=urdf/chain24.urdf", "controller.rho=0.1")),
}


# NPGMV tuned for tracking with a delay margin of 2 samples by `npgmv-robotics tune paper-two-link
# --min-delay-margin 2` (docs/tuning.md): the paper's procedure (a low rho, a stiff PD weighting)
# with a slow Kalman filter, which buys the margin. The same settings ship as the scenarios
# paper-two-link-tuned and panda-tuned (on the Panda and UR5, fc_scaling = "inertia" makes them
# act as accelerations and the design carries over); the bench sets the horizon itself.
TUNED_OVERRIDES: tuple[str, ...] = (
    "controller.rho=0.000206",
    "controller.lam=0.23",
    "controller.kp=181000.0",
    "controller.kd=465.0",
    "controller.derivative_filter_s=0.0",
    "estimator.accel_noise_std=0.284",
    "estimator.disturbance_std=0.0",
)


def time_aba(robot, calls: int = ABA_CALLS, seed: int = 0) -> float:
    """Median wall time (s) of one pinocchio.aba call (Python call included) on `robot.model` at
    a random state, over `calls` individually timed calls."""
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(seed)
    lo = np.clip(np.nan_to_num(model.lowerPositionLimit, nan=-np.pi), -np.pi, np.pi)
    hi = np.clip(np.nan_to_num(model.upperPositionLimit, nan=np.pi), -np.pi, np.pi)
    q = rng.uniform(lo, hi) if model.nq == model.nv else pin.randomConfiguration(model, lo, hi)
    v, tau = rng.normal(size=model.nv), rng.normal(size=model.nv)
    aba, clock = pin.aba, time.perf_counter
    for _ in range(200):  # warm-up
        aba(model, data, q, v, tau)
    times = np.empty(calls)
    for i in range(calls):
        t0 = clock()
        aba(model, data, q, v, tau)
        times[i] = clock() - t0
    return float(np.median(times))


def _setup(name: str, min_steps: int, max_steps: int | None) -> tuple[Setup, str]:
    """The Setup of bench arm `name`, its reference at least `min_steps` long (the final hold
    extended) and at most `max_steps` (cut), and a description of the scenario."""
    scenario, overrides = BENCH_ROBOTS[name]
    config = load_config(scenario, list(overrides))
    setup = Setup.from_config(config)  # panda's fingers are locked by Robot's defaults
    n = setup.reference.n_samples
    if n < min_steps:
        settle = config.trajectory.settle_s + (min_steps - n) * setup.reference.ts
        config = load_config(scenario, [*overrides, f"trajectory.settle_s={settle!r}"])
        setup = _rebuild(config, setup.robot)
    if max_steps is not None and setup.reference.n_samples > max_steps:
        ref = setup.reference
        setup = Setup(
            setup.config,
            setup.robot,
            Reference(ts=ref.ts, q=ref.q[:max_steps], v=ref.v[:max_steps], a=ref.a[:max_steps]),
            setup.loop,
            setup.plant,
            setup.plant_robot,
        )
    text = scenario + "".join(f" --set {o}" for o in overrides)
    return setup, text


def _tuned_config(name: str, config):
    """The bench config of arm `name` with TUNED_OVERRIDES on top (same reference and plant)."""
    scenario, overrides = BENCH_ROBOTS[name]
    settle = f"trajectory.settle_s={config.trajectory.settle_s!r}"
    return load_config(scenario, [*overrides, settle, *TUNED_OVERRIDES])


def _rebuild(config, robot) -> Setup:
    from npgmv_robotics.scenario.setup import load_reference, loop_options

    return Setup(config, robot, load_reference(config, robot), loop_options(config, robot))


def _nmpc_weights(name: str, robot) -> dict:
    """The NMPC's weights: nmpc.py's defaults (tuned on paper-two-link) for the two-link arm; for
    the others the control regularisation is scaled by diag H(q_ref)^-2, so it weights
    accelerations as it does on the two-link arm (diag H there is about 1 to 6 kg m^2)."""
    if name == "two_link":
        return {}
    from npgmv_robotics.arm.nmpc import DEFAULT_WEIGHTS

    q_ref = robot.reference_pose() if hasattr(robot, "reference_pose") else pin.neutral(robot.model)
    h = np.diag(robot.mass_matrix(q_ref))
    return {"u_weight": DEFAULT_WEIGHTS["u_weight"] / np.maximum(h, 1e-6) ** 2}


def _machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores: int | None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        load = None
    return {
        "cpu": cpu,
        "cores": cores,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "load_average": load,
    }


def _versions() -> dict:
    from npgmv_robotics.arm.nmpc import crocoddyl_version

    return {"numpy": np.__version__, "pinocchio": pin.__version__, "crocoddyl": crocoddyl_version()}


def _row(
    robot_name: str,
    label: str,
    controller: str,
    horizon,
    iterations,
    result,
    aba_s: float,
    extra: dict | None = None,
) -> dict:
    steps = np.asarray(result.step_time_s, float)
    med, p99 = float(np.median(steps)), float(np.percentile(steps, 99))
    err = np.asarray(result.q_ref, float) - np.asarray(result.q, float)
    rms = np.sqrt(np.mean(err**2, axis=0))
    duration = len(steps) * result.ts
    plant_times = result.plant_time_s
    plant_us = None if plant_times is None else float(np.median(plant_times)) * 1e6
    row = {
        "robot": robot_name,
        "label": label,
        "controller": controller,
        "horizon": horizon,
        "iterations": iterations,
        "n_steps": int(len(steps)),
        "step_us_median": med * 1e6,
        "step_us_p99": p99 * 1e6,
        "step_median_aba": med / aba_s,
        "step_p99_aba": p99 / aba_s,
        "rms_error_rad": [float(x) for x in rms],
        "rms_error_max_rad": float(rms.max()),
        "plant_us_median": plant_us,
        "sim_wall_s": float(result.wall_s),
        "real_time_factor": duration / result.wall_s if result.wall_s > 0 else None,
        "error": None,
    }
    row.update(extra or {})
    return row


def _failed_row(robot_name, label, controller, horizon, iterations, message) -> dict:
    return {
        "robot": robot_name,
        "label": label,
        "controller": controller,
        "horizon": horizon,
        "iterations": iterations,
        "n_steps": 0,
        "step_us_median": None,
        "step_us_p99": None,
        "step_median_aba": None,
        "step_p99_aba": None,
        "rms_error_rad": None,
        "rms_error_max_rad": None,
        "plant_us_median": None,
        "sim_wall_s": None,
        "real_time_factor": None,
        "build_ms": None,
        "held_mib": None,
        "solve_path": None,
        "error": message,
    }


PLANT_ENGINES = ("rk4", "mujoco")


def time_plant(plant, robot, ts: float, samples: int, seed: int = 0) -> np.ndarray:
    """Wall time (s) of each of `samples` calls plant.apply(tau, ts), under a computed-torque hold
    of the reference pose (tau = H(q) (400 e - 40 q_dot + 5 xi) + C q_dot + g, xi seeded
    noise; stable on any arm, the 24-joint chain included) computed outside the timed call,
    from rest at the reference pose."""
    rng = np.random.default_rng(seed)
    theta0 = robot.coordinates(robot.reference_pose())
    plant.reset(theta0, np.zeros(robot.nv))
    times = np.empty(samples)
    for i in range(samples):
        q, v = plant.state()
        config = robot.configuration(q)
        accel = 400.0 * (theta0 - q) - 40.0 * v + 5.0 * rng.standard_normal(robot.nv)
        tau = robot.mass_matrix(config) @ accel + robot.nle(config, v)
        t0 = time.perf_counter()
        plant.apply(tau, ts)
        times[i] = time.perf_counter() - t0
    return times


def _plant_rows(name: str, setup, samples: int, aba_s: float, say) -> list[dict]:
    """One row per plant engine on this arm: the cost of one simulated sample (median and 99th
    percentile, µs and in aba calls) and its real-time factor Ts / median, side by side."""
    from npgmv_robotics.scenario.schema import load_config as load
    from npgmv_robotics.scenario.setup import build_plant

    rows = []
    ts = setup.reference.ts
    overrides = BENCH_ROBOTS[name][1]
    for engine in PLANT_ENGINES:
        row = {
            "robot": name,
            "engine": engine,
            "substeps": setup.config.plant.substeps,
            "integrator": setup.config.plant.mujoco_integrator
            if engine == "mujoco"
            else "rk4 (friction implicit)",
            "samples": samples,
            "sample_us_median": None,
            "sample_us_p99": None,
            "sample_median_aba": None,
            "real_time_factor": None,
            "error": None,
        }
        try:
            config = load(BENCH_ROBOTS[name][0], [*overrides, f"plant.engine={engine}"])
            plant = build_plant(config, setup.plant_robot)
            times = time_plant(plant, setup.plant_robot, ts, samples)
        except (ConfigError, RunStopped) as exc:
            row["error"] = one_line(exc)
            say(f"{name}: {engine} plant skipped: {row['error']}")
            rows.append(row)
            continue
        med = float(np.median(times))
        row.update(
            sample_us_median=med * 1e6,
            sample_us_p99=float(np.percentile(times, 99)) * 1e6,
            sample_median_aba=med / aba_s,
            real_time_factor=ts / med,
        )
        say(
            f"{name}: {engine} plant: {med * 1e6:.1f} us per sample, RTF "
            f"{row['real_time_factor']:.0f}"
        )
        rows.append(row)
    return rows


def franka_row(address: str, overrides: Sequence[str] = (), say=None) -> dict:
    """NPGMV with the arm scenario's robust default design on the Franka at `address` through
    pylibfranka (plant.engine = "franka", npgmv_robotics/plants/franka.py; `overrides` are
    KEY=VALUE settings on top, e.g. franka-sim's robot.armature), paced by the robot: the
    controller's step (median, p99, µs), the tracking RMS (worst joint, rad), and the robot
    link's figures (success rate, state gap, turnaround, torque rate: `FrankaPlant.figures`).
    A robot that cannot be reached or stops the run is a row with its error."""
    from npgmv_robotics.analysis.default_design import robust_default
    from npgmv_robotics.loop.metrics import metrics
    from npgmv_robotics.loop.realtime import run_realtime

    say = say or (lambda _msg: None)
    row: dict = {
        "address": address,
        "controller": "npgmv",
        "design": None,
        "samples": None,
        "step_us_median": None,
        "step_us_p99": None,
        "rms_error_max_rad": None,
        "link": None,
        "error": None,
    }
    setup = None
    try:
        config = load_config("arm", ["plant.engine=franka", f"plant.address={address}", *overrides])
        setup, line = robust_default(Setup.from_config(config))
        row["design"] = line
        controller = build_controller(setup.config, setup.robot)
        say(f"franka at {address}: NPGMV, {setup.reference.n_samples} samples")
        result, timing = run_realtime(
            setup.plant, controller, setup.reference, setup.loop, pace=False
        )
        record = metrics(result, setup.loop.tau_limit)
        row.update(
            samples=timing.samples,
            step_us_median=timing.step_us.median,
            step_us_p99=timing.step_us.p99,
            rms_error_max_rad=float(np.max(record["rms_error_rad"])),
        )
    except (ConfigError, RunStopped) as exc:
        row["error"] = one_line(exc)
        say(f"franka at {address}: {row['error']}")
    finally:
        if setup is not None:
            row["link"] = setup.plant.figures()  # type: ignore[attr-defined]
            setup.plant.close()  # type: ignore[attr-defined]
    return row


def run_bench(
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
    *,
    robots: Sequence[str] | None = None,
    horizons: Sequence[int] | None = None,
    steps: int | None = None,
    nmpc: bool = True,
    nmpc_converged_iterations: int = NMPC_CONVERGED_ITERATIONS,
    aba_calls: int | None = None,
    startup: bool | None = None,
    trial: bool | None = None,
    batch: bool | None = None,
    franka: str | None = None,
    franka_overrides: Sequence[str] = (),
) -> dict:
    """Run the benchmark and return its report (a dict of plain Python values, JSON-ready).

    quick: horizons QUICK_HORIZONS, runs cut to QUICK_STEPS steps, fewer aba calls timed (a
    smoke run); otherwise HORIZONS and runs of at least MIN_STEPS steps (ROBOT_HORIZONS for the
    arms benched at others). `robots` (names of
    BENCH_ROBOTS), `horizons` and `steps` (runs cut to that many steps) override those choices;
    nmpc=False leaves the NMPC rows out. `progress` receives one line per stage. startup:
    the start-up row (`bench_floor.startup_row`, about 10 s; default: when every arm is
    benched). trial: the robust design's trial rows (`bench_floor.trial_row`, a few Dask
    searches, about 20 s; default: when every arm is benched). batch: the row of many runs at
    once (`bench_batch.batch_row`: K corners stepped together against K simulate runs, each
    plant engine, about 5 s quick; default: when every arm is benched).

    Keys: quick, ts, horizons, machine, versions, robots (name -> nq, nv, aba_us, n_steps,
    duration_s, scenario), nmpc (included, skipped: robot -> reason, converged_max_iterations),
    rows (one per run: robot, label, controller, horizon, iterations, n_steps, step_us_median,
    step_us_p99, step_median_aba, step_p99_aba, plant_us_median (the loop's own RK4 samples),
    rms_error_rad, rms_error_max_rad, sim_wall_s, real_time_factor, build_ms, held_mib (NPGMV:
    the bytes the built controller holds), solve_path (NPGMV: `ArmNPGMVController.step_path`),
    error, and for NMPC mean_iterations), side_by_side (SIDE_BY_SIDE_ROBOT: robot, samples, median_us per
    entrant, aba included: the targets' step times measured in turn on one recorded loop; None
    without its N=10 row), targets (the speed targets met or not, from this run: target, value,
    limit, unit, met, basis: the side-by-side times or the rows), plants
    (one per arm and plant engine:
    robot, engine, integrator, substeps, samples, sample_us_median, sample_us_p99,
    sample_median_aba, real_time_factor, error), franka (`franka_row` on the Franka at
    `franka`, with `franka_overrides`; None when not asked),
    loop (`bench_floor.loop_rows` on SIDE_BY_SIDE_ROBOT: robot, engine,
    controller, samples, sample_us_median, step_us_median, apply_us_median, ratio, error),
    analysis (`bench_floor.analysis_row` per arm of ANALYSIS_ROBOTS: robot, controller,
    repeats, eigen_problems, largest_size, analysis_s_median, eigvals_s_median, ratio,
    error), trial (`bench_floor.trial_row` per arm of TRIAL_SCENARIOS: robot, scenario, trials,
    workers, batches, search_s, trial_s, sim_s_mean, analysis_s_mean, build_s_mean, optuna_s,
    start_s, ratio, task_round_trip_s, error), startup (`bench_floor.startup_row`, or None),
    batch (`bench_batch.batch_row`, or None), wall_s.
    """
    say = progress or (lambda _msg: None)
    wall0 = time.perf_counter()
    names = list(BENCH_ROBOTS) if robots is None else list(robots)
    for name in names:
        if name not in BENCH_ROBOTS:
            raise ConfigError(
                "bench.robots", f"unknown robot {name!r}; known: {', '.join(BENCH_ROBOTS)}"
            )
    given_horizons = horizons
    horizons = list(QUICK_HORIZONS if quick else HORIZONS) if horizons is None else list(horizons)
    if not horizons or any((not isinstance(h, (int, np.integer))) or h < 1 for h in horizons):
        raise ConfigError("bench.horizons", f"must be integers >= 1, got {horizons!r}")
    max_steps = steps if steps is not None else (QUICK_STEPS if quick else None)
    min_steps = 0 if max_steps is not None else MIN_STEPS
    aba_calls = aba_calls or (5000 if quick else ABA_CALLS)
    report: dict = {
        "quick": bool(quick),
        "ts": None,
        "horizons": horizons,
        "machine": _machine(),
        "versions": _versions(),
        "robots": {},
        "nmpc": {
            "included": False,
            "skipped": {},
            "converged_max_iterations": int(nmpc_converged_iterations),
        },
        "rows": [],
        "side_by_side": None,
        "plants": [],
        "loop": [],
        "analysis": [],
        "trial": [],
        "startup": None,
        "wall_s": None,
    }
    nmpc_module: types.ModuleType | None = None
    if nmpc:
        from npgmv_robotics.arm import nmpc as nmpc_module
    else:
        report["nmpc"]["skipped"] = {n: "not requested" for n in names}

    for name in names:
        setup, scenario_text = _setup(name, min_steps, max_steps)
        robot, ref, config = setup.robot, setup.reference, setup.config
        plant, loop = setup.plant, setup.loop
        ts = ref.ts
        report["ts"] = ts
        say(f"{name}: timing pinocchio.aba ({aba_calls} calls)")
        aba_s = time_aba(robot, aba_calls)
        report["robots"][name] = {
            "nq": robot.nq,
            "nv": robot.nv,
            "aba_us": aba_s * 1e6,
            "n_steps": ref.n_samples,
            "duration_s": ref.n_samples * ts,
            "scenario": scenario_text,
        }
        say(f"{name}: nv = {robot.nv}, {ref.n_samples} steps, aba {aba_s * 1e6:.2f} us")
        report["plants"] += _plant_rows(name, setup, ref.n_samples, aba_s, say)
        if name == SIDE_BY_SIDE_ROBOT:  # the closed loop's own cost
            report["loop"] = bench_floor.loop_rows(name, setup, say)
        if name in bench_floor.ANALYSIS_ROBOTS:  # the design's analysis vs its eigenvalues
            row = bench_floor.analysis_row(name, setup, 1 if quick else 3, say)
            report["analysis"].append(row)
        if (robots is None if trial is None else trial) and name in bench_floor.TRIAL_SCENARIOS:
            # a robust design's trial vs its simulation + analysis
            report["trial"].append(bench_floor.trial_row(name, quick, say))

        runs: list[tuple[str, str, int | None, int | None, Callable[..., Controller]]] = [
            ("PD", "pd", None, None, lambda: build_controller(config, robot, "pd")),
            (
                "computed torque",
                "computed_torque",
                None,
                None,
                lambda: build_controller(config, robot, "computed_torque"),
            ),
        ]
        arm_horizons = horizons
        if given_horizons is None and name in ROBOT_HORIZONS:
            arm_horizons = list(ROBOT_HORIZONS[name][1 if quick else 0])
        for N in arm_horizons:
            runs.append(
                (
                    f"NPGMV N={N}",
                    "npgmv",
                    N,
                    None,
                    lambda N=N: build_controller(config, robot, "npgmv", N),
                )
            )
        tuned = _tuned_config(name, config)
        for N in [] if name in UNTUNED else arm_horizons:
            runs.append(
                (
                    f"NPGMV tuned N={N}",
                    "npgmv_tuned",
                    N,
                    None,
                    lambda N=N: build_controller(tuned, robot, "npgmv", N),
                )
            )
        checked_nmpc = None  # the nmpc module, once crocoddyl passed its check on this arm
        if nmpc_module is not None:
            try:
                nmpc_module.check_crocoddyl(robot)
                checked_nmpc = nmpc_module
            except DependencyError as exc:
                report["nmpc"]["skipped"][name] = str(exc)
                say(f"{name}: NMPC rows skipped: {exc}")
        if checked_nmpc is not None:
            report["nmpc"]["included"] = True
            weights = _nmpc_weights(name, robot)
            iteration_counts = (
                (1,) if name in NMPC_ONE_ITERATION_ONLY else (1, nmpc_converged_iterations)
            )
            for N in arm_horizons:
                for iters in iteration_counts:
                    label = f"NMPC N={N} " + ("1 it" if iters == 1 else f"<={iters} it")
                    runs.append(
                        (
                            label,
                            "nmpc",
                            N,
                            iters,
                            lambda N=N, iters=iters, nmpc=checked_nmpc: nmpc.CrocoddylNMPC(
                                robot, ts, N, iters, check=False, **weights
                            ),
                        )
                    )
        for i, (label, kind, horizon, max_iters, make) in enumerate(runs):
            say(f"{name}: [{i + 1}/{len(runs)}] {label}")
            try:
                controller, build = _built(make, memory=kind.startswith("npgmv"))
                result = simulate(plant, controller, ref, loop)
            except Exception as exc:  # one failed run is a row of the report, not the end
                message = one_line(exc)
                if not isinstance(exc, (ConfigError, RunStopped)):
                    message = f"{type(exc).__name__}: {message}"
                report["rows"].append(_failed_row(name, label, kind, horizon, max_iters, message))
                say(f"{name}: {label} failed: {message}")
                continue
            extra: dict = dict(build)
            if kind == "nmpc":
                iterations = cast("CrocoddylNMPC", controller).iterations
                extra["mean_iterations"] = float(np.mean(iterations))
            extra["solve_path"] = getattr(controller, "step_path", None)  # NPGMV only
            row = _row(name, label, kind, horizon, max_iters, result, aba_s, extra)
            report["rows"].append(row)
            say(
                f"{name}: {label}: step {row['step_us_median']:.1f} us median "
                f"({row['step_median_aba']:.1f} aba), RMS max {row['rms_error_max_rad']:.2e} rad, "
                f"RTF {row['real_time_factor']:.1f}"
            )
        if name == SIDE_BY_SIDE_ROBOT:
            makers = {label: make for label, _, _, _, make in runs}
            report["side_by_side"] = _side_by_side(name, setup, makers, say)
    report["franka"] = None if franka is None else franka_row(franka, franka_overrides, say)
    if robots is None if startup is None else startup:
        report["startup"] = bench_floor.startup_row(3 if quick else 5, say)
    report["batch"] = None
    if robots is None if batch is None else batch:
        from npgmv_robotics.app.bench_batch import batch_row, batch_text

        report["batch"] = batch_row(quick)
        say(batch_text(report["batch"]))
    report["targets"] = _targets(report)
    report["wall_s"] = time.perf_counter() - wall0
    report["machine"]["load_average_end"] = _machine()["load_average"]
    return report


def _side_by_side(
    name: str, setup: Setup, makers: dict[str, Callable[[], Controller]], say
) -> dict | None:
    """The targets' step times measured side by side (app/side_by_side.py): the closed loop of
    NPGMV N=10 recorded, then aba, the SIDE_BY_SIDE_LABELS controllers and N=10 in NumPy
    (NUMPY_STEP_LABEL, where the compiled kernel runs) built afresh and timed in turn at every
    one of its samples. None when the N=10 row's controller is not benched or its run fails."""
    if "NPGMV N=10" not in makers:
        return None
    say(f"{name}: side by side: {', '.join(x for x in SIDE_BY_SIDE_LABELS if x in makers)}, aba")
    try:
        recorder = RecordingController(makers["NPGMV N=10"]())
        simulate(setup.plant, recorder, setup.reference, setup.loop)
        measured = recorder.measurements
        entrants = {"aba": aba_entrant(setup.robot, measured)}
        for label in SIDE_BY_SIDE_LABELS:
            if label in makers:
                entrants[label] = controller_entrant(makers[label](), measured, setup.reference)
        numpy_step = makers["NPGMV N=10"]()
        if isinstance(numpy_step, ArmNPGMVController) and numpy_step.compiled is not None:
            numpy_step.compiled = None  # what runs where the kernel was not built
            entrants[NUMPY_STEP_LABEL] = controller_entrant(numpy_step, measured, setup.reference)
        times = interleaved_times(entrants, len(measured))
    except Exception as exc:  # as a failed row: reported, not the end of the bench
        say(f"{name}: side by side failed: {one_line(exc)}")
        return None
    return {
        "robot": name,
        "samples": len(measured),
        "median_us": {
            label: float(np.median(t)) * 1e6 / (ABA_CALLS_PER_SAMPLE if label == "aba" else 1)
            for label, t in times.items()
        },
    }


def _built(make: Callable[[], Controller], memory: bool) -> tuple[Controller, dict]:
    """The controller `make()` builds, and its build: wall time (ms) and, with memory, the
    bytes it holds once built (traced by tracemalloc in a second, untimed build)."""
    t0 = time.perf_counter()
    controller = make()
    build = {"build_ms": (time.perf_counter() - t0) * 1e3, "held_mib": None}
    if memory:
        tracemalloc.start()
        try:
            before = tracemalloc.get_traced_memory()[0]
            twin = make()
            build["held_mib"] = (tracemalloc.get_traced_memory()[0] - before) / 2**20
            del twin
        finally:
            tracemalloc.stop()
    return controller, build


def _row_of(report: dict, robot: str, controller: str, horizon: int | None, iterations=None):
    for row in report["rows"]:
        if (row["robot"], row["controller"], row["horizon"], row["iterations"]) == (
            robot,
            controller,
            horizon,
            iterations,
        ) and not row["error"]:
            return row
    return None


def _panda_row_times(report: dict) -> dict[str, float]:
    """The panda targets' step times (us) from the rows, keyed as the side-by-side ones (aba from
    the N=10 row's own ratio to it); empty without the N=10 row."""
    p10 = _row_of(report, "panda", "npgmv", 10)
    if p10 is None:
        return {}
    times = {"NPGMV N=10": p10["step_us_median"]}
    times["aba"] = p10["step_us_median"] / p10["step_median_aba"]
    for label, row in (
        ("NPGMV N=100", _row_of(report, "panda", "npgmv", 100)),
        ("NMPC N=10 1 it", _row_of(report, "panda", "nmpc", 10, 1)),
    ):
        if row is not None:
            times[label] = row["step_us_median"]
    return times


def _targets(report: dict) -> list[dict]:
    """The speed targets of docs/benchmarks.md, as ratios from this run (those whose rows ran)."""
    targets = []

    def add(what: str, value: float, limit: float, unit: str, basis: str = "the rows") -> None:
        targets.append(
            {
                "target": what,
                "value": value,
                "limit": limit,
                "unit": unit,
                "met": value <= limit,
                "basis": basis,
            }
        )

    side = report.get("side_by_side")
    if side is not None:  # measured side by side: the same moments for every entrant
        med, basis = side["median_us"], f"side by side, {side['samples']} samples"
    else:
        med, basis = _panda_row_times(report), "the rows"
    if "NPGMV N=10" in med:
        p10 = med["NPGMV N=10"]
        add("panda NPGMV N=10 step, in aba calls", p10 / med["aba"], 8.0, "aba", basis)
        if "NMPC N=10 1 it" in med:
            add(
                "panda NPGMV N=10 step / NMPC N=10 1-iteration step",
                p10 / med["NMPC N=10 1 it"],
                0.1,
                "",
                basis,
            )
        if "NPGMV N=100" in med:
            add("panda NPGMV step N=100 / N=10", med["NPGMV N=100"] / p10, 3.0, "", basis)
    c50 = _row_of(report, "chain24", "npgmv", 50)
    if c50 is not None:
        add("chain24 NPGMV N=50 step", c50["step_us_median"], 150.0, "us")
        add("chain24 NPGMV N=50 memory held", c50["held_mib"], 5.0, "MiB")
        add("chain24 NPGMV N=50 build", c50["build_ms"], 100.0, "ms")
    targets += bench_floor.floor_targets(report)
    from npgmv_robotics.app.bench_batch import batch_targets

    targets += batch_targets(report.get("batch"))
    return targets


def _fmt(value, spec: str, missing: str = "-") -> str:
    return missing if value is None else format(value, spec)


def _side_by_side_text(report: dict) -> str | None:
    """The side-by-side step times in one sentence, or None."""
    side = report.get("side_by_side")
    if not side:
        return None
    med = side["median_us"]
    parts = [
        f"{label} {us:.1f} us ({us / med['aba']:.1f} aba)"
        for label, us in med.items()
        if label != "aba"
    ]
    return (
        f"side by side on {side['robot']} ({side['samples']} samples of the NPGMV N=10 loop, "
        f"each entrant timed in turn at every sample; the panda targets use these): aba "
        f"{med['aba']:.2f} us, " + ", ".join(parts)
    )


def format_table(report: dict) -> str:
    """The report as a text table (one line per run), with the machine, the aba times and the
    skipped NMPC rows."""
    m, v = report["machine"], report["versions"]
    lines = [
        f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; numpy {v['numpy']}, "
        f"pinocchio {v['pinocchio']}, crocoddyl {v['crocoddyl'] or 'not installed'}",
        f"load average (1, 5, 15 min) at start {m.get('load_average')}, at end "
        f"{m.get('load_average_end')}: other work on the machine inflates the times",
        f"Ts = {_fmt(report['ts'], 'g')} s; "
        + ("quick run; " if report["quick"] else "")
        + "times: controller step (Python call included), also as multiples of one "
        "pinocchio.aba call on the same arm; plant: one RK4 sample of the same loop; RTF: "
        "simulated time / wall time of the loop; build: the controller's construction",
    ]
    for name, r in report["robots"].items():
        lines.append(
            f"{name}: nv = {r['nv']}, {r['n_steps']} steps ({r['duration_s']:.2f} s), "
            f"aba {r['aba_us']:.2f} us with pinocchio {v['pinocchio']}; scenario {r['scenario']}"
        )
    header = (
        f"{'controller':<24} {'step us':>8} {'p99 us':>8} {'med/aba':>7} {'p99/aba':>7} "
        f"{'plant us':>8} {'RMS max':>8} {'RTF':>6} {'build ms':>8} {'MiB':>5}"
    )
    lines += [
        "",
        "per run: the step's median and p99 (us, and in aba calls), the plant's median sample, "
        "the worst joint's RMS error [rad], RTF, the build (ms) and the memory it holds (MiB); "
        "below each, its RMS per joint [rad] and its solve",
        header,
        "-" * len(header),
    ]
    robot = None
    for row in report["rows"]:
        if row["robot"] != robot:
            robot = row["robot"]
            lines.append(f"{robot}:")
        if row["error"]:
            lines.append(f"{row['label']:<24} failed: {row['error']}")
            continue
        label = row["label"]
        if row.get("mean_iterations") is not None and row["iterations"] != 1:
            label = f"{label} ({row['mean_iterations']:.1f})"
        lines.append(
            f"{label:<24} {row['step_us_median']:8.1f} {row['step_us_p99']:8.1f} "
            f"{row['step_median_aba']:7.1f} {row['step_p99_aba']:7.1f} "
            f"{_fmt(row.get('plant_us_median'), '8.1f')} {row['rms_error_max_rad']:8.2e} "
            f"{_fmt(row['real_time_factor'], '6.1f')} {_fmt(row.get('build_ms'), '8.1f')} "
            f"{_fmt(row.get('held_mib'), '5.2f')}"
        )
        rms = "    RMS per joint " + " ".join(f"{x:.1e}" for x in row["rms_error_rad"])
        path = row.get("solve_path")
        if path and len(rms) + len(path) + 9 <= TABLE_COLUMNS:
            lines.append(f"{rms}; solve: {path}")
        else:
            lines += [rms] + ([f"    solve: {path}"] if path else [])
    if report.get("plants"):
        head = (
            f"{'robot':<9} {'plant':<8} {'integrator':<24} {'substeps':>8} "
            f"{'sample med us':>13} {'p99 us':>9} {'med/aba':>8} {'RTF':>8}"
        )
        lines += [
            "",
            "plants: the cost of one simulated sample (Ts) under a PD hold, side by "
            "side in this run",
            head,
            "-" * len(head),
        ]
        for row in report["plants"]:
            if row["error"]:
                lines.append(f"{row['robot']:<9} {row['engine']:<8} skipped: {row['error']}")
                continue
            lines.append(
                f"{row['robot']:<9} {row['engine']:<8} {row['integrator']:<24} "
                f"{row['substeps']:8d} {row['sample_us_median']:13.1f} "
                f"{row['sample_us_p99']:9.1f} {row['sample_median_aba']:8.1f} "
                f"{row['real_time_factor']:8.0f}"
            )
    skipped = report["nmpc"]["skipped"]
    if skipped:
        lines.append("")
        reasons = set(skipped.values())
        if len(reasons) == 1 and len(skipped) == len(report["robots"]):
            lines.append(f"NMPC rows skipped: {reasons.pop()}")
        else:
            for name, reason in skipped.items():
                lines.append(f"NMPC rows skipped for {name}: {reason}")
    if report["nmpc"]["included"]:
        lines.append(
            "NMPC '<=K it': FDDP up to K iterations per step (to convergence); the mean "
            "iterations taken in parentheses"
        )
    lines += bench_floor.floor_text(report)
    if report.get("batch"):
        from npgmv_robotics.app.bench_batch import batch_text

        lines += ["", batch_text(report["batch"])]
    side = _side_by_side_text(report)
    if side:
        lines += ["", side]
    if report.get("targets"):
        lines += ["", "targets (ratios and figures from this run):"]
        for t in report["targets"]:
            unit = f" {t['unit']}" if t["unit"] else ""
            lines.append(
                f"  {t['target']}: {t['value']:.3g}{unit} (target <= {t['limit']:g}{unit}, "
                f"{t.get('basis', 'the rows')}): " + ("met" if t["met"] else "NOT met")
            )
    if report.get("franka"):
        lines += ["", _franka_text(report["franka"])]
    lines.append(f"bench wall time {report['wall_s']:.1f} s")
    return "\n".join(_wrapped(lines))


#: the text table's width: longer lines (prose) are wrapped, the columns fit in it
TABLE_COLUMNS = 100


def _wrapped(lines: list[str]) -> list[str]:
    """Each line of at most TABLE_COLUMNS characters, a longer one wrapped at its spaces, its
    continuation indented two more than it."""
    import textwrap

    out = []
    for text in lines:
        for line in text.split("\n"):
            if len(line) <= TABLE_COLUMNS:
                out.append(line)
                continue
            indent = " " * (len(line) - len(line.lstrip()))
            out += textwrap.wrap(
                line.strip(),
                TABLE_COLUMNS,
                initial_indent=indent,
                subsequent_indent=indent + "  ",
                break_on_hyphens=False,
            )
    return out


def _franka_text(row: dict) -> str:
    """The Franka row in one paragraph."""
    head = f"franka at {row['address']} (pylibfranka, paced by the robot): NPGMV"
    link = row.get("link") or {}
    if row["error"]:
        return f"{head}: {row['error']}"
    gap, turn, rate = link["state_gap_ms"], link["turnaround_us"], link["success_rate"]
    return (
        f"{head}, {row['samples']} samples: step {_fmt(row['step_us_median'], '.1f')} us median "
        f"/ {_fmt(row['step_us_p99'], '.1f')} p99, RMS max {_fmt(row['rms_error_max_rad'], '.2e')} "
        f"rad; success rate min {_fmt(rate['min'], '.2f')} / last {_fmt(rate['last'], '.2f')}; "
        f"state gap p50 {_fmt(gap['p50'], '.2f')} / p99 {_fmt(gap['p99'], '.2f')} / max "
        f"{_fmt(gap['max'], '.1f')} ms; turnaround p50 {_fmt(turn['p50'], '.0f')} / p99 "
        f"{_fmt(turn['p99'], '.0f')} us; torque rate max {link['torque_rate_max']:.0f} N·m/s "
        f"(limit {link['torque_rate_limit']:.0f})"
    )


def _micro(text: str) -> str:
    """ " us" as " µs" where it is the unit (a word of its own), not inside words ("use")."""
    return re.sub(r" us\b", " µs", text)


def format_markdown(report: dict) -> str:
    """The report as the Markdown tables of docs/benchmarks.md: the environment (with the aba time
    of each arm in it), one row per run, the plants, and the targets."""
    m, v = report["machine"], report["versions"]
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}, Python {m['python']}; "
        f"numpy {v['numpy']}, pinocchio {v['pinocchio']}, "
        f"crocoddyl {v['crocoddyl'] or 'not installed'}; load average {m.get('load_average')} "
        f"at the start, {m.get('load_average_end')} at the end; bench wall time "
        f"{report['wall_s']:.0f} s.",
        "",
        "pinocchio.aba in this environment: "
        + ", ".join(f"{name} {r['aba_us']:.2f} µs" for name, r in report["robots"].items())
        + ".",
        "",
        "| robot | controller | step median [µs] | p99 [µs] | median / aba | plant sample [µs] "
        "| RMS error, worst joint [rad] | real-time factor | build [ms] | held [MiB] | solve |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in report["rows"]:
        if row["error"]:
            lines.append(f"| {row['robot']} | {row['label']} | failed: {row['error']} |")
            continue
        label = row["label"]
        if row.get("mean_iterations") is not None and row["iterations"] != 1:
            label = f"{label} ({row['mean_iterations']:.1f} it)"
        lines.append(
            f"| {row['robot']} | {label} | {row['step_us_median']:.1f} | {row['step_us_p99']:.1f} "
            f"| {row['step_median_aba']:.1f} | {_fmt(row.get('plant_us_median'), '.1f')} "
            f"| {row['rms_error_max_rad']:.2e} | {_fmt(row['real_time_factor'], '.1f')} "
            f"| {_fmt(row.get('build_ms'), '.1f')} | {_fmt(row.get('held_mib'), '.2f')} "
            f"| {row.get('solve_path') or '-'} |"
        )
    if report.get("plants"):
        lines += [
            "",
            "| robot | plant | integrator | substeps | sample median [µs] | p99 [µs] | median / aba "
            "| real-time factor |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in report["plants"]:
            if row["error"]:
                lines.append(f"| {row['robot']} | {row['engine']} | skipped: {row['error']} |")
                continue
            lines.append(
                f"| {row['robot']} | {row['engine']} | {row['integrator']} | {row['substeps']} "
                f"| {row['sample_us_median']:.1f} | {row['sample_us_p99']:.1f} "
                f"| {row['sample_median_aba']:.1f} | {row['real_time_factor']:.0f} |"
            )
    lines += bench_floor.floor_markdown(report)
    side = _side_by_side_text(report)
    if side:
        lines += ["", side[0].upper() + _micro(side[1:]) + "."]
    if report.get("targets"):
        lines += ["", "| target | measured | from | met |", "|---|---|---|---|"]
        for t in report["targets"]:
            unit = f" {t['unit']}" if t["unit"] else ""
            lines.append(
                f"| {t['target']} ≤ {t['limit']:g}{unit} | {t['value']:.3g}{unit} "
                f"| {t.get('basis', 'the rows')} | {'yes' if t['met'] else '**no**'} |"
            )
    if report.get("franka"):
        lines += ["", _micro(_franka_text(report["franka"])) + "."]
    return "\n".join(lines)
