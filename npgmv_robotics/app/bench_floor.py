"""The bench's rows for what a user waits for around the step (issue 22): the closed loop's own
cost, and the command line's start-up.

* `loop_rows`: on one arm, for each plant engine, one closed loop of NPGMV N = 10, and from
  that one run the median sample (`SimulationResult.sample_time_s`: from the end of one
  `plant.apply` to the end of the next, so the step, the apply and everything the loop does
  between them), the median controller step and the median `plant.apply`. The ratio
  sample / (step + apply) is what the loop adds to the two parts it cannot avoid; the target is
  at most LOOP_RATIO_LIMIT.
* `startup_row`: `npgmv-robotics run paper-two-link` started as a user starts it (a fresh
  interpreter), the time from the start of the process to its first sample (the first progress
  line on stderr, printed once the first sample's `plant.apply` returned), beside the time a
  fresh interpreter takes for `import pinocchio, scipy`, each started in turn; and the plotting
  modules a run without --plot has imported when it ends (none is the target). The ratio
  target is at most STARTUP_RATIO_LIMIT. Beside it, the floor the run cannot go below:
  `import pinocchio, scipy.linalg` (FLOOR_CODE; the step calls SciPy's BLAS and LAPACK
  wrappers, and importing scipy.linalg pulls SciPy's array-API shim, which clones numpy and so
  imports numpy.f2py and numpy.ma: about 1.5x the basis on its own, which `import scipy`,
  lazy, does not pay). Every start runs with Python's bytecode cache on, as a user's does (this
  machine sets PYTHONDONTWRITEBYTECODE, so an editable install would otherwise compile the
  package at every start); the one unmeasured start of each command writes it.

* `analysis_row`: `analysis.closed_loop.analyze` of the arm's NPGMV design (the margins worst over
  the poses and the robust margins over the [uncertainty] set), timed, beside the eigenvalue
  problems that analysis solved, recorded once and solved again in one stacked
  `np.linalg.eigvals` call per matrix size (one BLAS thread, as analyze): the ratio is what the
  analysis costs beyond the eigenvalues of the closed loops its searches ask for; the target is at
  most ANALYSIS_RATIO_LIMIT.

* `trial_row`: a robust design (`analysis.tune.tune` with design=True, the `design` command's
  search) of a few trials on the local Dask cluster of TRIAL_WORKERS workers, as a user runs it.
  A trial's wall time is what the search spends per trial slot: workers x (the batches on the
  dispatcher + Optuna's asks and tells) / trials; its floor is its simulation plus its analysis,
  timed inside each trial (`evaluate_trial`'s timing) and averaged. The ratio is what a trial
  costs beyond them (building its setups, Dask's round trips, the wait for a batch's slowest
  trial, Optuna); the target is at most TRIAL_RATIO_LIMIT. Beside it, Dask's overhead per task:
  the round trip of an empty task on a local cluster of the same size (median of
  TASK_ROUND_TRIPS).

These are ratios measured side by side in one bench run, so they compare across machines; the
absolute times swing with the load on the machine.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

from npgmv_robotics.errors import ConfigError, RunStopped, one_line
from npgmv_robotics.loop.simulate import simulate
from npgmv_robotics.scenario.setup import Setup, build_controller, build_plant

__all__ = [
    "LOOP_ENGINES",
    "LOOP_HORIZON",
    "LOOP_RATIO_LIMIT",
    "STARTUP_RATIO_LIMIT",
    "STARTUP_SCENARIO",
    "PLOTTING_MODULES",
    "ANALYSIS_RATIO_LIMIT",
    "ANALYSIS_ROBOTS",
    "analysis_row",
    "trial_row",
    "TRIAL_RATIO_LIMIT",
    "TRIAL_SCENARIOS",
    "TRIAL_WORKERS",
    "loop_rows",
    "startup_row",
    "floor_targets",
    "floor_text",
    "floor_markdown",
]

LOOP_ENGINES = ("mujoco", "rk4")
LOOP_HORIZON = 10
LOOP_RATIO_LIMIT = 1.3
STARTUP_RATIO_LIMIT = 1.5
ANALYSIS_RATIO_LIMIT = 3.0
ANALYSIS_ROBOTS = ("panda", "two_link")  # the bench arms whose design's analysis is timed
STARTUP_SCENARIO = "paper-two-link"
TRIAL_RATIO_LIMIT = 1.5
TRIAL_WORKERS = 2
TASK_ROUND_TRIPS = 20
# the bench arms whose robust design's trials are timed: the scenario, its overrides and the
# trials of a full and a quick bench (whole batches of tune's default 4)
TRIAL_SCENARIOS: dict[str, tuple[str, tuple[str, ...], tuple[int, int]]] = {
    "panda": ("arm", ("robot.model=panda",), (16, 8)),
    "two_link": ("paper-two-link", (), (16, 8)),
}
BASELINE_CODE = "import pinocchio, scipy"
FLOOR_CODE = "import pinocchio, scipy.linalg"
# what "imports no plotting library" looks for in sys.modules after a run without --plot
PLOTTING_MODULES = ("matplotlib", "meshcat", "plotly", "PIL")
# stderr_progress's line (loop/simulate.py): "<label> [####....] 25%"
_PROGRESS = re.compile(r"\[[#.]{20}\]\s+\d+%")
_RUN_TIMEOUT_S = 600.0

Say = Callable[[str], None]


def loop_rows(name: str, setup: Setup, say: Say | None = None) -> list[dict]:
    """One row per plant engine (LOOP_ENGINES) on the bench arm `name`: its closed loop with
    NPGMV N = LOOP_HORIZON on `setup`'s reference and loop options, and the medians of that one
    run (µs): sample, step, apply, and sample / (step + apply). A plant or run that fails is a
    row with its error."""
    say = say or (lambda _msg: None)
    rows = []
    for engine in LOOP_ENGINES:
        row: dict = {
            "robot": name,
            "engine": engine,
            "controller": f"NPGMV N={LOOP_HORIZON}",
            "samples": 0,
            "sample_us_median": None,
            "step_us_median": None,
            "apply_us_median": None,
            "ratio": None,
            "error": None,
        }
        try:
            config = setup.config.with_values(**{"plant.engine": engine})
            plant = build_plant(config, setup.plant_robot)
            controller = build_controller(config, setup.robot, "npgmv", LOOP_HORIZON)
            result = simulate(plant, controller, setup.reference, setup.loop)
        except (ConfigError, RunStopped) as exc:
            row["error"] = one_line(exc)
            say(f"{name}: {engine} loop skipped: {row['error']}")
            rows.append(row)
            continue
        assert result.sample_time_s is not None and result.plant_time_s is not None
        sample = float(np.median(result.sample_time_s))
        step = float(np.median(result.step_time_s))
        apply = float(np.median(result.plant_time_s))
        row.update(
            samples=len(result.t),
            sample_us_median=sample * 1e6,
            step_us_median=step * 1e6,
            apply_us_median=apply * 1e6,
            ratio=sample / (step + apply),
        )
        say(
            f"{name}: {engine} loop: sample {sample * 1e6:.1f} us, step {step * 1e6:.1f} us, "
            f"apply {apply * 1e6:.1f} us: {row['ratio']:.2f} x (step + apply)"
        )
        rows.append(row)
    return rows


def _eigen_problems(run: Callable[[], object]) -> list[np.ndarray]:
    """The matrices `run()` hands np.linalg.eigvals and np.linalg.eig (copies), in order."""
    recorded: list[np.ndarray] = []
    eigvals, eig = np.linalg.eigvals, np.linalg.eig

    def eigvals_recorded(a):
        recorded.append(np.array(a))
        return eigvals(a)

    def eig_recorded(a):
        recorded.append(np.array(a))
        return eig(a)

    np.linalg.eigvals, np.linalg.eig = eigvals_recorded, eig_recorded
    try:
        run()
    finally:
        np.linalg.eigvals, np.linalg.eig = eigvals, eig
    return recorded


def analysis_row(name: str, setup: Setup, repeats: int = 3, say: Say | None = None) -> dict:
    """The analysis of `setup`'s NPGMV design (`analyze(setup, ("npgmv",))`) on bench arm `name`:
    the median of `repeats` timed analyses (s) after one untimed, the eigenvalue problems one
    analysis solves (count, largest size) and the median seconds of solving them again stacked by
    size, and analysis / eigenvalues. A design the analysis refuses is a row with its error."""
    from threadpoolctl import threadpool_limits

    from npgmv_robotics.analysis.closed_loop import analyze

    say = say or (lambda _msg: None)
    row: dict = {
        "robot": name,
        "controller": f"NPGMV N={setup.config.controller.horizon}",
        "repeats": int(repeats),
        "eigen_problems": 0,
        "largest_size": None,
        "analysis_s_median": None,
        "eigvals_s_median": None,
        "ratio": None,
        "error": None,
    }
    try:
        analyze(setup, ("npgmv",))
        # each problem on its own: the analysis hands eigvals stacks of them (analysis/stacked.py)
        matrices = [
            problem
            for m in _eigen_problems(lambda: analyze(setup, ("npgmv",)))
            for problem in m.reshape(-1, *m.shape[-2:])
        ]
        stacks: dict[tuple[int, ...], list[np.ndarray]] = {}
        for m in matrices:
            stacks.setdefault(m.shape, []).append(m)
        stacked = [np.stack(group) for group in stacks.values()]
        analyses, solves = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            analyze(setup, ("npgmv",))
            analyses.append(time.perf_counter() - t0)
            with threadpool_limits(limits=1):
                t0 = time.perf_counter()
                for stack in stacked:
                    np.linalg.eigvals(stack)
                solves.append(time.perf_counter() - t0)
    except (ConfigError, RunStopped) as exc:
        row["error"] = one_line(exc)
        say(f"{name}: analysis skipped: {row['error']}")
        return row
    analysis, solve = float(np.median(analyses)), float(np.median(solves))
    row.update(
        eigen_problems=len(matrices),
        largest_size=max((m.shape[0] for m in matrices), default=0),
        analysis_s_median=analysis,
        eigvals_s_median=solve,
        ratio=analysis / solve if solve > 0 else None,
    )
    say(
        f"{name}: analysis {analysis:.3f} s, its {len(matrices)} eigenvalue problems stacked "
        f"{solve:.3f} s: {row['ratio']:.2f} x"
    )
    return row


def _empty_task(index: int) -> int:
    """The task whose round trip is Dask's overhead (module level: pickled by reference)."""
    return index


def task_round_trip_s(workers: int = TRIAL_WORKERS, repeats: int = TASK_ROUND_TRIPS) -> float:
    """The median seconds of one empty task's round trip (`Dispatcher.map` of one task, submit
    to result) on a local Dask cluster of `workers` workers, after one untimed."""
    from npgmv_robotics.analysis.sweep import Dispatcher

    with Dispatcher(workers) as dispatcher:
        dispatcher.map(_empty_task, list(range(workers)))
        times = []
        for i in range(repeats):
            t0 = time.perf_counter()
            dispatcher.map(_empty_task, [i])
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def trial_row(name: str, quick: bool = False, say: Say | None = None) -> dict:
    """A robust design of bench arm `name` (TRIAL_SCENARIOS: its scenario and trial count) on a
    local cluster of TRIAL_WORKERS, through `tune(..., design=True)`: the search's wall time
    spent on the trials (the dispatcher's batches and Optuna, s), a trial's wall time (workers x
    that / trials), the means over its trials of their simulation, analysis and setup building
    (s), the ratio trial / (simulation + analysis), the cluster's start (s) and an empty task's
    round trip on a cluster of the same size (s). A search that cannot run is a row with its
    error."""
    say = say or (lambda _msg: None)
    scenario, overrides, counts = TRIAL_SCENARIOS[name]
    trials = counts[1 if quick else 0]
    row: dict = {
        "robot": name,
        "scenario": scenario + "".join(f" --set {o}" for o in overrides),
        "trials": trials,
        "workers": TRIAL_WORKERS,
        "batches": None,
        "search_s": None,
        "trial_s": None,
        "sim_s_mean": None,
        "analysis_s_mean": None,
        "build_s_mean": None,
        "optuna_s": None,
        "start_s": None,
        "ratio": None,
        "task_round_trip_s": None,
        "error": None,
    }
    say(f"{name}: a robust design of {trials} trials on {TRIAL_WORKERS} Dask workers")
    try:
        from npgmv_robotics.analysis.tune import tune

        result = tune(scenario, list(overrides), trials=trials, workers=TRIAL_WORKERS, design=True)
        row["task_round_trip_s"] = task_round_trip_s(TRIAL_WORKERS)
    # RuntimeError: a local cluster that did not start ("Nanny failed to start")
    except (ImportError, ConfigError, RunStopped, RuntimeError, OSError) as exc:
        row["error"] = one_line(exc)
        say(f"{name}: trial timing skipped: {row['error']}")
        return row
    clock, done = result["timing"], result["trials"]
    search = clock["dispatch_s"] + clock["optuna_s"]
    timing = [r["timing"] for r in done]
    sim = float(np.mean([t["sim_s"] for t in timing]))
    analysis = float(np.mean([t["analysis_s"] for t in timing]))
    trial = TRIAL_WORKERS * search / len(done)
    row.update(
        batches=clock["batches"],
        search_s=search,
        trial_s=trial,
        sim_s_mean=sim,
        analysis_s_mean=analysis,
        build_s_mean=float(np.mean([t["build_s"] for t in timing])),
        optuna_s=clock["optuna_s"],
        start_s=clock["start_s"],
        ratio=trial / (sim + analysis),
    )
    say(
        f"{name}: trial {trial:.3f} s, its simulation {sim:.3f} s + analysis {analysis:.3f} s: "
        f"{row['ratio']:.2f} x; empty Dask task {row['task_round_trip_s'] * 1e3:.1f} ms"
    )
    return row


def _user_env() -> dict[str, str]:
    """This process's environment with Python's bytecode cache on, as a user's start has it."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _first_sample_s(command: list[str]) -> tuple[float | None, float, str]:
    """(seconds from the start of `command` to its first progress line on stderr or None, the
    seconds it ran, the end of its stderr)."""
    t0 = time.perf_counter()
    with subprocess.Popen(
        command,
        env=_user_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    ) as proc:
        first: float | None = None
        tail: list[str] = []
        assert proc.stderr is not None
        for line in proc.stderr:
            if first is None and _PROGRESS.search(line):
                first = time.perf_counter() - t0
            tail = (tail + [line.rstrip()])[-3:]
        proc.wait(_RUN_TIMEOUT_S)
    return first, time.perf_counter() - t0, " | ".join(tail)


def _wall_s(command: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(
        command, env=_user_env(), stdin=subprocess.DEVNULL, check=True, timeout=_RUN_TIMEOUT_S
    )
    return time.perf_counter() - t0


def plotting_modules_after_run(scenario: str = STARTUP_SCENARIO) -> list[str]:
    """The PLOTTING_MODULES that `npgmv-robotics run <scenario> --quiet` (no --plot) has
    imported when it ends, in a fresh interpreter."""
    code = (
        "import contextlib, io, json, sys\n"
        "from npgmv_robotics.app.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = main(['run', {scenario!r}, '--quiet'])\n"
        f"loaded = [m for m in {PLOTTING_MODULES!r} if m in sys.modules]\n"
        "print(json.dumps({'code': code, 'loaded': loaded}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        check=True,
        timeout=_RUN_TIMEOUT_S,
    ).stdout
    answer = json.loads(out.strip().splitlines()[-1])
    if answer["code"] != 0:
        raise RuntimeError(f"run {scenario} exited with {answer['code']}")
    return list(answer["loaded"])


def startup_row(repeats: int = 5, say: Say | None = None) -> dict:
    """`npgmv-robotics run STARTUP_SCENARIO` and `python -c BASELINE_CODE`, each started
    `repeats` times in turn with `python -c FLOOR_CODE` (after one unmeasured start of each):
    the median seconds to the run's first sample, of its whole run, of the baseline and of the
    floor, the ratios first sample / baseline and first sample / floor, and the plotting
    modules a run without --plot imported."""
    say = say or (lambda _msg: None)
    run = [sys.executable, "-m", "npgmv_robotics.app.cli", "run", STARTUP_SCENARIO]
    baseline = [sys.executable, "-c", BASELINE_CODE]
    floor = [sys.executable, "-c", FLOOR_CODE]
    row: dict = {
        "scenario": STARTUP_SCENARIO,
        "baseline": BASELINE_CODE,
        "floor": FLOOR_CODE,
        "repeats": int(repeats),
        "baseline_s_median": None,
        "floor_s_median": None,
        "floor_ratio": None,
        "first_sample_s_median": None,
        "run_s_median": None,
        "ratio": None,
        "plotting_imported": None,
        "error": None,
    }
    say(f"start-up: run {STARTUP_SCENARIO} and '{BASELINE_CODE}', {repeats} times each in turn")
    try:
        _wall_s(baseline)  # one unmeasured start of each: disk and bytecode caches warm, as
        _wall_s(floor)  # for a user's second start
        _first_sample_s(run)
        firsts, runs, bases, floors = [], [], [], []
        for _ in range(repeats):
            bases.append(_wall_s(baseline))
            floors.append(_wall_s(floor))
            first, whole, tail = _first_sample_s(run)
            if first is None:
                raise RuntimeError(f"run {STARTUP_SCENARIO} printed no progress line: {tail}")
            firsts.append(first)
            runs.append(whole)
        row["plotting_imported"] = plotting_modules_after_run()
    except (OSError, RuntimeError, subprocess.SubprocessError, ValueError) as exc:
        row["error"] = one_line(exc)
        say(f"start-up skipped: {row['error']}")
        return row
    base, first = float(np.median(bases)), float(np.median(firsts))
    least = float(np.median(floors))
    row.update(
        baseline_s_median=base,
        floor_s_median=least,
        first_sample_s_median=first,
        run_s_median=float(np.median(runs)),
        ratio=first / base,
        floor_ratio=first / least,
    )
    say(
        f"start-up: first sample after {first:.3f} s, '{BASELINE_CODE}' {base:.3f} s: "
        f"{row['ratio']:.2f} x ('{FLOOR_CODE}' {least:.3f} s: {row['floor_ratio']:.2f} x); "
        f"plotting modules imported: {row['plotting_imported'] or 'none'}"
    )
    return row


def floor_targets(report: dict) -> list[dict]:
    """The targets of these rows (docs/benchmarks.md), as bench `_targets` entries."""
    targets = []
    for row in report.get("loop") or []:
        if row["error"] is None:
            targets.append(
                {
                    "target": f"{row['robot']} closed-loop sample / ({row['controller']} step + "
                    f"{row['engine']} plant apply)",
                    "value": row["ratio"],
                    "limit": LOOP_RATIO_LIMIT,
                    "unit": "",
                    "met": row["ratio"] <= LOOP_RATIO_LIMIT,
                    "basis": f"one run, medians of {row['samples']} samples",
                }
            )
    for row in report.get("analysis") or []:
        if row["error"] is None and row["ratio"] is not None:
            targets.append(
                {
                    "target": f"{row['robot']} {row['controller']} analysis (poses, corners) / "
                    "its eigenvalue problems solved stacked",
                    "value": row["ratio"],
                    "limit": ANALYSIS_RATIO_LIMIT,
                    "unit": "",
                    "met": row["ratio"] <= ANALYSIS_RATIO_LIMIT,
                    "basis": f"medians of {row['repeats']}, {row['eigen_problems']} problems up "
                    f"to {row['largest_size']} x {row['largest_size']}",
                }
            )
    for row in report.get("trial") or []:
        if row["error"] is None:
            targets.append(
                {
                    "target": f"{row['robot']} robust design: a trial's wall time / (its "
                    "simulation + its analysis)",
                    "value": row["ratio"],
                    "limit": TRIAL_RATIO_LIMIT,
                    "unit": "",
                    "met": row["ratio"] <= TRIAL_RATIO_LIMIT,
                    "basis": f"{row['trials']} trials on {row['workers']} Dask workers, means; "
                    f"empty task {row['task_round_trip_s'] * 1e3:.1f} ms",
                }
            )
    start = report.get("startup")
    if start and start["error"] is None:
        targets.append(
            {
                "target": f"run {start['scenario']}: time to first sample / '{start['baseline']}'",
                "value": start["ratio"],
                "limit": STARTUP_RATIO_LIMIT,
                "unit": "",
                "met": start["ratio"] <= STARTUP_RATIO_LIMIT,
                "basis": f"fresh interpreters, {start['repeats']} starts each in turn, medians; "
                f"'{start['floor']}' alone is {start['floor_s_median'] / start['baseline_s_median']:.2f} "
                f"x the basis, the run {start['floor_ratio']:.2f} x that",
            }
        )
        plotted = start["plotting_imported"]
        targets.append(
            {
                "target": f"run {start['scenario']} without --plot: plotting modules imported",
                "value": float(len(plotted)),
                "limit": 0.0,
                "unit": "",
                "met": not plotted,
                "basis": f"sys.modules at the end: {', '.join(plotted) or 'none'}",
            }
        )
    return targets


def floor_text(report: dict) -> list[str]:
    """The rows as text lines for `format_table` (empty without them)."""
    lines: list[str] = []
    rows = report.get("loop") or []
    if rows:
        head = (
            f"{'robot':<9} {'plant':<8} {'controller':<12} {'samples':>7} {'sample us':>10} "
            f"{'step us':>8} {'apply us':>9} {'sample/(step+apply)':>20}"
        )
        lines += [
            "",
            "closed loop: medians of one run, sample = the step, the apply and the loop's own work",
            head,
            "-" * len(head),
        ]
        for r in rows:
            if r["error"]:
                lines.append(f"{r['robot']:<9} {r['engine']:<8} skipped: {r['error']}")
                continue
            lines.append(
                f"{r['robot']:<9} {r['engine']:<8} {r['controller']:<12} {r['samples']:7d} "
                f"{r['sample_us_median']:10.1f} {r['step_us_median']:8.1f} "
                f"{r['apply_us_median']:9.1f} {r['ratio']:20.2f}"
            )
    for r in report.get("analysis") or []:
        if r["error"]:
            lines += ["", f"{r['robot']}: analysis skipped: {r['error']}"]
            continue
        lines += [
            "",
            f"analysis of {r['robot']} {r['controller']} (medians of {r['repeats']}): "
            f"{r['analysis_s_median']:.3f} s; its {r['eigen_problems']} eigenvalue problems (up "
            f"to {r['largest_size']} x {r['largest_size']}) stacked {r['eigvals_s_median']:.3f} s; "
            f"ratio {r['ratio']:.2f}",
        ]
    lines += _trial_text(report.get("trial") or [])
    start = report.get("startup")
    if start:
        if start["error"]:
            lines += ["", f"start-up skipped: {start['error']}"]
        else:
            lines += [
                "",
                f"start-up (fresh interpreters, medians of {start['repeats']}): run "
                f"{start['scenario']}: first sample {start['first_sample_s_median']:.3f} s, whole "
                f"run {start['run_s_median']:.3f} s; '{start['baseline']}' "
                f"{start['baseline_s_median']:.3f} s; ratio {start['ratio']:.2f}; "
                f"'{start['floor']}' {start['floor_s_median']:.3f} s, the run "
                f"{start['floor_ratio']:.2f} x that; plotting modules imported without --plot: "
                f"{', '.join(start['plotting_imported']) or 'none'}",
            ]
    return lines


def _trial_text(rows: list[dict]) -> list[str]:
    """The trial rows as text lines (at most 100 columns)."""
    lines: list[str] = []
    if rows:
        lines += [
            "",
            "robust design: trial = workers x search / trials; sim, analysis, build: trials' means",
        ]
    for r in rows:
        if r["error"]:
            lines.append(f"{r['robot']:<9} skipped: {r['error']}")
            continue
        lines.append(
            f"{r['robot']:<9} {r['trials']} trials on {r['workers']} workers: trial "
            f"{r['trial_s']:.3f} s, sim {r['sim_s_mean']:.3f} s + analysis "
            f"{r['analysis_s_mean']:.3f} s: ratio {r['ratio']:.2f}"
        )
        lines.append(
            f"{'':<9} build {r['build_s_mean']:.3f} s, Optuna {r['optuna_s']:.3f} s in all, "
            f"empty Dask task {r['task_round_trip_s'] * 1e3:.1f} ms, cluster start "
            f"{r['start_s']:.2f} s"
        )
    return lines


def floor_markdown(report: dict) -> list[str]:
    """The rows as Markdown for `format_markdown` (empty without them)."""
    lines: list[str] = []
    rows = report.get("loop") or []
    if rows:
        lines += [
            "",
            "| robot | plant | controller | samples | sample median [µs] | step median [µs] "
            "| apply median [µs] | sample / (step + apply) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            if r["error"]:
                lines.append(f"| {r['robot']} | {r['engine']} | skipped: {r['error']} |")
                continue
            lines.append(
                f"| {r['robot']} | {r['engine']} | {r['controller']} | {r['samples']} "
                f"| {r['sample_us_median']:.1f} | {r['step_us_median']:.1f} "
                f"| {r['apply_us_median']:.1f} | {r['ratio']:.2f} |"
            )
    done = [r for r in report.get("analysis") or [] if not r["error"]]
    if done:
        lines += [
            "",
            "| design analysed | analysis median [s] | eigenvalue problems | largest "
            "| stacked eigvals median [s] | analysis / eigvals |",
            "|---|---|---|---|---|---|",
        ]
        for r in done:
            lines.append(
                f"| {r['robot']}, {r['controller']} | {r['analysis_s_median']:.3f} "
                f"| {r['eigen_problems']} | {r['largest_size']} | {r['eigvals_s_median']:.3f} "
                f"| {r['ratio']:.2f} |"
            )
    done = [r for r in report.get("trial") or [] if not r["error"]]
    if done:
        lines += [
            "",
            "| robust design | trials on workers | trial [s] | simulation [s] | analysis [s] "
            "| setups built [s] | trial / (simulation + analysis) | empty Dask task [ms] "
            "| cluster start [s] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in done:
            lines.append(
                f"| `{r['scenario']}` | {r['trials']} on {r['workers']} | {r['trial_s']:.3f} "
                f"| {r['sim_s_mean']:.3f} | {r['analysis_s_mean']:.3f} | {r['build_s_mean']:.3f} "
                f"| {r['ratio']:.2f} | {r['task_round_trip_s'] * 1e3:.1f} | {r['start_s']:.2f} |"
            )
    start = report.get("startup")
    if start and not start["error"]:
        lines += [
            "",
            "| start-up (medians of fresh interpreters) | seconds |",
            "|---|---|",
            f"| `{start['baseline']}` | {start['baseline_s_median']:.3f} |",
            f"| `run {start['scenario']}`: first sample | {start['first_sample_s_median']:.3f} |",
            f"| `run {start['scenario']}`: whole run | {start['run_s_median']:.3f} |",
            f"| ratio first sample / baseline | {start['ratio']:.2f} |",
            f"| `{start['floor']}` (what the run cannot avoid) | {start['floor_s_median']:.3f} |",
            f"| ratio first sample / that | {start['floor_ratio']:.2f} |",
        ]
    return lines
