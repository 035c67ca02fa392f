"""The npgmv-robotics command: run one scenario, or compare PD with NPGMV over horizons."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Sequence

from npgmv_robotics.app.config import load_config, scenario_names
from npgmv_robotics.errors import ConfigError, RunStopped
from npgmv_robotics.app.scenario import Setup
from npgmv_robotics.loop.simulate import stderr_progress


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="npgmv-robotics",
        description="Nonlinear Predictive GMV control (Grimble & Majecki) on Pinocchio arms.")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("config", help="a scenario TOML file or a shipped scenario name "
                       f"({', '.join(scenario_names())})")
        p.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a config key by its dotted path, "
                       "e.g. controller.horizon=10 (repeatable)")
        p.add_argument("--json", action="store_true", help="print the metrics as JSON")
        p.add_argument("--plot", metavar="FILE.png", help="save a plot")
        p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
        p.add_argument("--html", metavar="FILE.html", help="write a self-contained meshcat "
                       "animation (the arm, the reference as a ghost, the end-effector path)")

    run = sub.add_parser("run", help="simulate one controller on a scenario")
    common(run)
    run.add_argument("--meshcat", action="store_true", help="play the motion in a live meshcat "
                     "viewer (prints its URL)")
    compare = sub.add_parser("compare", help="PD and NPGMV at several horizons, same reference")
    common(compare)
    compare.add_argument("--horizons", type=int, nargs="+", default=[0, 1, 5, 10, 20],
                         metavar="N", help="prediction horizons N (default: 0 1 5 10 20)")
    bench = sub.add_parser("bench", help="step time and tracking against PD, computed torque "
                           "and crocoddyl NMPC, side by side in one run")
    bench.add_argument("--quick", action="store_true", help="a short smoke run")
    bench.add_argument("--json", action="store_true", help="print the report as JSON")
    bench.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    analyze = sub.add_parser("analyze", help="closed-loop stability margins of NPGMV, PD and "
                             "computed torque on the scenario's plant, worst over poses")
    analyze.add_argument("config", help="a scenario TOML file or a shipped scenario name")
    analyze.add_argument("--set", dest="overrides", action="append", default=[],
                         metavar="KEY=VALUE", help="override a config key (repeatable)")
    analyze.add_argument("--json", action="store_true", help="print the margins as JSON")
    analyze.add_argument("--plot", metavar="FILE.png", help="save the poles and the margins "
                         "along the reference")
    from npgmv_robotics.app.sweeps import add_sweep_parser, add_tune_parser

    add_sweep_parser(sub)
    add_tune_parser(sub)
    robots = sub.add_parser("robots", help="the arm models it knows, with sizes and limits")
    robots.add_argument("--json", action="store_true", help="print the list as JSON")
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
            info["note"] = f"loads {MODEL_ALIASES[name]} (example-robot-data's {name} is the UR5 file)"
        rows.append(info)
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"{'model':28s} {'nq':>3s} {'nv':>3s} {'joints':>6s}  {'limits':9s} notes")
    for r in rows:
        if "error" in r:
            print(f"{r['name']:28s} {r['error']}")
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
        print(f"{r['name']:28s} {r['nq']:3d} {r['nv']:3d} {r['joints']:6d}  "
              f"{'complete' if r['limits_complete'] else 'partial':9s} {'; '.join(notes)}")
    return 0


def _bench(args) -> int:
    from npgmv_robotics.app.bench import format_table, run_bench

    say = None if (args.quiet or args.json) else (lambda msg: print(msg, file=sys.stderr,
                                                                    flush=True))
    report = run_bench(quick=args.quick, progress=say)
    print(json.dumps(report) if args.json else format_table(report))
    return 0


def _analyze(args) -> int:
    from npgmv_robotics.app.analyze import analyze, format_table, plot_margins

    setup = Setup.from_config(load_config(args.config, args.overrides))
    report = analyze(setup)
    if args.plot:
        plot_margins(report, args.plot)
    print(json.dumps(report) if args.json else format_table(report))
    return 0


def _progress(args, label: str):
    return None if (args.quiet or args.json) else stderr_progress(label)


def _print_table(records: list[dict]) -> None:
    print(f"{'controller':>16s} {'N':>3s} {'rms error per joint [rad]':>34s} {'max err':>9s} "
          f"{'peak tau [N·m]':>16s} {'step us (med/p99)':>18s}")
    for r in records:
        rms = " ".join(f"{x:.2e}" for x in r["rms_error_rad"])
        peak = max(r["peak_torque_Nm"])
        n = "-" if r["horizon"] is None else str(r["horizon"])
        print(f"{r['controller']:>16s} {n:>3s} {rms:>34s} {r['max_error_rad']:9.2e} "
              f"{peak:16.1f} {r['step_time_us_median']:8.1f}/{r['step_time_us_p99']:<8.1f}")


def _run(args) -> int:
    from npgmv_robotics.app.report import metrics, plot_run

    config = load_config(args.config, args.overrides)
    setup = Setup.from_config(config)
    if args.html or args.meshcat:  # before the run: a missing mesh must not waste it
        setup.plant_robot.check_meshes()
    _warn_overload(setup)
    kind = config.get("controller.type")
    horizon = config.get("controller.horizon") if kind == "npgmv" else None
    from npgmv_robotics.app.analyze import check_closed_loop
    check_closed_loop(setup, kind, horizon, config.get("controller.stability_check"))
    result = setup.run(progress=_progress(args, kind))
    record = metrics(result, setup.loop.tau_limit, horizon=horizon)
    if args.plot:
        plot_run(result, args.plot, title=f"{config.name} ({setup.robot.name}): {kind}"
                 + ("" if horizon is None else f", N = {horizon}"))
    if args.html:
        from npgmv_robotics.app.viz import write_html
        write_html(setup.plant_robot, result, args.html)
    url = None
    if args.meshcat:
        from npgmv_robotics.app.viz import play_meshcat
        url = play_meshcat(setup.plant_robot, result)
        print(f"meshcat viewer: {url}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(record))
    else:
        _print_table([record])
    if url is not None:
        _keep_viewer_open()
    return 0


def _warn_overload(setup) -> None:
    overload = setup.robot.gravity_overload()
    if overload:
        print(f"npgmv-robotics: warning: {setup.robot.name} cannot hold its reference pose "
              f"against gravity within its effort limits ({'; '.join(overload)}); set "
              "robot.gravity or plant.tau_limit", file=sys.stderr)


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


def _compare(args) -> int:
    from npgmv_robotics.app.report import metrics, plot_compare

    if any(n < 0 for n in args.horizons):
        raise ConfigError("--horizons", f"must be >= 0, got {args.horizons}")
    config = load_config(args.config, args.overrides)
    setup = Setup.from_config(config)
    if args.html:
        setup.plant_robot.check_meshes()
    _warn_overload(setup)
    from npgmv_robotics.app.analyze import check_closed_loop
    check = "off" if config.get("controller.stability_check") == "off" else "warn"
    check_closed_loop(setup, "pd", None, check)
    runs = [("PD", None, setup.run("pd", progress=_progress(args, "PD")))]
    for n in args.horizons:
        check_closed_loop(setup, "npgmv", n, check)
        runs.append((f"N = {n}", n, setup.run("npgmv", n, progress=_progress(args, f"NPGMV N={n}"))))
    records = [metrics(r, setup.loop.tau_limit, horizon=n) for _, n, r in runs]
    if args.plot:
        plot_compare([(label, r) for label, _, r in runs], args.plot,
                     title=f"{config.name} ({setup.robot.name}): PD and NPGMV for varying N")
    if args.html:  # the NPGMV run with the longest horizon
        from npgmv_robotics.app.viz import write_html
        write_html(setup.plant_robot, runs[-1][2], args.html)
    if args.json:
        print(json.dumps(records))
    else:
        _print_table(records)
    return 0


def _one_line_warnings() -> None:
    """Warnings and notices as one line each on stderr (no source line, no file name)."""
    from npgmv_robotics.errors import Notice

    def show(message, category, filename, lineno, file=None, line=None):
        kind = "" if issubclass(category, Notice) else "warning: "
        print(f"npgmv-robotics: {kind}{' '.join(str(message).split())}",
              file=sys.stderr if file is None else file, flush=True)

    warnings.showwarning = show


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _one_line_warnings()
    try:
        from npgmv_robotics.app.sweeps import sweep_command, tune_command

        return {"run": _run, "compare": _compare, "robots": _robots, "bench": _bench,
                "analyze": _analyze, "sweep": sweep_command,
                "tune": tune_command}[args.command](args)
    except ConfigError as exc:
        print(f"npgmv-robotics: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. a --plot path that cannot be written
        print(f"npgmv-robotics: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except RunStopped as exc:
        print(f"npgmv-robotics: run stopped: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
