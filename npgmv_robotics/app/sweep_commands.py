"""`npgmv-robotics sweep` and `tune`: the CLI side of analysis/sweep.py and analysis/tune.py
(argument checks before anything runs, the table, the heatmap, the files)."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence

import numpy as np

from npgmv_robotics.app.arguments import scenario_arguments
from npgmv_robotics.errors import ConfigError

__all__ = [
    "add_sweep_parser",
    "add_tune_parser",
    "sweep_command",
    "tune_command",
    "plot_heatmap",
    "check_output_path",
]


def check_output_path(path: str | None, key: str, suffixes: Sequence[str]) -> None:
    from npgmv_robotics.app.outputs import check_output

    check_output(path, key, suffixes)


def _dispatch(p) -> None:
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="processes of the local Dask cluster, one thread each (default 2)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask cluster whose "
        "scheduler is at ADDRESS (e.g. tcp://10.0.0.5:8786) instead",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")


def add_sweep_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="closed-loop runs over a grid and/or Monte Carlo model "
        "errors, as Dask tasks; one row per run",
    )
    scenario_arguments(p, "override a config key for every point (repeatable)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="sweep a key over values (repeatable: the grid is their product)",
    )
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=LO:HI",
        help="draw a key uniformly in [LO, HI] (repeatable), --samples times",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=10,
        metavar="N",
        help="Monte Carlo samples for --vary (default 10)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo draws")
    p.add_argument(
        "--no-margins",
        dest="margins",
        action="store_false",
        help="skip the closed-loop margins of each point (faster)",
    )
    p.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    p.add_argument("--out", metavar="FILE", help="write the rows to FILE.parquet or FILE.csv")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="a heatmap of the worst RMS error over the first two grid keys (a line over one)",
    )
    _dispatch(p)


def add_design_parser(sub) -> None:
    """`design`: tune NPGMV for the scenario's [uncertainty] set (a closed-form first guess,
    the modelled delay searched too, the reference fed forward), 48 trials by default."""
    add_tune_parser(
        sub,
        "design",
        "find the NPGMV design with the best nominal tracking that is certified for the "
        "scenario's [uncertainty] set (robust pole radius < 1 at every corner and pose)",
        trials=48,
    )


def add_tune_parser(sub, name: str = "tune", about: str | None = None, trials: int = 100) -> None:
    p = sub.add_parser(
        name,
        help=about
        or "search the design (rho, N, K_P, K_D, lambda, ...) with "
        "Optuna, trials evaluated on Dask, under margin constraints (certified for the "
        "scenario's [uncertainty] set)",
    )
    p.set_defaults(design=name == "design")
    scenario_arguments(p, "override a config key (repeatable)")
    p.add_argument(
        "--controller",
        choices=("npgmv", "computed_torque"),
        default="npgmv",
        help="the controller whose design is searched (default npgmv)",
    )
    p.add_argument("--trials", type=int, default=trials, metavar="N", help="Optuna trials")
    p.add_argument(
        "--objective",
        choices=("rms", "worst"),
        default="rms",
        help="rms: the largest per-joint RMS error of the nominal run; worst: the "
        "largest max error",
    )
    p.add_argument(
        "--robust",
        type=int,
        default=0,
        metavar="SAMPLES",
        help="score each trial by its worst over SAMPLES seeded model errors (mass "
        "scale 0.8-1.2, payload 0-1 kg, 0-1 sample of unmodelled delay)",
    )
    p.add_argument(
        "--min-delay-margin",
        type=int,
        default=0,
        metavar="D",
        help="require a predicted delay margin of at least D samples",
    )
    p.add_argument(
        "--min-inertia-margin",
        type=float,
        default=1.25,
        metavar="F",
        help="require the loop to stay stable for plant masses from 1/F to F times "
        "nominal (default 1.25)",
    )
    p.add_argument("--seed", type=int, default=0, help="Optuna's seed")
    p.add_argument(
        "--batch",
        type=int,
        default=4,
        metavar="B",
        help="trials asked and told together (the result does not depend on --workers)",
    )
    p.add_argument("--out", metavar="FILE.toml", help="write the best design as a scenario")
    if name == "design":
        p.add_argument(
            "--cache",
            action="store_true",
            help="keep the best design for this arm's robust default: later runs with "
            'controller.design = "robust" take it (analysis/design_cache.py; in '
            "$NPGMV_DESIGN_CACHE, default ~/.cache/npgmv-robotics/designs)",
        )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    _dispatch(p)


def _dask_logs_warnings_only() -> None:
    """distributed's logger in this process at WARNING: its INFO lines (a comm closed as the
    cluster shuts down after a Ctrl-C or SIGTERM, with a CommClosedError traceback: seen under
    load) are not the user's; its warnings (a version mismatch with a scheduler) still are. The
    cluster's own processes are at CRITICAL already (open_dask's silence_logs)."""
    import logging

    logger = logging.getLogger("distributed")
    if logger.getEffectiveLevel() < logging.WARNING:
        logger.setLevel(logging.WARNING)


def _say(args):
    """One line on stderr per stage, unless --quiet or --json."""
    if args.quiet or args.json:
        return None
    return lambda msg: print(f"npgmv-robotics: {msg}", file=sys.stderr, flush=True)


def _progress(args, label: str):
    from npgmv_robotics.loop.simulate import stderr_progress

    return None if (args.quiet or args.json) else stderr_progress(label)


def plot_heatmap(rows: list[dict], grid: dict, path: str, value: str = "rms_error_max_rad") -> None:
    """The worst per-joint RMS error over the first two grid keys (log colour scale; failed or
    unstable points hatched grey), or against the one grid key."""
    from matplotlib.colors import LogNorm

    from npgmv_robotics.app.report import new_figure  # no pyplot, no backend switched

    keys = list(grid)
    if not keys:
        raise ConfigError("--plot", "needs at least one --grid key")
    fig = new_figure(figsize=(7.5, 5.5))
    ax = fig.subplots()
    if len(keys) == 1:
        xs = grid[keys[0]]
        ys = [
            np.nanmin([r.get(value) or np.nan for r in rows if r.get(keys[0]) == x] or [np.nan])
            for x in xs
        ]
        ax.semilogy(range(len(xs)), ys, "o-")
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels([str(x) for x in xs])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(value)
    else:
        kx, ky = keys[0], keys[1]
        xs, ys = grid[kx], grid[ky]
        Z = np.full((len(ys), len(xs)), np.nan)
        for r in rows:
            if (
                r.get(kx) in xs
                and r.get(ky) in ys
                and r.get("status") == "ok"
                and r.get(value) is not None
            ):
                i, j = ys.index(r[ky]), xs.index(r[kx])
                Z[i, j] = np.nanmax([Z[i, j], r[value]])
        finite = Z[np.isfinite(Z)]
        norm = (
            LogNorm(vmin=finite.min(), vmax=finite.max())
            if finite.size and finite.min() > 0
            else None
        )
        ax.set_facecolor("0.85")
        im = ax.imshow(Z, origin="lower", aspect="auto", norm=norm, cmap="viridis")
        for i in range(len(ys)):
            for j in range(len(xs)):
                z = Z[i, j]
                light = not np.isfinite(z) or (norm is not None and norm(z) > 0.6)
                ax.text(
                    j,
                    i,
                    "x" if not np.isfinite(z) else f"{z:.1e}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="k" if light else "w",
                )
        ax.set_xticks(range(len(xs)))
        ax.set_xticklabels([str(x) for x in xs])
        ax.set_yticks(range(len(ys)))
        ax.set_yticklabels([str(y) for y in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        fig.colorbar(im, ax=ax, label=f"{value} (x: unstable or failed)")
    ax.set_title(f"sweep: {value}" + (" (worst over the other keys)" if len(keys) > 2 else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _sweep_table(rows: list[dict], keys: list[str]) -> str:
    head = " ".join(f"{k:>22s}" for k in keys)
    lines = [
        f"{'#':>4s} {head} {'status':>9s} {'RMS max rad':>11s} {'radius':>7s} {'delay m.':>8s}"
    ]
    for r in rows:
        vals = " ".join(f"{str(r.get(k)):>22s}" for k in keys)
        rms = "-" if r.get("rms_error_max_rad") is None else f"{r['rms_error_max_rad']:.3e}"
        rad = "-" if r.get("pole_radius") is None else f"{r['pole_radius']:.4f}"
        dm = "-" if r.get("delay_margin") is None else str(r["delay_margin"])
        line = f"{r['index']:4d} {vals} {r['status']:>9s} {rms:>11s} {rad:>7s} {dm:>8s}"
        if r.get("error"):
            line += f"  {r['error']}"
        lines.append(line)
    return "\n".join(lines)


def _warn_rows(rows: list[dict], shown: int = 20) -> None:
    """One warning line on stderr per row that is not ok (unstable or an error), under --json
    and --quiet too (a verdict is not progress); past `shown` rows, one line says how many
    more."""
    bad = [r for r in rows if r.get("status") != "ok"]
    for r in bad[:shown]:
        point = ", ".join(f"{k}={r[k]}" for k in r if "." in k and k != "rms_error_rad")
        why = f": {r['error']}" if r.get("error") else ""
        print(
            f"npgmv-robotics: warning: sweep run {r['index']} ({point}): {r['status']}{why}",
            file=sys.stderr,
            flush=True,
        )
    if len(bad) > shown:
        print(
            f"npgmv-robotics: warning: sweep: {len(bad) - shown} more runs not ok "
            "(their status is in the rows)",
            file=sys.stderr,
            flush=True,
        )


def sweep_command(args) -> int:
    from npgmv_robotics.analysis.sweep import (
        check_runs,
        check_scheduler,
        check_seed,
        check_workers,
        combine,
        count_points,
        make_tasks,
        parse_grid,
        parse_vary,
        plan_grid,
        plan_monte_carlo,
        run_here,
        run_on_dask,
        write_rows,
    )
    from npgmv_robotics.app.extras import require
    from npgmv_robotics.app.outputs import atomic_output, plot_formats
    from npgmv_robotics.app.signals import kept

    if not args.serial:  # the extra named before any work (and before "runs on ... Dask")
        require("sweep", "dask", "distributed")
        _dask_logs_warnings_only()
    if args.out and args.out.lower().endswith(".parquet"):
        require(f"--out {args.out}", "pyarrow", extra="sweep")
    check_output_path(args.out, "--out", (".parquet", ".csv"))
    if args.plot:  # plot_formats asks matplotlib: only when a figure is wanted
        check_output_path(args.plot, "--plot", plot_formats())
    check_seed(args.seed)
    if not args.serial:
        check_workers(args.workers)
        if args.scheduler is not None:
            check_scheduler(args.scheduler)
    grid, vary = parse_grid(args.grid), parse_vary(args.vary)
    if args.plot and not grid and not vary:
        raise ConfigError("--plot", "needs a --grid key (a heatmap) or a --vary key (a box plot)")
    if vary and args.samples < 1:
        raise ConfigError("--samples", f"must be >= 1, got {args.samples}")
    shape = " x ".join(str(len(v)) for v in grid.values())
    if vary and args.samples > 1:
        what = f"{args.samples} Monte Carlo samples" + (f" x {shape} grid points" if grid else "")
        key = "--samples"
    else:
        what, key = f"{shape} grid points", "--grid"
    check_runs(count_points(grid, vary, args.samples), key, what)  # before planning them
    points = combine(plan_grid(grid), plan_monte_carlo(vary, args.samples, args.seed))
    workers = 1 if args.serial else (args.workers or 2)
    tasks = make_tasks(args.config, args.overrides, points, workers=workers, key=key)
    say = _say(args)
    if say:
        where = (
            "in this process"
            if args.serial
            else f"on the Dask cluster at {args.scheduler}"
            if args.scheduler is not None
            else f"on a local Dask cluster of {args.workers or 2} workers"
        )
        say(f"sweep: {len(tasks)} runs {where}")
    progress = _progress(args, "sweep")
    if args.serial:
        rows, interrupted = run_here(tasks, args.margins, progress)
    else:
        rows, interrupted = run_on_dask(tasks, args.workers, args.scheduler, args.margins, progress)
    _warn_rows(rows)
    if args.out and (rows or interrupted is None):
        with atomic_output(args.out, "--out") as tmp:
            write_rows(rows, tmp)
        if say and interrupted is None:
            say(f"wrote {args.out} ({len(rows)} rows)")
    if args.plot and interrupted is None:
        with atomic_output(args.plot, "--plot") as tmp:
            if grid:
                plot_heatmap(rows, grid, tmp)
            else:  # Monte Carlo alone: the spread of the worst-joint RMS (app/sweep_plots.py)
                from npgmv_robotics.app.sweep_plots import plot_samples

                plot_samples(rows, vary, tmp)
        if say:
            say(f"wrote {args.plot}")
    keys = list(dict.fromkeys([*grid, *vary]))
    print(json.dumps(rows) if args.json else _sweep_table(rows, keys), flush=True)
    if vary and not args.json and rows:  # Monte Carlo: mean, worst, quantiles, failures
        from npgmv_robotics.analysis.sweep_summary import format_summary, summarize

        print(format_summary(summarize(rows)), flush=True)
    if interrupted is not None:
        kept_in = [w for w in (args.out if rows else None, "stdout") if w]
        told = (
            f"sweep: {len(rows)} of {len(tasks)} runs finished, kept ({', '.join(kept_in)})"
            if rows
            else f"sweep: none of the {len(tasks)} runs finished"
        )
        raise kept(interrupted, told + ("; no --plot of a partial sweep" if args.plot else ""))
    return 0


def _say_no_feasible(result: dict) -> None:
    """Nothing feasible is said on stderr whatever --quiet and --json say: it is the outcome."""
    print(
        f"npgmv-robotics: tune: no feasible design in {len(result['trials'])} trials: raise "
        "--trials, or relax --min-delay-margin / --min-inertia-margin",
        file=sys.stderr,
        flush=True,
    )


def _check_cache(args) -> None:
    """Before any trial: `design --cache` can keep what it finds (an NPGMV design, an arm loaded
    from a URDF file, a writable cache folder); one ConfigError naming --cache otherwise."""
    from npgmv_robotics.analysis.design_cache import check_cache_writable, design_key
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup

    if args.controller != "npgmv":
        raise ConfigError("--cache", "keeps NPGMV designs only (the robust default's)")
    setup = Setup.from_config(load_config(args.config, args.overrides))
    if design_key(setup.config, setup.robot.urdf_path) is None:
        raise ConfigError("--cache", f"{setup.robot.name} was not loaded from a URDF file")
    check_cache_writable()


def tune_command(args) -> int:
    from npgmv_robotics.analysis.sweep import check_scheduler, check_seed
    from npgmv_robotics.analysis.tune import format_result, tune, write_scenario
    from npgmv_robotics.app.extras import require
    from npgmv_robotics.app.outputs import atomic_output
    from npgmv_robotics.app.signals import kept
    from npgmv_robotics.app.text_width import fit

    require("design" if args.design else "tune", "optuna", "dask", "distributed")
    _dask_logs_warnings_only()
    check_output_path(args.out, "--out", (".toml",))
    cache = getattr(args, "cache", False)
    if cache:
        _check_cache(args)
    check_seed(args.seed)
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    say = _say(args)

    def keep(result: dict) -> bool:
        """Write the best design, if any, to --out; True if written."""
        if not (args.out and result["best"] is not None):
            return False
        with atomic_output(args.out, "--out") as tmp:
            write_scenario(result, tmp, final_path=args.out)
        return True

    try:
        result = tune(
            args.config,
            args.overrides,
            controller=args.controller,
            trials=args.trials,
            objective=args.objective,
            robust=args.robust,
            min_delay_margin=args.min_delay_margin,
            min_inertia_margin=args.min_inertia_margin,
            seed=args.seed,
            batch=args.batch,
            workers=args.workers,
            scheduler=args.scheduler,
            say=say,
            progress=_progress(args, "design" if args.design else "tune"),
            out=args.out,
            design=args.design,
        )
    except KeyboardInterrupt as exc:  # SIGTERM too: the best design so far is kept
        partial = getattr(exc, "result", None)
        if partial is None:
            raise
        wrote = keep(partial)
        print(json.dumps(partial) if args.json else fit(format_result(partial)), flush=True)
        best = partial["best"]
        told = f"tune: {len(partial['trials'])} of {args.trials} trials done"
        if best is None:
            told += ", none feasible yet"
        else:
            told += f"; the best so far (trial {best['number']}) kept"
            told += f" in {args.out} and on stdout" if wrote else " on stdout"
        if cache:
            told += " (--cache keeps nothing from an interrupted search)"
        raise kept(exc, told) from None
    wrote = keep(result)
    if wrote and say:
        say(f"wrote {args.out}")
    failed = None
    if cache and result["best"] is not None:
        from npgmv_robotics.analysis.tune import cache_design

        try:
            result["cached"] = str(cache_design(result))
        except (ConfigError, OSError) as exc:  # said after the result, which is not lost
            failed = exc
    print(json.dumps(result) if args.json else fit(format_result(result)))
    if failed is not None:
        if isinstance(failed, ConfigError):
            raise failed
        raise ConfigError("--cache", f"cannot keep the design: {failed}") from None
    if result.get("cached") and say:
        say(f"kept the design in {result['cached']}: the robust default of this arm takes it")
    if result["best"] is None:
        _say_no_feasible(result)
        return 1
    return 0
