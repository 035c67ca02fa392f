"""`run --out` and `compare --out` (a run's time series to Parquet or a ROS 2 bag, checked before
the run and written atomically), and `npgmv-robotics plot FILE... --out fig.png` (saved runs drawn
on the same axes, their metrics computed again from the files). The formats: loop/run_io.py."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path
from typing import Any

from npgmv_robotics.errors import ConfigError

OUT_HELP = (
    "save the run's time series (t, q, q_ref, v, tau_cmd, tau, the errors, per joint with its "
    "name and unit; the scenario and the versions as metadata): FILE.parquet (pyarrow) or "
    "FILE.mcap, a ROS 2 bag in MCAP storage (rosbags; Foxglove, ros2 bag); read it back with "
    "npgmv_robotics.load_run or npgmv-robotics plot"
)
VERSIONED = ("npgmv-robotics", "numpy", "scipy", "pin", "mujoco", "ruckig", "pyarrow", "rosbags")


def add_out_argument(p: argparse.ArgumentParser) -> None:
    """The --out FILE option of run and compare."""
    p.add_argument("--out", metavar="FILE.parquet|FILE.mcap", help=OUT_HELP)


def check_out(path: str | None) -> None:
    """--out checked before any work: its suffix and folder (app/outputs.check_output), and the
    library its format needs."""
    from npgmv_robotics.app.extras import require
    from npgmv_robotics.app.outputs import check_output
    from npgmv_robotics.loop.run_io import RUN_SUFFIXES

    if path is None:
        return
    check_output(path, "--out", RUN_SUFFIXES)
    require(f"--out {path}", "pyarrow" if path.lower().endswith(".parquet") else "rosbags")


def versions() -> dict[str, str]:
    """The versions of Python and of the packages a run depends on (those installed)."""
    import importlib.metadata  # 15 ms at start-up: only when a run is written

    found = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def scenario_metadata(args: argparse.Namespace, config) -> dict[str, Any]:
    """The scenario as the file keeps it: what was asked (CONFIG, the --set overrides), the file
    it came from, and every key's validated value."""
    return {
        "scenario": {
            "name": config.name,
            "config": args.config,
            "overrides": list(args.overrides),
            "source": str(config.source),
            "keys": {
                (f"{section}.{key}" if section else key): value
                for section, keys in config.sections.items()
                for key, value in keys.items()
            },
        },
        "versions": versions(),
        "command": " ".join(["npgmv-robotics", *sys.argv[1:]]) if sys.argv else "",
    }


def metric_inputs(setup, horizon, position_limits, predicted) -> dict[str, Any]:
    """The keywords `metrics` was given for a run, as saved beside it."""
    return {
        "tau_limit": setup.loop.tau_limit,
        "horizon": horizon,
        "position_limits": None if position_limits is None else list(position_limits),
        "meas_noise_std": setup.loop.meas_noise_std,
        "predicted": None if predicted is None else list(predicted),
    }


def write_runs(path: str, runs, setup, args: argparse.Namespace, quiet: bool) -> None:
    """`runs` ((label, result, inputs, record) each) saved to `path` atomically, said on stderr."""
    from npgmv_robotics.app.outputs import atomic_output, say_wrote
    from npgmv_robotics.loop.run_io import SavedRun, save_runs

    saved = [SavedRun(label, result, inputs, record) for label, result, inputs, record in runs]
    robot = setup.robot
    with atomic_output(path, "--out") as tmp:
        save_runs(
            tmp,
            saved,
            robot.joint_names_v,
            robot.joint_kinds(),
            {"robot": robot.name, **scenario_metadata(args, setup.config)},
        )
    say_wrote(path, quiet)


def add_plot_parser(sub) -> None:
    """The `plot` subcommand."""
    p = sub.add_parser(
        "plot",
        help="draw runs saved by run/compare --out on the same axes (the paper's Figs. 6-7 "
        "style) and print their metrics, computed again from the files",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="a .parquet or .mcap run file")
    p.add_argument("--out", metavar="FIG.png", help="save the figure")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def plot_command(args: argparse.Namespace) -> int:
    """Read the files, draw their runs in one figure (--out), print their metrics."""
    from npgmv_robotics.app.outputs import atomic_output, check_output, plot_formats, say_wrote
    from npgmv_robotics.errors import BadArgument
    from npgmv_robotics.loop.run_io import read_runs, saved_metrics

    if args.out is not None:
        check_output(args.out, "--out", plot_formats())
    labelled, records, names, scenarios = [], [], None, []
    joints_of: list[tuple[str, str]] | None = None
    for file in args.files:
        try:
            runs, document = read_runs(file)
            found = saved_metrics(file)
        except BadArgument as exc:
            raise ConfigError(file, exc.message) from None
        joints = [j["name"] for j in document["joints"]]
        if names is not None and len(joints) != len(names):
            raise ConfigError(file, f"has {len(joints)} joints, {args.files[0]!r} has {len(names)}")
        names = names or joints
        if joints_of is None:
            joints_of = [(j["name"], j["kind"]) for j in document["joints"]]
        scenarios.append(str((document.get("scenario") or {}).get("name", "")))
        tag = f" ({Path(file).stem})" if len(args.files) > 1 else ""
        for saved, record in zip(runs, found):
            labelled.append((saved.label + tag, saved.result))
            records.append({**record, "run": saved.label + tag, "file": file})
    quiet = args.quiet or (args.json and not sys.stderr.isatty())
    if args.out:
        from npgmv_robotics.app.report import is_papers_scenario, plot_compare

        with atomic_output(args.out, "--out") as tmp:
            plot_compare(
                labelled,
                tmp,
                title=", ".join(Path(f).name for f in args.files),
                joints=joints_of,
                figures=all(is_papers_scenario(n) for n in scenarios),
            )
        say_wrote(args.out, quiet)
    if args.json:
        print(json.dumps(records))
    else:
        print_records(records)
    return 0


def print_records(records: list[dict]) -> None:
    """One line per saved run: its label, worst-joint RMS and largest error, saturation, status."""
    width = max(12, *(len(r["run"]) + 1 for r in records))
    print(f"{'run':>{width}s} {'RMS worst':>10s} {'max error':>10s} {'saturated':>9s}  status")
    for r in records:
        status = r["status"] + ("" if r["status"] == "ok" else f" ({r['cause']})")
        rms = max(r["rms_error_rad"]) if r["rms_error_rad"] else float("nan")
        print(
            f"{r['run']:>{width}s} {rms:10.3e} {r['max_error_rad']:10.3e} "
            f"{r['saturated_fraction']:9.1%}  {status}"
        )
