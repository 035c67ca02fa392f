"""Automatic tuning: Optuna searches the design, each trial is a pure function of plain data run
by the sweeps' dispatcher (`analysis.sweep.Dispatcher`: serial, a LocalCluster or a Dask
scheduler), and the predicted margins are constraints.

The paper's procedure is the starting point (start from the PD design, lower rho, raise N); the
search covers, for NPGMV, rho, N, K_D, K_P / K_D, lambda, the derivative filter of P_c, the Kalman
filter's process noise and the input-disturbance model; for computed torque, K_P and K_D. A trial
is feasible when the loop that runs is predicted stable at every pose analysed, robustly so over
the scenario's [uncertainty] set (every corner of delay x mass x payload x friction at every pose:
analysis/robust.py; set uncertainty.delay_samples = 0 and the ranges to [1, 1] for the nominal
loop alone), with a delay margin of at least `min_delay_margin` samples and an inertia margin
covering plant masses from 1/F to F times nominal, and its nominal run saturates the torque less
than 1 % of the time. Its
score is the largest per-joint RMS error (or max error) of the nominal run, or with `robust` the
worst over seeded model errors (mass scale 0.8-1.2, payload 0-1 kg, 0-1 sample of unmodelled
delay: the same draws for every trial). Infeasible trials score 1e3 plus the violation.

Trials are asked and told in batches of `batch` (not as they finish), so with a seed the result
is the same whatever the number of workers. Optuna is an extra (``pip install
'npgmv-robotics[sweep]'``): it is imported by `tune` only.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from threadpoolctl import threadpool_limits

from npgmv_robotics.analysis.closed_loop import analyze, uncertainty_of
from npgmv_robotics.analysis.default_design import RHO, closed_form_gains
from npgmv_robotics.analysis.sweep import (
    Dispatcher,
    check_runs,
    check_seed,
    check_sweep_time,
    check_workers,
    run_estimate_s,
)
from npgmv_robotics.errors import ConfigError, RunStopped, one_line
from npgmv_robotics.loop.metrics import metrics
from npgmv_robotics.loop.run_io import joint_units
from npgmv_robotics.scenario.schema import (
    DATA_DIR,
    PROJECT_ROOT,
    Config,
    apply_override,
    load_flat,
    validate,
)
from npgmv_robotics.scenario.setup import Setup

__all__ = [
    "tune",
    "evaluate_trial",
    "suggest",
    "robust_samples",
    "write_scenario",
    "format_result",
    "INFEASIBLE",
    "MAX_TRIALS",
    "MAX_ROBUST",
    "check_scenario_writable",
]

INFEASIBLE = 1e3
MAX_TRIALS = 10_000  # Optuna's TPE sampler slows with the trials it has seen
MAX_ROBUST = 1_000  # model errors each trial is run on
MAX_SATURATION = 0.01
ROBUST_RANGES = {
    "plant.mass_scale": (0.8, 1.2),
    "plant.payload_kg": (0.0, 1.0),
    "plant.delay": (0, 1),
}


def suggest(trial, controller: str, plant_delay: int = 0, design: bool = False) -> dict[str, Any]:
    """The trial's design as config overrides; with `design` (the `design` command) also the
    delay the controller models, `plant_delay` or one sample more (the middle of an unmodelled
    bus delay), with the reference fed forward (controller.feedforward).

    The Kalman filter's process noise `estimator.accel_noise_std` spans 1e-2 to 1e3 rad/s^2 (log):
    with the measurement noise it sets the filter's bandwidth, and a slower filter is the main
    knob for delay margin once rho is small (on paper-two-link a slower filter buys samples of
    delay margin at some RMS). The input-disturbance model's `estimator.disturbance_std` spans
    1e-3 to 1e2 for the same reason: beside a slow filter only a small one keeps the margin.
    """
    if controller == "computed_torque":
        return {
            "controller.kp": trial.suggest_float("controller.kp", 10.0, 1e5, log=True),
            "controller.kd": trial.suggest_float("controller.kd", 1.0, 1e3, log=True),
        }
    kd = trial.suggest_float("controller.kd", 2.0, 500.0, log=True)
    ratio = trial.suggest_float("kp_over_kd", 1.0, 500.0, log=True)
    out = {
        "controller.rho": trial.suggest_float("controller.rho", 1e-4, 10.0, log=True),
        "controller.horizon": trial.suggest_int("controller.horizon", 0, 20),
        "controller.kd": kd,
        "controller.kp": kd * ratio,
        "controller.lam": trial.suggest_float("controller.lam", 0.0, 0.5),
        "estimator.accel_noise_std": trial.suggest_float(
            "estimator.accel_noise_std", 1e-2, 1e3, log=True
        ),
    }
    if trial.suggest_categorical("filtered_derivative", [False, True]):
        out["controller.derivative_filter_s"] = trial.suggest_float(
            "controller.derivative_filter_s", 2e-4, 0.05, log=True
        )
    else:
        out["controller.derivative_filter_s"] = 0.0
    if trial.suggest_categorical("disturbance_model", [False, True]):
        out["estimator.disturbance_std"] = trial.suggest_float(
            "estimator.disturbance_std", 1e-3, 100.0, log=True
        )
    else:
        out["estimator.disturbance_std"] = 0.0
    if design:
        out["controller.delay"] = plant_delay + trial.suggest_int("delay_extra", 0, 1)
        out["controller.feedforward"] = True
    return out


def first_guess(config: Config) -> dict[str, Any]:
    """A closed-form first design for the scenario's [uncertainty] set, as trial parameters:
    the weighting's bandwidth w = 1 / (10 (D + 1) Ts) (D the unmodelled delay bound: each sample
    of delay costs w Ts of phase at the crossover), damping ratio 0.6, rho = 3, and the
    inertia-scaled gains (acceleration units) K_D = rho 2 (0.6) w, K_P = rho w^2: the robust
    default's closed form (`default_design.closed_form_gains`). Measured on panda, ur5, xarm7,
    z1 and urdf/friction_arm.urdf at D = 2 (w = 17 rad/s): K_D = 60, K_P = 900, rho = 3 with
    one sample modelled is certified on all five (docs/tuning.md)."""
    c = config.controller
    kp, kd = closed_form_gains(c.ts, config.uncertainty.delay_samples)
    kd_in_range = min(max(kd, 2.0), 500.0)
    return {
        "controller.kd": kd_in_range,
        "kp_over_kd": min(max(kp / kd_in_range, 1.0), 500.0),
        "controller.rho": RHO,
        "controller.horizon": min(c.horizon, 20),
        "controller.lam": 0.0,
        "estimator.accel_noise_std": 10.0,
        "filtered_derivative": False,
        "disturbance_model": False,
    }


def robust_samples(samples: int, seed: int = 0) -> list[dict[str, Any]]:
    """Seeded model errors: mass scale, payload and unmodelled delay (the controller keeps the
    delay it models)."""
    rng = np.random.default_rng(seed + 7919)
    out = []
    for _ in range(samples):
        out.append(
            {
                "plant.mass_scale": float(rng.uniform(*ROBUST_RANGES["plant.mass_scale"])),
                "plant.payload_kg": float(rng.uniform(*ROBUST_RANGES["plant.payload_kg"])),
                "plant.delay": int(rng.integers(0, 2)),
            }
        )
    return out


def _runs_text(trials: int, robust: int, heaviest: int) -> str:
    """What a search's run count is made of, for the budget's one line."""
    parts = [f"{robust} model errors"] if robust else []
    parts += ["the heaviest corner"] if heaviest else []
    return f"{trials} trials" + (f" x (1 + {' + '.join(parts)})" if parts else "")


def heaviest_corner(config: Config, uncertainty: Any) -> dict[str, Any]:
    """The plant overrides of the set's corner that loads the arm most (analysis/robust.py's
    corner plant): every link x the mass scale's top, the payload at the last joint's frame
    origin, the delay bound unmodelled. `design` scores a trial by the worse of the nominal
    plant and this one: a design whose light joints sag under the payload (a steady offset
    the certificate does not see) scores worse."""
    return {
        "plant.delay": int(config.plant.delay) + int(uncertainty.delay_samples),
        "plant.mass_scale": float(uncertainty.mass_scale[1]),
        "plant.payload_kg": float(uncertainty.payload_kg),
        "plant.payload_offset_m": [0.0, 0.0, 0.0],
    }


def evaluate_trial(task: dict) -> dict:
    """Score one design (plain data in, plain dict out; never raises). Its `timing`: the
    seconds spent building its setups, in the analysis and in the runs (`wall_s` is the whole
    trial; the bench's target-3 row compares them)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {
        "number": task["number"],
        "params": task["params"],
        "feasible": False,
        "value": INFEASIBLE * 10,
        "error": None,
    }
    source = Path(task["source"])
    kind = task["controller"]
    # where the trial's time goes (seconds): building its setups, the analysis, the runs
    timing = {"build_s": 0.0, "analysis_s": 0.0, "sim_s": 0.0}
    out["timing"] = timing

    def build(config: Any) -> Setup:
        t = time.perf_counter()
        try:
            return Setup.from_config(config)
        finally:
            timing["build_s"] += time.perf_counter() - t

    def config_for(extra: dict) -> Any:
        flat = dict(task["flat"])
        for key, value in {**task["params"], **extra}.items():
            apply_override(flat, key, value)
        if (
            "plant.delay" in extra
            and "controller.delay" not in task["flat"]
            and "controller.delay" not in task["params"]
        ):
            # a sampled delay is unmodelled: the controller keeps the delay it models (the
            # scenario's, or the trial's where `design` searches it)
            flat["controller.delay"] = task["controller_delay"]
        flat["controller.type"] = kind
        flat["controller.stability_check"] = "off"
        return validate(flat, source)

    def score(setup) -> tuple[float, dict]:
        t = time.perf_counter()
        try:
            result = setup.run()
        finally:
            timing["sim_s"] += time.perf_counter() - t
        record = metrics(result, setup.loop.tau_limit)
        value = (
            max(record["rms_error_rad"]) if task["objective"] == "rms" else record["max_error_rad"]
        )
        if not math.isfinite(value):
            raise RunStopped("non-finite error")
        return value, record

    with threadpool_limits(limits=1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            setup = build(config_for({}))
            t = time.perf_counter()
            try:
                m = analyze(setup, (kind,), robust_detail=False)["controllers"][0]
            finally:
                timing["analysis_s"] += time.perf_counter() - t
            out["margins"] = {
                "pole_radius": m["worst_radius"],
                "delay_margin": m["delay_margin"],
                "inertia_margin": m["inertia_margin"],
                "robust_radius": m["robust"]["radius"],
                "robust_corner": m["robust"]["corner_label"],
            }
            F = task["min_inertia_margin"]
            violation = 0.0
            if m["worst_radius"] >= 1.0:
                violation += 10.0 + m["worst_radius"]
            if m["robust"]["radius"] >= 1.0:  # not certified for the [uncertainty] set
                violation += 5.0 + m["robust"]["radius"]
            dm = -1 if m["delay_margin"] is None else m["delay_margin"]
            violation += max(0, task["min_delay_margin"] - dm)
            interval = m["inertia_margin"]
            if interval is None:
                violation += 1.0
            else:
                violation += max(0.0, math.log(interval[0] * F)) + max(
                    0.0, -math.log(interval[1] / F)
                )
            if violation > 0:
                out["value"] = INFEASIBLE + violation
                out["why"] = "margins"
                return out
            noise = float(task.get("scored_meas_noise_std", 0.0))
            scored = setup
            if noise:  # the same plant and reference: only the loop's noise differs
                scored = setup.replace(
                    config=setup.config.with_values(**{"plant.meas_noise_std": noise}),
                    loop=dataclasses.replace(setup.loop, meas_noise_std=noise),
                )
            value, record = score(scored)
            out["nominal_rms_max_rad"] = max(record["rms_error_rad"])
            out["nominal_max_error_rad"] = record["max_error_rad"]
            out["saturated_fraction"] = record["saturated_fraction"]
            if record["saturated_fraction"] > MAX_SATURATION:
                out["value"] = INFEASIBLE + record["saturated_fraction"]
                out["why"] = "saturation"
                return out
            worst = value
            for sample in task["robust"]:
                noisy = {"plant.meas_noise_std": noise} if noise else {}
                v, _ = score(build(config_for({**sample, **noisy})))
                worst = max(worst, v)
            out["robust_worst"] = worst if task["robust"] else None
            out.update(feasible=True, value=worst)
        except RunStopped as exc:
            out["value"] = INFEASIBLE + 50.0
            out["why"] = "diverged"
            out["error"] = one_line(exc)
        except Exception as exc:  # a failed trial is a result, not a crashed study
            out["error"] = f"{type(exc).__name__}: {one_line(exc)}"
        finally:
            out["wall_s"] = time.perf_counter() - t0
    return out


def tune(
    spec: str,
    overrides: Sequence[str] = (),
    controller: str = "npgmv",
    trials: int = 100,
    objective: str = "rms",
    robust: int = 0,
    min_delay_margin: int = 0,
    min_inertia_margin: float = 1.25,
    seed: int = 0,
    batch: int = 4,
    workers: int | None = None,
    scheduler: str | None = None,
    serial: bool = False,
    say: Callable[[str], None] | None = None,
    progress: Callable[[int, int], None] | None = None,
    out: str | None = None,
    design: bool = False,
) -> dict:
    """Search the design of `controller` on the scenario (with `design`, the `design` command's
    space: the modelled delay too, the reference fed forward, a closed-form first guess, and a
    trial scored by the worse of the nominal plant and `heaviest_corner`, both with the set's
    measurement noise when the plant has none); returns a JSON-ready dict: the best
    feasible trial (None if none), every trial, and the trade-off front (best score for each
    delay margin reached).

    Every count is bounded before the first trial: trials <= MAX_TRIALS, robust <=
    MAX_ROBUST, trials x (1 + robust) runs <= sweep.MAX_RUNS and their estimated time within
    sweep.MAX_SWEEP_S; the seed in 0..sweep.MAX_SEED. out: the file the best design will be
    written to (`write_scenario`), checked to be writable as TOML first. An interruption
    (KeyboardInterrupt, or the CLI's SIGTERM subclass) stops the search after cancelling the
    trials under way and is raised again with the result so far as its `result` attribute
    (the best design so far, `"interrupted": True`)."""
    import optuna

    if controller not in ("npgmv", "computed_torque"):
        raise ConfigError("--controller", f"must be npgmv or computed_torque, got {controller!r}")
    for name, value, low in (
        ("--trials", trials, 1),
        ("--batch", batch, 1),
        ("--robust", robust, 0),
        ("--min-delay-margin", min_delay_margin, 0),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(name, f"must be an integer >= {low}, got {value!r}")
    for name, value, high in (("--trials", trials, MAX_TRIALS), ("--robust", robust, MAX_ROBUST)):
        if value > high:
            raise ConfigError(name, f"{value}; the limit is {high}")
    heaviest = 1 if design and controller == "npgmv" else 0  # heaviest_corner's run
    check_runs(
        trials * (1 + robust + heaviest),
        "--robust" if robust else "--trials",
        _runs_text(trials, robust, heaviest),
    )
    check_seed(seed)
    if not serial:
        check_workers(workers)
    if objective not in ("rms", "worst"):
        raise ConfigError("--objective", f"must be rms or worst, got {objective!r}")
    if not (math.isfinite(min_inertia_margin) and min_inertia_margin >= 1.0):
        raise ConfigError("--min-inertia-margin", f"must be >= 1, got {min_inertia_margin!r}")
    flat, source = load_flat(spec, overrides)
    base_config = validate(flat, source)
    setup = Setup.from_config(base_config)  # a bad scenario is refused before any trial
    runs = trials * (1 + robust + heaviest)
    check_sweep_time(
        runs * run_estimate_s(setup),
        runs,
        1 if serial else (workers or 2),
        "--robust" if robust else "--trials",
        _runs_text(trials, robust, heaviest),
    )
    if out is not None:  # the scenario can be written: before the trials, not after
        check_scenario_writable(spec, flat, source, controller, out)
    samples = robust_samples(robust, seed)
    if heaviest:  # scored where the set weighs most, too
        samples.append(heaviest_corner(base_config, uncertainty_of(setup)))
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # restored on return
    # the score is the worst joint's error, in that joint's own unit
    units = {joint_units(kind)["position"] for kind in setup.robot.joint_kinds()}
    unit = units.pop() if len(units) == 1 else "rad or m"
    try:
        result = _search(
            spec,
            overrides,
            controller,
            trials,
            objective,
            samples,
            min_delay_margin,
            min_inertia_margin,
            seed,
            batch,
            workers,
            scheduler,
            serial,
            say,
            progress,
            flat,
            source,
            base_config,
            design,
        )
        result["uncertainty"] = uncertainty_of(setup).as_dict()
        result["command"] = "design" if design else "tune"
        result["heaviest_corner"] = samples[-1] if heaviest else None
        result["score_unit"] = unit
        result["options"] = {
            "controller": controller,
            "objective": objective,
            "robust": robust,
            "min_delay_margin": min_delay_margin,
            "min_inertia_margin": min_inertia_margin,
            "batch": batch,
        }
        return result
    except KeyboardInterrupt as exc:  # the best so far, said in the same unit
        partial = getattr(exc, "result", None)
        if partial is not None:
            partial["score_unit"] = unit
        raise
    finally:
        optuna.logging.set_verbosity(verbosity)


def _search(
    spec: str,
    overrides: Sequence[str],
    controller: str,
    trials: int,
    objective: str,
    samples: list[dict[str, Any]],
    min_delay_margin: int,
    min_inertia_margin: float,
    seed: int,
    batch: int,
    workers: int | None,
    scheduler: str | None,
    serial: bool,
    say: Callable[[str], None] | None,
    progress: Callable[[int, int], None] | None,
    flat: dict[str, Any],
    source: Path,
    base_config: Config,
    design: bool = False,
) -> dict:
    import optuna

    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(16, max(4, trials // 5)))
    study = optuna.create_study(direction="minimize", sampler=sampler)
    if controller == "npgmv":  # the scenario's own design is the first trial
        c = base_config.controller
        kd, kp = float(np.max(c.kd)), float(np.max(c.kp))
        extra = {"delay_extra": 0} if design else {}
        if design:  # and before it, the closed-form guess for the [uncertainty] set
            study.enqueue_trial({**first_guess(base_config), "delay_extra": 1})
        if c.bandwidth_rad_s is None and 2.0 <= kd <= 500 and 1.0 <= kp / kd <= 500:
            study.enqueue_trial(
                {
                    "controller.kd": kd,
                    "kp_over_kd": kp / kd,
                    "controller.rho": min(max(c.rho, 1e-4), 10.0),
                    "controller.horizon": min(c.horizon, 20),
                    "controller.lam": min(c.lam, 0.5),
                    "estimator.accel_noise_std": 10.0,
                    "filtered_derivative": False,
                    "disturbance_model": False,
                    **extra,
                }
            )
    results: list[dict] = []
    t0 = time.perf_counter()
    summary = functools.partial(
        _result,
        spec,
        overrides,
        source,
        flat,
        controller,
        objective,
        samples,
        min_delay_margin,
        min_inertia_margin,
        seed,
        results,  # filled by the trials: the summary is of those done when it is made
        t0,
    )
    # where the search's time goes (s): starting the dispatcher, Optuna's asks and tells, and
    # the batches of trials on the dispatcher (`map`: the trials, Dask's round trips, the wait
    # for a batch's slowest trial)
    clock = {"start_s": 0.0, "optuna_s": 0.0, "dispatch_s": 0.0, "batches": 0}
    try:
        t_start = time.perf_counter()
        with Dispatcher(workers, scheduler, serial) as dispatcher:
            clock["start_s"] = time.perf_counter() - t_start
            _trials(
                dispatcher,
                study,
                results,
                trials,
                batch,
                controller,
                flat,
                source,
                objective,
                samples,
                min_delay_margin,
                base_config,
                min_inertia_margin,
                progress,
                design,
                clock,
            )
    except KeyboardInterrupt as exc:  # SIGTERM too (the CLI's subclass): the best so far kept
        exc.result = summary(interrupted=True)  # type: ignore[attr-defined]
        raise
    result = summary(interrupted=False)
    result["timing"] = clock
    if say:
        say(
            f"tune: {len(results)} trials in {result['wall_s']:.1f} s, "
            f"{sum(r['feasible'] for r in results)} feasible"
        )
    return result


def _trials(
    dispatcher: Dispatcher,
    study: Any,
    results: list[dict],
    trials: int,
    batch: int,
    controller: str,
    flat: dict[str, Any],
    source: Path,
    objective: str,
    samples: list[dict[str, Any]],
    min_delay_margin: int,
    base_config: Config,
    min_inertia_margin: float,
    progress: Callable[[int, int], None] | None,
    design: bool = False,
    clock: dict[str, Any] | None = None,
) -> None:
    """Ask, evaluate and tell the trials batch by batch, appending each result to `results`
    (so that what was told survives an interruption); the seconds spent in Optuna and on the
    dispatcher added up in `clock`."""
    clock = {"optuna_s": 0.0, "dispatch_s": 0.0, "batches": 0} if clock is None else clock
    while len(results) < trials:
        t_ask = time.perf_counter()
        asked = [study.ask() for _ in range(min(batch, trials - len(results)))]
        tasks = [
            {
                "number": t.number,
                "params": suggest(t, controller, base_config.plant.delay, design),
                "flat": flat,
                "source": str(source),
                "controller": controller,
                "objective": objective,
                "robust": samples,
                "min_delay_margin": min_delay_margin,
                "controller_delay": base_config.controller.delay,
                "min_inertia_margin": min_inertia_margin,
                # `design` scores a trial on the plant as the set describes it: with the set's
                # measurement noise when the scenario's plant has none (a design that tracks a
                # noise-free plant to 1e-6 rad may chatter and saturate on a real encoder)
                "scored_meas_noise_std": (
                    base_config.uncertainty.meas_noise_std
                    if design and base_config.plant.meas_noise_std == 0
                    else 0.0
                ),
            }
            for t in asked
        ]
        clock["optuna_s"] += time.perf_counter() - t_ask
        t_map = time.perf_counter()
        done = dispatcher.map(evaluate_trial, tasks)
        clock["dispatch_s"] += time.perf_counter() - t_map
        clock["batches"] += 1
        t_tell = time.perf_counter()
        for trial, result in zip(asked, done):
            study.tell(trial, result["value"])
            results.append(result)
        clock["optuna_s"] += time.perf_counter() - t_tell
        if progress:
            progress(len(results), trials)


def _result(
    spec: str,
    overrides: Sequence[str],
    source: Path,
    flat: dict[str, Any],
    controller: str,
    objective: str,
    samples: list[dict[str, Any]],
    min_delay_margin: int,
    min_inertia_margin: float,
    seed: int,
    results: list[dict],
    t0: float,
    interrupted: bool,
) -> dict:
    """The JSON-ready result of the trials told so far."""
    feasible = [r for r in results if r["feasible"]]
    best = min(feasible, key=lambda r: r["value"]) if feasible else None
    front = []
    for level in range(0, 4):
        ok = [r for r in feasible if (r["margins"]["delay_margin"] or 0) >= level]
        if ok:
            b = min(ok, key=lambda r: r["value"])
            front.append(
                {
                    "delay_margin": level,
                    "value": b["value"],
                    "number": b["number"],
                    "params": b["params"],
                }
            )
    return {
        "scenario": spec,
        "overrides": list(overrides),
        "source": str(source),
        "flat": flat,
        "controller": controller,
        "objective": objective,
        "robust_samples": samples,
        "min_delay_margin": min_delay_margin,
        "min_inertia_margin": min_inertia_margin,
        "seed": seed,
        "trials": results,
        "best": best,
        "front": front,
        "interrupted": interrupted,
        "wall_s": time.perf_counter() - t0,
    }


def _fmt_params(params: dict) -> str:
    return ", ".join(
        f"{k.split('.')[-1]}={v:.4g}" if isinstance(v, float) else f"{k.split('.')[-1]}={v}"
        for k, v in params.items()
    )


def format_result(result: dict) -> str:
    lines = []
    unit = result.get("score_unit", "rad")
    best = result["best"]
    if best is None:
        lines.append(
            "no feasible design found: raise --trials, or relax --min-delay-margin / "
            "--min-inertia-margin"
        )
    else:
        m = best["margins"]
        lines.append(
            f"best ({result['controller']}, trial {best['number']}): score "
            f"{best['value']:.4g} {unit}, predicted delay margin {m['delay_margin']} "
            f"samples, inertia margin [{m['inertia_margin'][0]:.3g}, "
            f"{m['inertia_margin'][1]:.3g}], pole radius {m['pole_radius']:.4f}, robust "
            f"radius {m.get('robust_radius', float('nan')):.4f} over the [uncertainty] set"
        )
        lines.append(f"  {_fmt_params(best['params'])}")
    lines.append("trade-off: the best score among the feasible trials reaching each delay margin")
    lines.append(f"{'delay margin':>12s} {f'score [{unit}]':>12s}  design")
    for f in result["front"]:
        lines.append(f"{f['delay_margin']:>12d} {f['value']:12.4g}  {_fmt_params(f['params'])}")
    ranked = sorted([r for r in result["trials"] if r["feasible"]], key=lambda r: r["value"])[:8]
    if ranked:
        lines.append("best trials:")
        for r in ranked:
            m = r["margins"]
            lines.append(
                f"  #{r['number']:<4d} score {r['value']:.4g}  delay margin "
                f"{m['delay_margin']}  radius {m['pole_radius']:.4f}  "
                f"{_fmt_params(r['params'])}"
            )
    return "\n".join(lines)


def _plain(value: Any) -> Any:
    """A value as TOML can hold it: NumPy scalars as Python ones, tuples as lists."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _scenario_toml(
    flat: dict[str, Any],
    params: dict[str, Any],
    controller: str,
    scenario: str,
    source: Path,
    final: Path,
) -> str:
    """The TOML body of a tuned scenario: the scenario's keys with `params`, file paths made
    relative to the new file's folder (`final`) where they would not resolve from it as given
    (absolute only where no relative path exists, another drive)."""
    import os

    flat = dict(flat)
    for key, value in params.items():
        apply_override(flat, key, value)
    flat["controller.type"] = controller
    flat["controller.design"] = "given"  # the tuned design, not a default picked at run time
    flat["name"] = final.stem
    flat["description"] = (
        f"{controller} tuned from {scenario} by npgmv-robotics tune (see the comment above)"
    )
    here = final.resolve().parent
    for key in ("robot.urdf", "trajectory.file"):
        if key in flat:
            raw = Path(flat[key])
            if (
                not raw.is_absolute()
                and not (here / raw).is_file()
                and not (DATA_DIR / raw).is_file()
                and not (PROJECT_ROOT / raw).is_file()
            ):
                found = (source.parent / raw).resolve()
                try:
                    flat[key] = Path(os.path.relpath(found, here)).as_posix()
                except ValueError:  # no relative path between them (Windows, another drive)
                    flat[key] = str(found)
    document: dict[str, Any] = {}
    for key, value in sorted(flat.items(), key=lambda item: "." in item[0]):
        *sections, name = key.split(".")
        table = document
        for section in sections:  # the top-level keys first, then one table per section
            table = table.setdefault(section, {})
        table[name] = _plain(value)
    try:
        return tomli_w.dumps(document)
    except (TypeError, ValueError) as exc:
        raise ConfigError("--out", f"cannot write the scenario as TOML: {one_line(exc)}") from None


def check_scenario_writable(
    scenario: str, flat: dict[str, Any], source: Path, controller: str, out: str
) -> None:
    """Before any trial: the scenario, with a design of the kind the search suggests, can be
    written as TOML into `out`'s folder and read back as a valid scenario (else one ConfigError
    naming --out), so that a long search does not end on a file it cannot write. The trial
    file is removed."""
    import contextlib
    import os
    import tempfile

    params: dict[str, Any] = (
        {"controller.kp": 100.0, "controller.kd": 10.0}
        if controller == "computed_torque"
        else {
            "controller.rho": 1.0,
            "controller.horizon": 1,
            "controller.kd": 10.0,
            "controller.kp": 100.0,
            "controller.lam": 0.0,
            "estimator.accel_noise_std": 10.0,
            "controller.derivative_filter_s": 0.0,
            "estimator.disturbance_std": 0.0,
        }
    )
    final = Path(out)
    text = _scenario_toml(flat, params, controller, scenario, source, final)
    try:
        fd, trial = tempfile.mkstemp(
            prefix=f".{final.stem}.", suffix=".check.toml", dir=final.resolve().parent
        )
    except OSError as exc:
        raise ConfigError("--out", f"cannot write {out!r}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        validate(*load_flat(trial))
    except OSError as exc:
        raise ConfigError("--out", f"cannot write {out!r}: {exc.strerror or exc}") from None
    except ConfigError as exc:
        raise ConfigError(
            "--out", f"the tuned scenario would not read back: {one_line(exc)}"
        ) from None
    finally:
        with contextlib.suppress(OSError):
            os.remove(trial)


def write_scenario(result: dict, path: str, final_path: str | None = None) -> None:
    """The best design as a runnable scenario: the scenario's keys with the tuned values, file
    paths made absolute where they would not resolve from the new file's folder, and a comment
    saying what the design achieved (written with tomli-w)."""
    best = result["best"]
    final = Path(final_path or path)
    text = _scenario_toml(
        result["flat"],
        best["params"],
        result["controller"],
        result["scenario"],
        Path(result["source"]),
        final,
    )
    m = best["margins"]
    header = [
        f"# tuned by `npgmv-robotics {result.get('command', 'tune')} {result['scenario']}` "
        f"({result['controller']}, seed {result['seed']}, {len(result['trials'])} trials, "
        f"objective {result['objective']}"
        + (", interrupted: the best so far" if result.get("interrupted") else "")
        + ")",
        f"# nominal RMS error (largest joint) {best['nominal_rms_max_rad']:.3e} rad; "
        f"predicted: pole radius {m['pole_radius']:.4f}, delay margin {m['delay_margin']} "
        f"samples of unmodelled actuation delay, inertia margin (alpha on H^-1) "
        f"[{m['inertia_margin'][0]:.3g}, {m['inertia_margin'][1]:.3g}]",
    ]
    u = result.get("uncertainty")
    if u is not None and m.get("robust_radius") is not None:
        header.append(
            f"# certified for the [uncertainty] set: unmodelled delay 0-{u['delay_samples']} "
            f"samples, mass x[{u['mass_scale'][0]:g}, {u['mass_scale'][1]:g}], payload "
            f"0-{u['payload_kg']:.3g} kg, friction x[{u['friction_scale'][0]:g}, "
            f"{u['friction_scale'][1]:g}] all at once: robust pole radius "
            f"{m['robust_radius']:.4f} (worst at {m['robust_corner']})"
        )
    heavy = result.get("heaviest_corner")
    seeded = len(result["robust_samples"]) - (1 if heavy else 0)
    if best.get("robust_worst") is not None:
        scored = (
            [
                f"{seeded} seeded model errors (mass scale 0.8-1.2, payload 0-1 kg, 0-1 "
                "sample of delay)"
            ]
            if seeded
            else []
        )
        if heavy:
            scored.append(
                f"the set's heaviest corner (mass x{heavy['plant.mass_scale']:g}, payload "
                f"{heavy['plant.payload_kg']:.3g} kg, plant delay {heavy['plant.delay']})"
            )
        header.append(
            f"# worst of the nominal plant and {' and '.join(scored)}: {best['robust_worst']:.3e}"
        )
    Path(path).write_text("\n".join(header) + "\n" + text)


def design_command(result: dict) -> str:
    """The command line that makes `result` again (for the comment of a kept design): the
    scenario, its overrides (quoted for a POSIX shell) and every option that differs from its
    default."""
    import shlex

    parts = ["npgmv-robotics", result["command"], shlex.quote(result["scenario"])]
    parts += [f"--set {shlex.quote(o)}" for o in result["overrides"]]
    parts += [f"--trials {len(result['trials'])}", f"--seed {result['seed']}"]
    defaults = {
        "controller": "npgmv",
        "objective": "rms",
        "robust": 0,
        "min_delay_margin": 0,
        "min_inertia_margin": 1.25,
        "batch": 4,
    }
    for name, value in result.get("options", {}).items():
        if value != defaults.get(name):
            parts.append(f"--{name.replace('_', '-')} {value}")
    return " ".join(parts)


def cache_design(
    result: dict, directory: str | Path | None = None, stem: str | None = None
) -> Path:
    """Keep the best NPGMV design of a `design` run for the robust default of this arm
    (analysis/design_cache.py), in `directory` (default: the user's cache); returns the file.
    ConfigError (on --cache) when there is nothing to keep."""
    from npgmv_robotics.analysis.design_cache import (
        DESIGN_VALUE_KEYS,
        design_key,
        store_design,
        user_cache_dir,
    )

    best = result["best"]
    if result["controller"] != "npgmv":
        raise ConfigError("--cache", "keeps NPGMV designs only (the robust default's)")
    if best is None:
        raise ConfigError("--cache", "no feasible design to keep")
    config = validate(result["flat"], Path(result["source"]))
    setup = Setup.from_config(config)
    key = design_key(config, setup.robot.urdf_path)
    if key is None:
        raise ConfigError("--cache", f"{setup.robot.name} was not loaded from a URDF file")
    values = {k: best["params"].get(k, config.get(k)) for k in DESIGN_VALUE_KEYS}
    return store_design(
        user_cache_dir() if directory is None else directory,
        key,
        setup.robot.name,
        values,
        score_rad=best["value"],
        robust_radius=best["margins"]["robust_radius"],
        command=design_command(result),
        file_stem=stem,
    )
