"""The npgmv-robotics command: run one scenario, or compare PD with NPGMV over horizons."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import traceback
import warnings
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

# only the standard library and errors.py at import: the heavy modules (NumPy, Pinocchio) are
# imported inside main, under its signal handlers, so that a Ctrl-C while they load is one line
from npgmv_robotics.app.signals import (
    Terminated,
    signals_deferred,
    signals_ignored,
    signals_raise,
    what_was_kept,
)
from npgmv_robotics.errors import (
    BadArgument,
    ConfigError,
    DependencyError,
    RunStopped,
    notes,
    notify,
    one_line,
)

if TYPE_CHECKING:
    from npgmv_robotics.arm.robot import Robot
    from npgmv_robotics.scenario.setup import Setup


DEBUG_HELP = "on an error, print the full traceback before the one-line message"


def _parser() -> argparse.ArgumentParser:
    from npgmv_robotics.app.arguments import scenario_arguments

    parser = argparse.ArgumentParser(
        prog="npgmv-robotics",
        description="Nonlinear Predictive GMV control (Grimble & Majecki) on Pinocchio arms.",
    )
    from npgmv_robotics import __version__

    parser.add_argument("--version", action="version", version=f"npgmv-robotics {__version__}")
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        scenario_arguments(p)
        p.add_argument("--json", action="store_true", help="print the metrics as JSON")
        p.add_argument("--plot", metavar="FILE.png", help="save a plot")
        p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
        p.add_argument(
            "--html",
            metavar="FILE.html",
            help="write a self-contained meshcat "
            "animation (the arm, the reference as a ghost, the end-effector path)",
        )

    from npgmv_robotics.app.run_files import add_out_argument, add_plot_parser

    run = sub.add_parser("run", help="simulate one controller on a scenario")
    common(run)
    add_out_argument(run)
    run.add_argument(
        "--meshcat",
        action="store_true",
        help="play the motion in a live meshcat "
        "viewer after the run (prints its URL); on a terminal the viewer stays open "
        "until Enter, otherwise the process waits for the playback to end (about "
        "the run's duration) and exits, closing the viewer",
    )
    run.add_argument(
        "--realtime",
        action="store_true",
        help="pace the loop to wall-clock time, "
        "one sample every Ts (a dry run of a robot driver), and print its timing on "
        "stderr: period and compute time (median, p99, max), deadline misses",
    )
    compare = sub.add_parser("compare", help="PD and NPGMV at several horizons, same reference")
    common(compare)
    add_out_argument(compare)
    compare.add_argument(
        "--horizons",
        type=int,
        nargs="+",
        default=[0, 1, 5, 10, 20],
        metavar="N",
        help="prediction horizons N (default: 0 1 5 10 20)",
    )
    compare.add_argument(
        "--html-run",
        metavar="pd|N",
        help="the run --html animates: pd or a "
        "horizon N (default: the longest horizon); said on stderr",
    )
    bench = sub.add_parser(
        "bench",
        help="step time and tracking against PD, computed torque "
        "and crocoddyl NMPC, side by side in one run",
    )
    bench.add_argument("--quick", action="store_true", help="a short smoke run")
    bench.add_argument("--json", action="store_true", help="print the report as JSON")
    bench.add_argument(
        "--markdown",
        action="store_true",
        help="print the report as the Markdown tables of docs/benchmarks.md",
    )
    bench.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    bench.add_argument(
        "--franka",
        metavar="ADDRESS",
        help="add a row: NPGMV (robust default) on the Franka at ADDRESS through libfranka",
    )
    bench.add_argument(
        "--franka-set",
        dest="franka_overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the Franka row's arm scenario (repeatable)",
    )
    analyze = sub.add_parser(
        "analyze",
        help="closed-loop stability margins of NPGMV, PD and "
        "computed torque on the scenario's plant, worst over poses",
    )
    scenario_arguments(analyze, "override a config key (repeatable)")
    analyze.add_argument("--json", action="store_true", help="print the margins as JSON")
    analyze.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    analyze.add_argument(
        "--plot", metavar="FILE.png", help="save the poles and the margins along the reference"
    )
    for flag, what in FREQUENCY_PLOTS.items():  # app/frequency_plots.py (python-control)
        analyze.add_argument(f"--{flag}", metavar="FILE.png", help=f"save {what}")
    analyze.add_argument(
        "--no-frequency",
        action="store_true",
        help="the time-domain margins only (pole radius, delay, inertia, the robust set): "
        "without the frequency-domain ones, most of analyze's time on a 7-joint arm",
    )
    from npgmv_robotics.app.sweep_commands import (
        add_design_parser,
        add_sweep_parser,
        add_tune_parser,
    )

    add_sweep_parser(sub)
    add_tune_parser(sub)
    add_design_parser(sub)
    add_plot_parser(sub)
    robots = sub.add_parser("robots", help="the arm models it knows, with sizes and limits")
    robots.add_argument("--json", action="store_true", help="print the list as JSON")
    from npgmv_robotics.app.help_format import DefaultsHelpFormatter

    for command in sub.choices.values():  # --debug before or after the command's name
        command.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP
        )
        command.formatter_class = DefaultsHelpFormatter  # --help says the defaults
    return parser


def _robots(args) -> int:
    from npgmv_robotics.arm.robot import KNOWN_MODELS, MODEL_ALIASES, Robot

    rows = []
    for name in KNOWN_MODELS:
        try:
            info = Robot.from_example_robot_data(name).describe()
        except ConfigError as exc:
            info = {"name": name, "error": str(exc)}
        if name in MODEL_ALIASES:
            info["note"] = (
                f"loads {MODEL_ALIASES[name]} (example-robot-data's {name} is the UR5 file)"
            )
        rows.append(info)
    if args.json:
        print(json.dumps(rows))
        return 0
    from npgmv_robotics.app.text_width import fit_line

    print(f"{'model':28s} {'nq':>3s} {'nv':>3s} {'joints':>6s}  {'limits':9s} notes")
    for r in rows:
        if "error" in r:
            print("\n".join(fit_line(f"{r['name']:28s} {r['error']}")))
            continue
        notes = []
        if r["locked"]:
            notes.append("locked: " + ", ".join(r["locked"]))
        if r["continuous"]:
            notes.append(f"{r['continuous']} continuous")
        if r["missing_limits"]:
            notes.append("no effort/velocity limit: " + ", ".join(r["missing_limits"]))
        if r["gravity_overload"]:
            notes.append("cannot hold its reference pose: " + "; ".join(r["gravity_overload"]))
        if "note" in r:
            notes.append(r["note"])
        line = (
            f"{r['name']:28s} {r['nq']:3d} {r['nv']:3d} {r['joints']:6d}  "
            f"{'complete' if r['limits_complete'] else 'partial':9s} {'; '.join(notes)}"
        )
        print("\n".join(fit_line(line)))
    return 0


def _bench(args) -> int:
    from npgmv_robotics.app.bench import format_markdown, format_table, run_bench

    say = (
        None if (args.quiet or args.json) else (lambda msg: print(msg, file=sys.stderr, flush=True))
    )
    report = run_bench(
        quick=args.quick,
        progress=say,
        franka=args.franka,
        franka_overrides=args.franka_overrides,
    )
    if args.json:
        print(json.dumps(report))
    else:
        print(format_markdown(report) if args.markdown else format_table(report))
    return 0


def _check_outputs(args) -> None:
    """Every output path checked before the work that fills it."""
    from npgmv_robotics.app.outputs import check_output, plot_formats

    if getattr(args, "plot", None) is not None:
        check_output(args.plot, "--plot", plot_formats())
    if getattr(args, "html", None) is not None:
        check_output(args.html, "--html", (".html", ".htm"))
    for flag in FREQUENCY_PLOTS:
        if getattr(args, flag, None) is not None:
            check_output(getattr(args, flag), f"--{flag}", plot_formats())


def _check_out(args) -> None:
    """run's and compare's --out, checked before any work (app/run_files.py)."""
    from npgmv_robotics.app.run_files import check_out

    check_out(args.out)


def _with_default_design(setup):
    """The setup with the robust default design when the scenario asks for it
    (controller.design = "robust": analysis/default_design.py), said on one line."""
    from npgmv_robotics.analysis.default_design import robust_default

    setup, line = robust_default(setup)
    if line:
        notify(line)
    return setup


def _analyze(args) -> int:
    from npgmv_robotics.analysis.closed_loop import analyze
    from npgmv_robotics.app.margins_table import format_table, plot_margins
    from npgmv_robotics.app.outputs import atomic_output, say_wrote
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup

    _check_outputs(args)
    wanted = [f"--{f}" for f in FREQUENCY_PLOTS if getattr(args, f, None)]
    if args.no_frequency and wanted:
        raise ConfigError(wanted[0], "draws the frequency domain, which --no-frequency skips")
    given = Setup.from_config(load_config(args.config, args.overrides))
    setup = _with_default_design(given)
    from npgmv_robotics.analysis.frequency import available

    # the frequency-domain margins need python-control
    frequency = available() and not args.no_frequency
    if not args.no_frequency:
        _frequency_plots_possible(args, frequency)
    report = analyze(setup, ("npgmv",), frequency=frequency)
    # the baselines on the scenario's weighting, as `run --set controller.type=...` builds them
    report["controllers"] += analyze(given, ("pd", "computed_torque"), frequency=frequency)[
        "controllers"
    ]
    if args.plot:
        with atomic_output(args.plot, "--plot") as tmp:
            plot_margins(report, tmp)
        say_wrote(args.plot, args.quiet or (args.json and not sys.stderr.isatty()))
    from npgmv_robotics.app.text_width import fit

    text = "" if args.json else fit(format_table(report))  # 100 columns (app/text_width.py)
    if not args.no_frequency:
        text = _frequency_domain(args, setup, report, text)
    print(json.dumps(report) if args.json else text)
    return 0


#: analyze's frequency-domain pictures (app/frequency_plots.py): flag -> what it saves
FREQUENCY_PLOTS = {
    "bode": "the Bode plot of each joint's loop at the plant input, margins marked",
    "nyquist": "the Nyquist plot of each joint's loop, with the disk margin's disk",
    "sigma": "the singular values of S and T at the plant input",
}


def _frequency_plots_possible(args, frequency: bool) -> None:
    """A picture of the frequency domain asked for without python-control: one line, before
    the analysis."""
    from npgmv_robotics.analysis.frequency import NEEDS

    wanted = [f for f in FREQUENCY_PLOTS if getattr(args, f, None)]
    if wanted and not frequency:
        raise DependencyError(f"--{wanted[0]}: {NEEDS}")


def _frequency_domain(args, setup, report: dict, text: str) -> str:
    """The frequency-domain margins (python-control) added to analyze's report and table, and
    its pictures; without python-control, one line saying what they need."""
    from npgmv_robotics.analysis.frequency import NEEDS, available

    wanted = [f for f in FREQUENCY_PLOTS if getattr(args, f, None)]
    if not available():
        report["frequency_unavailable"] = NEEDS
        return text + ("\n" if text else "") + NEEDS
    from npgmv_robotics.app.frequency_plots import frequency_lines, write_plot
    from npgmv_robotics.app.outputs import say_wrote

    for flag in wanted:
        write_plot(flag, getattr(args, flag), setup, report)
        say_wrote(getattr(args, flag), args.quiet or (args.json and not sys.stderr.isatty()))
    from npgmv_robotics.app.text_width import fit

    return text + ("\n" if text else "") + fit("\n".join(frequency_lines(report)))


def _progress(args, label: str):
    """Progress on stderr, unless --quiet, or --json with stderr not a terminal."""
    from npgmv_robotics.loop.simulate import stderr_progress

    if args.quiet or (args.json and not sys.stderr.isatty()):
        return None
    return stderr_progress(label)


def _print_table(records: list[dict], robot=None) -> None:
    """A summary line per run, then per joint (with its unit: rad and N·m, or m and N for a
    prismatic joint) the RMS error and the peak torque of every run, aligned for any number of
    joints."""
    labels = [
        r["controller"] + ("" if r["horizon"] is None else f" N={r['horizon']}") for r in records
    ]
    width = max(12, *(len(x) + 1 for x in labels))
    n = len(records[0]["rms_error_rad"])
    names = robot.joint_names_v if robot is not None else [f"joint{j + 1}" for j in range(n)]
    kinds = robot.joint_kinds() if robot is not None else ["revolute"] * n
    from npgmv_robotics.loop.run_io import joint_units

    units = [joint_units(k) for k in kinds]
    unit = " / ".join(sorted({u["position"] for u in units}, reverse=True))  # rad, m or rad / m
    # two header lines: what each column is and its unit (the worst joint's RMS error, the
    # largest |error| of any joint, the share of samples with a torque at its limit, the
    # controller step's median / p99 time)
    print(
        f"{'':>{width}s} {'worst-joint':>12s} {'largest':>12s} {'at torque':>9s} {'step [µs]':>16s}"
    )
    print(
        f"{'run':>{width}s} {f'RMS [{unit}]':>12s} {f'|err| [{unit}]':>12s} {'limit':>9s} "
        f"{'median/p99':>16s}  status"
    )
    for label, r in zip(labels, records):
        step = f"{r['step_time_us_median']:.1f}/{r['step_time_us_p99']:.1f}"
        status = r["status"] + ("" if r["status"] == "ok" else f" ({r['cause']})")
        print(
            f"{label:>{width}s} {max(r['rms_error_rad']):12.2e} {r['max_error_rad']:12.2e} "
            f"{r['saturated_fraction']:9.1%} {step:>16s}  {status}"
        )
    joint_w = max(len("peak torque per joint"), max(len(x) for x in names) + 7) + 1
    for title, key, which in (
        ("RMS error", "rms_error_rad", "position"),
        ("peak torque", "peak_torque_Nm", "effort"),
    ):
        print(f"{title + ' per joint':<{joint_w}s}" + "".join(f"{x:>{width}s}" for x in labels))
        for j in range(n):
            name = f"{names[j]} [{units[j][which]}]"
            fmt = "{:>%d.2e}" % width if which == "position" else "{:>%d.1f}" % width
            print(f"{name:<{joint_w}s}" + "".join(fmt.format(r[key][j]) for r in records))


def _say_slow_steps(records: list[dict], ts: float) -> None:
    """A warning when the controller's median step exceeds the sample time: it could not run
    in real time at this Ts."""
    for r in records:
        if r["step_time_us_median"] * 1e-6 > ts:
            label = r["controller"] + ("" if r["horizon"] is None else f" N = {r['horizon']}")
            print(
                f"npgmv-robotics: warning: {label}: the median step takes "
                f"{r['step_time_us_median']:.0f} us, more than Ts = {ts * 1e6:.0f} us: it "
                "could not run in real time",
                file=sys.stderr,
                flush=True,
            )


def _say_verdict(record: dict) -> None:
    """One line for a run whose verdict is not ok: a warning for a diverged or saturated run, a
    `Notice` for a bounded run that is not stable ("growing", "predicted unstable")."""
    from npgmv_robotics.errors import notify

    status = record.get("status", "ok")
    if status == "ok":
        return
    label = record["controller"] + (
        "" if record["horizon"] is None else f" N = {record['horizon']}"
    )
    if status in ("growing", "predicted unstable"):
        notify(f"{label}: {status}: {record['cause']}")
        return
    print(
        f"npgmv-robotics: warning: {label}: {status}: {record['cause']}",
        file=sys.stderr,
        flush=True,
    )


def _stopped_record(kind: str, horizon, exc: BaseException, radius: float | None = None) -> dict:
    return {
        "controller": kind,
        "horizon": horizon,
        "status": "stopped",
        "cause": one_line(exc),
        "predicted_pole_radius": radius,
    }


def _checked(setup: Setup, kind: str, horizon: int | None, mode: str):
    """The start-up check (`check_closed_loop`: mode "error" refuses an unstable design, "warn"
    warns, "off" skips) as `metrics`'s `predicted`: (worst pole radius, the pose named by the
    check's warning when the radius is >= 1, else None), or None when skipped. The check's
    warnings are passed on as they came."""
    import re

    from npgmv_robotics.analysis.closed_loop import check_closed_loop

    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            radius = check_closed_loop(setup, kind, horizon, mode)
    finally:  # passed on also when the check refuses the design
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    if radius is None:
        return None
    pose = None
    for w in caught:
        found = re.search(
            r"predicted unstable \(pole radius \S+ >= 1 at the pose (.+?), mode in",
            str(w.message),
        )
        pose = pose or (found.group(1) if found else None)
    return float(radius), pose if radius >= 1.0 else None


def _joints(robot: Robot) -> list[tuple[str, str]]:
    """(name, kind) per joint coordinate: the plots' titles and units (app/report.py)."""
    return list(zip(robot.joint_names_v, robot.joint_kinds()))


def _joint_units(robot: Robot) -> list[dict[str, str]]:
    """The record's "joints": per joint coordinate its name and the units of its numbers
    (position: rad or m, velocity, effort: N·m or N), in the order of rms_error_rad."""
    from npgmv_robotics.loop.run_io import joint_units

    return [
        {"name": name, **joint_units(kind)}
        for name, kind in zip(robot.joint_names_v, robot.joint_kinds())
    ]


def _plant_robot(setup: Setup) -> Robot:
    """The simulated arm (`Setup` sets it to the controller's arm when the plant has no model
    error of its own)."""
    if setup.plant_robot is None:
        raise RuntimeError("Setup.plant_robot is None after Setup.__post_init__")
    return setup.plant_robot


def _run(args) -> int:
    from npgmv_robotics.app.outputs import atomic_output, say_wrote
    from npgmv_robotics.loop.metrics import metrics
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup

    _check_outputs(args)
    _check_out(args)
    setup = Setup.from_config(load_config(args.config, args.overrides))
    plant_robot = _plant_robot(setup)
    if args.html or args.meshcat:  # before the run: a missing mesh must not waste it
        from npgmv_robotics.app.viz import require_meshes

        require_meshes(plant_robot)
    setup = _with_default_design(setup)
    config = setup.config
    _warn_overload(setup)
    kind = config.controller.type
    horizon = config.controller.horizon if kind == "npgmv" else None
    setup.warn_if_long()  # the reference's samples and the plant's own substeps
    predicted = _checked(setup, kind, horizon, config.controller.stability_check)
    timing = None
    try:
        if args.realtime:  # no progress bar: printing inside the loop is jitter
            from npgmv_robotics.loop.realtime import run_realtime
            from npgmv_robotics.scenario.setup import build_controller

            result, timing = run_realtime(
                setup.plant,
                build_controller(config, setup.robot),
                setup.reference,
                setup.loop,
                # a robot driver whose apply blocks until its next cycle keeps the clock
                pace=not getattr(setup.plant, "paces_itself", False),
            )
            stopped_early = timing.samples < timing.reference_samples  # by Ctrl-C
            # after a Ctrl-C the loop's timing and the kept line are said whole, a second
            # Ctrl-C dropped (it came while the command was already ending)
            with signals_ignored() if stopped_early else contextlib.nullcontext():
                report = (f"npgmv-robotics: {line}" for line in timing.format().splitlines())
                print("\n".join(report), file=sys.stderr, flush=True)
                if stopped_early:
                    from npgmv_robotics.app.signals import kept

                    raise kept(
                        KeyboardInterrupt(),
                        f"the real-time loop stopped after {timing.samples} of "
                        f"{timing.reference_samples} samples; nothing written",
                    )
        else:
            result = setup.run(progress=_progress(args, kind))
    except RunStopped as exc:
        if args.json:
            radius = None if predicted is None else predicted[0]
            print(json.dumps(_stopped_record(kind, horizon, exc, radius)))
        raise
    finally:  # a robot's motion ends cleanly and its connection is let go (plants.franka)
        close = getattr(setup.plant, "close", None)
        if close is not None:
            close()
    record = metrics(
        result,
        setup.loop.tau_limit,
        horizon=horizon,
        position_limits=plant_robot.coordinate_limits(),
        meas_noise_std=setup.loop.meas_noise_std,
        predicted=predicted,
    )
    _say_verdict(record)
    if timing is not None:
        record["realtime"] = timing.as_dict()
    figures = getattr(setup.plant, "figures", None)
    if figures is not None:  # a robot's protocol: success rate, state gaps, turnaround
        record["robot_link"] = figures()
    record["joints"] = _joint_units(setup.robot)
    quiet = args.quiet or (args.json and not sys.stderr.isatty())
    if args.out:  # the time series (app/run_files.py), with what its metrics were computed from
        from npgmv_robotics.app.run_files import metric_inputs, write_runs

        label = kind + ("" if horizon is None else f" N={horizon}")
        inputs = metric_inputs(setup, horizon, plant_robot.coordinate_limits(), predicted)
        write_runs(args.out, [(label, result, inputs, record)], setup, args, quiet)
    if args.plot:  # matplotlib only now: a run that draws nothing does not import it
        from npgmv_robotics.app.report import plot_run

        with atomic_output(args.plot, "--plot") as tmp:
            plot_run(
                result,
                tmp,
                title=f"{config.name} ({setup.robot.name}): {kind}"
                + ("" if horizon is None else f", N = {horizon}"),
                joints=_joints(setup.robot),
            )
        say_wrote(args.plot, quiet)
    if args.html:
        from npgmv_robotics.app.viz import write_html

        with atomic_output(args.html, "--html") as tmp:
            write_html(plant_robot, result, tmp)
        say_wrote(args.html, quiet)
    url = None
    if args.meshcat:
        from npgmv_robotics.app.viz import play_meshcat

        url = play_meshcat(plant_robot, result)
        print(f"meshcat viewer: {url}", file=sys.stderr, flush=True)
    _say_slow_steps([record], setup.reference.ts)
    if args.json:
        print(json.dumps(record))
    else:
        _print_table([record], setup.robot)
    if url is not None:
        _keep_viewer_open()
    return 0


def _warn_overload(setup) -> None:
    """The arm must hold its reference pose within its effort limits: the plant's arm (its
    payload and mass scale included), which is what the actuators carry."""
    arm = _plant_robot(setup)
    overload = arm.gravity_overload()
    if overload:
        extra = " with the plant's model error" if arm is not setup.robot else ""
        print(
            f"npgmv-robotics: warning: {setup.robot.name}{extra} cannot hold its "
            f"reference pose against gravity within its effort limits "
            f"({'; '.join(overload)}); set robot.gravity or plant.tau_limit",
            file=sys.stderr,
        )


def _keep_viewer_open() -> None:
    """The viewer's server lives as long as this process: on a terminal wait for Enter, else let
    the playback finish."""
    from npgmv_robotics.app.viz import close_meshcat, wait_meshcat

    sys.stdout.flush()
    wait_meshcat()
    if sys.stdin is not None and sys.stdin.isatty():
        try:
            input("meshcat: press Enter to close the viewer ")
        except EOFError:
            pass
    close_meshcat()


def _html_run(args) -> str:
    """The label of the run `compare --html` animates: --html-run pd or a horizon given with
    --horizons, default the longest horizon."""
    choice = args.html_run
    if choice is None:
        return f"N = {max(args.horizons)}"
    if choice.lower() == "pd":
        return "PD"
    try:
        n = int(choice)
    except ValueError:
        raise ConfigError(
            "--html-run", f"must be pd or one of the horizons {args.horizons}, got {choice!r}"
        ) from None
    if n not in args.horizons:
        raise ConfigError("--html-run", f"N = {n} is not among --horizons {args.horizons}")
    return f"N = {n}"


def _compare(args) -> int:
    from npgmv_robotics.app.outputs import atomic_output, say_wrote
    from npgmv_robotics.loop.metrics import metrics
    from npgmv_robotics.scenario.budget import check_design_sizes
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup, npgmv_is_structured

    if any(n < 0 for n in args.horizons):
        raise ConfigError("--horizons", f"must be >= 0, got {args.horizons}")
    if len(args.horizons) > 50:
        raise ConfigError("--horizons", f"{len(args.horizons)} horizons; the limit is 50")
    _check_outputs(args)
    _check_out(args)
    html_label = _html_run(args)
    given = Setup.from_config(load_config(args.config, args.overrides))
    plant_robot = _plant_robot(given)
    if args.html:  # before anything is worked out: a missing mesh must not waste it
        from npgmv_robotics.app.viz import require_meshes

        require_meshes(plant_robot)
    for n in args.horizons:  # every horizon within the budget before the first run
        check_design_sizes(
            given.config,
            given.robot.nv,
            n,
            key="--horizons",
            structured=npgmv_is_structured(given.config, given.robot, n),
        )
    setup = _with_default_design(given)  # NPGMV's; PD keeps the scenario's weighting
    config = setup.config
    setup.warn_if_long(runs=1, horizons=args.horizons)  # PD, then NPGMV at each horizon
    _warn_overload(setup)
    check = "off" if config.controller.stability_check == "off" else "warn"
    predicted = [_checked(given, "pd", None, check)]
    runs = [("PD", None, given.run("pd", progress=_progress(args, "PD")))]
    for n in args.horizons:
        predicted.append(_checked(setup, "npgmv", n, check))
        runs.append(
            (f"N = {n}", n, setup.run("npgmv", n, progress=_progress(args, f"NPGMV N={n}")))
        )
    limits = plant_robot.coordinate_limits()
    records = [
        metrics(
            r,
            setup.loop.tau_limit,
            horizon=n,
            position_limits=limits,
            meas_noise_std=setup.loop.meas_noise_std,
            predicted=p,
        )
        for (_, n, r), p in zip(runs, predicted)
    ]
    for record in records:
        _say_verdict(record)
        record["joints"] = _joint_units(setup.robot)
    quiet = args.quiet or (args.json and not sys.stderr.isatty())
    if args.out:  # every run's time series in one file (app/run_files.py)
        from npgmv_robotics.app.run_files import metric_inputs, write_runs

        saved = [
            (label, r, metric_inputs(setup, n, limits, p), record)
            for (label, n, r), p, record in zip(runs, predicted, records)
        ]
        write_runs(args.out, saved, setup, args, quiet)
    if args.plot:
        from npgmv_robotics.app.report import is_papers_scenario, plot_compare

        with atomic_output(args.plot, "--plot") as tmp:
            plot_compare(
                [(label, r) for label, _, r in runs],
                tmp,
                title=f"{config.name} ({setup.robot.name}): PD and NPGMV for varying N",
                joints=_joints(setup.robot),
                figures=is_papers_scenario(config.name),  # Figs. 6-7 of the paper's own arm
            )
        say_wrote(args.plot, quiet)
    if args.html:  # the run --html-run names (default: the NPGMV run of the longest horizon)
        from npgmv_robotics.app.viz import write_html

        label, _, chosen = next(r for r in runs if r[0] == html_label)
        with atomic_output(args.html, "--html") as tmp:
            write_html(plant_robot, chosen, tmp)
        say_wrote(
            f"{args.html} (the animation of {'PD' if label == 'PD' else 'NPGMV ' + label})", quiet
        )
    _say_slow_steps(records, setup.reference.ts)
    if args.json:
        print(json.dumps(records))
    else:
        _print_table(records, setup.robot)
    return 0


EXIT_OK = 0
EXIT_RUN_STOPPED = 1  # a run stopped on something unusable at run time (RunStopped)
EXIT_BAD_INPUT = 2  # bad input, or a computation the input made impossible (argparse's too)
EXIT_INTERNAL_ERROR = 70  # sysexits.h EX_SOFTWARE: an unexpected exception, a bug to report
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)
EXIT_BROKEN_PIPE = 141  # stdout's reader went away (128 + SIGPIPE, what a shell pipeline shows)
MESSAGE_CHARS = 300  # characters of an unexpected exception's message kept in its line


def _one_line_warning_printer() -> Callable[..., None]:
    """A `warnings.showwarning` that prints warnings and notices as one line each on stderr (no
    source line, no file name), each distinct message once."""
    from npgmv_robotics.errors import Notice

    seen: set[tuple[str, str]] = set()

    def print_warning(message, category, filename, lineno, file=None, line=None) -> None:
        text = one_line(message)
        if len(text) > 400:
            text = text[:380] + f"... ({len(text)} chars)"
        kind = "" if issubclass(category, Notice) else "warning: "
        if (kind, text) in seen:
            return
        seen.add((kind, text))
        print(
            f"npgmv-robotics: {kind}{text}", file=sys.stderr if file is None else file, flush=True
        )

    return print_warning


def _with_notes(text: str, exc: BaseException) -> str:
    """`text` and, in brackets, what C libraries printed when `exc` was raised
    (errors.folded_c_output's notes)."""
    said = notes(exc)
    return text + (f" ({'; '.join(said)})" if said else "")


def _failure(exc: BaseException, args) -> tuple[int, str | None]:
    """The exit code and the one line (without the "npgmv-robotics: " prefix; None: nothing to
    say) of an exception that ended a command."""
    # a BadArgument here escaped the scenario layer's translation: still the input's fault; a
    # DependencyError says what the user's installation lacks and how to fix it
    if isinstance(exc, (ConfigError, BadArgument, DependencyError)):
        return EXIT_BAD_INPUT, _with_notes(f"error: {exc}", exc)
    if isinstance(exc, RunStopped):
        return EXIT_RUN_STOPPED, _with_notes(f"run stopped: {exc}", exc)
    if isinstance(exc, KeyboardInterrupt):  # Terminated (SIGTERM) is one
        code, line = (
            (EXIT_TERMINATED, "interrupted (terminated)")
            if isinstance(exc, Terminated)
            else (EXIT_INTERRUPTED, "interrupted")
        )
        said = what_was_kept(exc)
        return code, line + (f": {said}" if said else "")
    if isinstance(exc, _PipeClosed):  # a write to stdout (see main), said by the exit code
        return EXIT_BROKEN_PIPE, None
    if isinstance(exc, OSError):
        name = exc.filename or getattr(args, "config", "")
        return EXIT_BAD_INPUT, _with_notes(f"error: {name}: {exc.strerror or exc}", exc)
    if isinstance(exc, MemoryError):
        return EXIT_BAD_INPUT, "error: out of memory (reduce controller.horizon or the run length)"
    text = one_line(exc)
    if len(text) > MESSAGE_CHARS:
        text = text[: MESSAGE_CHARS - 10] + "..."
    hint = "" if getattr(args, "debug", False) else "run with --debug for the traceback; "
    return EXIT_INTERNAL_ERROR, _with_notes(
        f"internal error: {type(exc).__name__}: {text} ({hint}please report it)", exc
    )


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": _run,
    "compare": _compare,
    "robots": _robots,
    "bench": _bench,
    "analyze": _analyze,
}


def _command(name: str) -> Callable[[argparse.Namespace], int]:
    if name == "plot":
        from npgmv_robotics.app.run_files import plot_command

        return plot_command
    if name in ("sweep", "tune", "design"):
        from npgmv_robotics.app import sweep_commands

        return sweep_commands.sweep_command if name == "sweep" else sweep_commands.tune_command
    return COMMANDS[name]


# the commands that build their controllers and run them in this process: BLAS held to one
# thread from the scenario to the last sample (the loop holds it anyway). The matrices are
# small; on a loaded 2-core machine two OpenBLAS threads made an 11 x 11 triangular solve of the
# design take 12 ms instead of 40 µs (the designs, and so the runs, are bit-identical)
BLAS_HELD = ("run", "compare")


def _blas_held(name: str) -> contextlib.AbstractContextManager:
    """One BLAS thread for the command `name` when it is one of BLAS_HELD."""
    if name not in BLAS_HELD:
        return contextlib.nullcontext()
    from npgmv_robotics.loop.blas import one_blas_thread

    return one_blas_thread()


def _stdout_usable() -> None:
    """Refuse, before any work, a closed standard output (``>&-``): the result would be lost."""
    stream = getattr(sys.stdout, "_stream", sys.stdout)
    if stream is None or getattr(stream, "closed", False):
        raise ConfigError(
            "stdout",
            "is closed: the result has nowhere to go (redirect it to a file or to /dev/null)",
        )


class _PipeClosed(Exception):
    """The reader of stdout went away (EPIPE on a write to stdout)."""


class _Stdout:
    """sys.stdout while a command runs: a failed write is this command's one line, named for
    what it is (a closed pipe: `_PipeClosed`; a full disk: a ConfigError naming stdout), not an
    I/O error blamed on the scenario. Everything else is the stream's."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def _guarded(self, call, *args):
        try:
            return call(*args)
        except BrokenPipeError:
            raise _PipeClosed() from None
        except OSError as exc:
            raise ConfigError("stdout", f"cannot write the result: {exc.strerror or exc}") from None

    def write(self, text: str) -> int:
        return self._guarded(self._stream.write, text)

    def flush(self) -> None:
        self._guarded(self._stream.flush)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _silence_stdout() -> None:
    """After a broken pipe: stdout pointed at /dev/null, so that the interpreter's last flush
    at exit does not fail again (Python's documented recipe for SIGPIPE)."""
    import os

    stream = getattr(sys.stdout, "_stream", sys.stdout)
    with contextlib.suppress(AttributeError, OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)


def main(argv: Sequence[str] | None = None) -> int:
    """The one exception boundary: every error becomes one line on stderr and an exit code:

    - 0 done; 1 a run stopped (`RunStopped`) or no feasible design in a tune; 2 bad input or a computation the input made
      impossible (`ConfigError`, a `BadArgument` that escaped, a missing or broken optional
      dependency (`DependencyError`), an unreadable or unwritable file, out of memory, a closed
      stdout; argparse's usage errors too);
    - 70 (EX_SOFTWARE) an internal error: any other exception, a bug, reported as
      "internal error: <Type>: <message>";
    - 130 Ctrl-C, 143 SIGTERM, from the first line of main on (the heavy modules are imported
      under these handlers), with what an interrupted sweep or tune kept said in the line; a
      Ctrl-C in the second while a local Dask cluster starts is ignored (its workers must
      inherit SIGINT ignored), SIGTERM is not;
    - 141 and no line when the reader of stdout went away (``| head -c1``): the pipe closed, as
      a shell shows a process killed by SIGPIPE.

    ``--debug`` prints the traceback before that line. What a C library prints during the calls
    wrapped in `errors.folded_c_output` is folded into the line (or into a notice). Warnings are
    printed one line each while the command runs; the warning printer and the SIGINT and SIGTERM
    handlers are put back as they were when main returns. The line itself is printed with both
    signals ignored: a second Ctrl-C does not cut it or add a traceback."""
    code, message, debug = EXIT_OK, None, False
    real_stdout = sys.stdout
    with warnings.catch_warnings(), signals_raise() as signal_state:
        if sys.stdout is not None:
            sys.stdout = _Stdout(sys.stdout)
        try:
            try:
                debug = "--debug" in (sys.argv[1:] if argv is None else argv)
                with signals_deferred():
                    parser = _parser()
                args = parser.parse_args(argv)
                with signals_deferred():  # Pinocchio, NumPy, SciPy: a second or so
                    from npgmv_robotics.app.deferred_imports import defer_unused_numpy_modules

                    defer_unused_numpy_modules()  # what SciPy's shim imports and nothing uses
                    import npgmv_robotics.scenario.setup  # noqa: F401
                debug = args.debug
                warnings.showwarning = _one_line_warning_printer()
                _stdout_usable()
                with _blas_held(args.command):
                    code = _command(args.command)(args)
                if sys.stdout is not None:
                    sys.stdout.flush()
            except (Exception, KeyboardInterrupt) as exc:
                with signals_ignored():
                    if debug:
                        traceback.print_exc(file=sys.stderr)
                    code, message = _failure(exc, args if "args" in locals() else None)
                    if code == EXIT_BROKEN_PIPE or getattr(exc, "field", None) == "stdout":
                        _silence_stdout()  # the interpreter's last flush would fail again
                    if message is not None:
                        print(f"npgmv-robotics: {message}", file=sys.stderr, flush=True)
        except KeyboardInterrupt as exc:  # a second signal before the first was handled
            code = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
            with signals_ignored(), contextlib.suppress(Exception):
                said = what_was_kept(exc)
                print(
                    "npgmv-robotics: interrupted"
                    + (" (terminated)" if code == 143 else "")
                    + (f": {said}" if said else ""),
                    file=sys.stderr,
                    flush=True,
                )
        finally:
            if isinstance(sys.stdout, _Stdout):
                sys.stdout = real_stdout
            # run as the program (no argv given) and interrupted: the process exits next
            signal_state["exiting"] = argv is None and code in (EXIT_INTERRUPTED, EXIT_TERMINATED)
    return code


if __name__ == "__main__":
    sys.exit(main())
