"""Sweeps on Dask: a planner (which points), a sampler (one closed-loop run per point, a pure
function of plain data) and a data handler (rows, tables, files), with Dask only in how the
sampler's calls are dispatched (do-mpc's sampling/ split).

A point is a dict of dotted config keys to values (`plan_grid`, `plan_monte_carlo`). A task is
the scenario as plain data: its flattened keys with the base overrides and the point applied,
and the file it came from (`scenario.schema.load_flat`), so a worker on another machine needs
the package installed, not the client's files. Each task builds its Setup, holds BLAS to one
thread and returns a plain dict row: results are identical to serial runs.

Sweeps and tuning share one dispatcher, `Dispatcher`: in this process (serial), on a
`dask.distributed.LocalCluster` of `workers` processes with one thread each (the default), or on
the running Dask scheduler at `scheduler`. Dask is an extra (``pip install
'npgmv-robotics[sweep]'``): it is imported only when a cluster is asked for.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
import warnings
from collections.abc import Callable, Generator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from npgmv_robotics.analysis.closed_loop import analyze
from npgmv_robotics.errors import ConfigError, RunStopped, one_line
from npgmv_robotics.loop.metrics import metrics
from npgmv_robotics.scenario.schema import apply_override, load_flat, parse_override, validate
from npgmv_robotics.scenario.setup import Setup

__all__ = [
    "Dispatcher",
    "plan_grid",
    "plan_monte_carlo",
    "combine",
    "parse_grid",
    "parse_vary",
    "make_tasks",
    "run_point",
    "run_serial",
    "run_on_dask",
    "write_rows",
    "ROW_KEYS",
    "INTEGER_KEYS",
]

# keys whose values are integers (a Monte Carlo draw is rounded)
INTEGER_KEYS = (
    "controller.horizon",
    "plant.delay",
    "controller.delay",
    "plant.substeps",
    "plant.seed",
)
ROW_KEYS = (
    "index",
    "status",
    "error",
    "rms_error_max_rad",
    "max_error_rad",
    "saturated_fraction",
    "pole_radius",
    "delay_margin",
    "inertia_margin_low",
    "inertia_margin_high",
    "step_time_us_median",
    "wall_s",
)


# ------------------------------------------------------------------ the planner
def _literal(key: str, text: str) -> Any:
    return parse_override(f"{key}={text}")[1]


def parse_grid(items: Sequence[str]) -> dict[str, list]:
    """['controller.rho=1,0.1', ...] -> {'controller.rho': [1, 0.1], ...} (TOML literals)."""
    grid: dict[str, list] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise ConfigError("--grid", f"expected KEY=V1,V2,..., got {item!r}")
        if key in grid:
            raise ConfigError("--grid", f"{key} given twice")
        grid[key] = [_literal(key, v.strip()) for v in values.split(",")]
    return grid


def parse_vary(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """['plant.mass_scale=0.8:1.2', ...] -> {'plant.mass_scale': (0.8, 1.2), ...}."""
    vary: dict[str, tuple[float, float]] = {}
    for item in items:
        key, sep, span = item.partition("=")
        lo, colon, hi = span.partition(":")
        key = key.strip()
        try:
            bounds = (float(lo), float(hi))
        except ValueError:
            bounds = None
        if (
            not sep
            or not colon
            or bounds is None
            or not all(map(math.isfinite, bounds))
            or bounds[0] > bounds[1]
        ):
            raise ConfigError("--vary", f"expected KEY=LO:HI with finite LO <= HI, got {item!r}")
        vary[key] = bounds
    return vary


def plan_grid(grid: Mapping[str, Sequence]) -> list[dict]:
    """Every combination of the grid's values (the first key varies slowest)."""
    if not grid:
        return [{}]
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def plan_monte_carlo(
    vary: dict[str, tuple[float, float]], samples: int, seed: int = 0
) -> list[dict]:
    """`samples` seeded uniform draws of every varied key (integers rounded for
    INTEGER_KEYS)."""
    if not vary:
        return [{}]
    if samples < 1:
        raise ConfigError("--samples", f"must be >= 1, got {samples}")
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(samples):
        point = {}
        for key, (lo, hi) in vary.items():
            x = float(rng.uniform(lo, hi))
            point[key] = int(round(x)) if key in INTEGER_KEYS else x
        points.append(point)
    return points


def combine(grid_points: list[dict], mc_points: list[dict]) -> list[dict]:
    """The grid crossed with the Monte Carlo samples (each grid point at every sample)."""
    return [{**g, **m} for g in grid_points for m in mc_points]


def make_tasks(spec: str, overrides: Sequence[str], points: list[dict]) -> list[dict]:
    """One task (plain data) per point, every one validated here, before anything runs: a bad key
    or value is refused naming the key, and the first point's Setup is built (robot, reference)
    so that such errors too come before the sweep."""
    flat, source = load_flat(spec, overrides)
    tasks: list[dict[str, Any]] = []
    for i, point in enumerate(points):
        task_flat = dict(flat)
        for key, value in point.items():
            apply_override(task_flat, key, value)
        validate(task_flat, source)
        tasks.append({"index": i, "point": dict(point), "flat": task_flat, "source": str(source)})
    if tasks:
        Setup.from_config(validate(tasks[0]["flat"], source))
    return tasks


# ------------------------------------------------------------------ the sampler
def run_point(task: dict, margins: bool = True) -> dict:
    """One closed-loop run of a task (on the same code path as `run`), as a plain dict row: the
    swept values, RMS per joint, max error, saturation, the margins of `analyze` for the
    scenario's controller, the step time, a status ("ok", "unstable" when the predicted pole
    radius is >= 1 or the run stopped, "error" with the message), never an exception."""
    row: dict[str, Any] = {"index": task["index"], **task["point"], "status": "ok", "error": None}
    t0 = time.perf_counter()
    with threadpool_limits(limits=1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            config = validate(task["flat"], Path(task["source"]))
            setup = Setup.from_config(config)
            kind = config.controller.type
            horizon = config.controller.horizon if kind == "npgmv" else None
            if margins:
                m = analyze(setup, (kind,))["controllers"][0]
                interval = m["inertia_margin"] or [None, None]
                row.update(
                    pole_radius=m["worst_radius"],
                    delay_margin=m["delay_margin"],
                    inertia_margin_low=interval[0],
                    inertia_margin_high=interval[1],
                )
            record = metrics(setup.run(), setup.loop.tau_limit, horizon=horizon)
            row.update(
                rms_error_rad=record["rms_error_rad"],
                rms_error_max_rad=max(record["rms_error_rad"]),
                max_error_rad=record["max_error_rad"],
                saturated_fraction=record["saturated_fraction"],
                step_time_us_median=record["step_time_us_median"],
            )
            if margins and row["pole_radius"] >= 1.0:
                row["status"] = "unstable"
        except RunStopped as exc:
            row.update(status="unstable", error=one_line(exc))
        except Exception as exc:  # a failed point is a row, not a crashed sweep
            row.update(
                status="error",
                error=f"{type(exc).__name__}: {one_line(exc)}"
                if not isinstance(exc, ConfigError)
                else one_line(exc),
            )
    row["wall_s"] = time.perf_counter() - t0
    return row


# ------------------------------------------------------------------ dispatch
def open_dask(workers: int | None, scheduler: str | None):
    """(client, cluster): a LocalCluster of `workers` processes with one thread each (default
    2; cluster is then to be closed after the client), or a client of the running cluster at
    `scheduler` (cluster None). A bad count or an unreachable scheduler is one ConfigError."""
    from dask.distributed import Client, LocalCluster

    if workers is not None and workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {workers}")
    if scheduler is None:
        cluster = LocalCluster(
            n_workers=workers or 2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=50,
        )
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout=10), None
    except (OSError, TimeoutError) as exc:
        raise ConfigError(
            "--scheduler", f"cannot reach the Dask scheduler at {scheduler!r} ({one_line(exc)})"
        ) from None


class Dispatcher:
    """Where the sampler's calls run, for sweeps and tuning alike: in this process (`serial`),
    on a LocalCluster of `workers` processes with one thread each (default 2), or on the running
    Dask scheduler at `scheduler`. Each call is a pure function of plain data, so the results do
    not depend on where it ran. Use it as a context manager (the cluster is closed after)."""

    def __init__(
        self, workers: int | None = None, scheduler: str | None = None, serial: bool = False
    ) -> None:
        self.client = self.cluster = None
        if not serial:
            self.client, self.cluster = open_dask(workers, scheduler)

    def map(self, function: Callable[..., Any], tasks: Sequence[Any], **kwargs: Any) -> list:
        """function(task, **kwargs) for every task, the results in the tasks' order."""
        if self.client is None:
            return [function(task, **kwargs) for task in tasks]
        return self.client.gather(self.client.map(function, tasks, pure=False, **kwargs))

    def as_completed(
        self, function: Callable[..., Any], tasks: Sequence[Any], **kwargs: Any
    ) -> Generator[Any, None, None]:
        """function(task, **kwargs) for every task, each result as soon as it is ready (in the
        tasks' order when serial); what has not finished is cancelled if the caller stops (an
        exception, Ctrl-C)."""
        if self.client is None:
            for task in tasks:
                yield function(task, **kwargs)
            return
        from dask.distributed import as_completed

        futures = self.client.map(function, tasks, pure=False, **kwargs)
        try:
            for future in as_completed(futures):
                yield future.result()
        except BaseException:
            self.client.cancel(futures)
            raise

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        self.client = self.cluster = None

    def __enter__(self) -> Dispatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _collect(
    dispatcher: Dispatcher,
    tasks: list[dict],
    margins: bool,
    progress: Callable[[int, int], None] | None,
) -> tuple[list[dict], bool]:
    """(rows sorted by index, interrupted): Ctrl-C keeps the rows finished by then."""
    rows: list[dict] = []
    try:
        with contextlib.closing(dispatcher.as_completed(run_point, tasks, margins=margins)) as done:
            for row in done:
                rows.append(row)
                if progress:
                    progress(len(rows), len(tasks))
    except KeyboardInterrupt:
        return sorted(rows, key=lambda r: r["index"]), True
    return sorted(rows, key=lambda r: r["index"]), False


def run_serial(
    tasks: list[dict], margins: bool = True, progress: Callable[[int, int], None] | None = None
) -> list[dict]:
    """Run the tasks one after the other in this process; the rows in the tasks' order."""
    with Dispatcher(serial=True) as dispatcher:
        rows, interrupted = _collect(dispatcher, tasks, margins, progress)
    if interrupted:
        raise KeyboardInterrupt
    return rows


def run_on_dask(
    tasks: list[dict],
    workers: int | None = None,
    scheduler: str | None = None,
    margins: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], bool]:
    """Run the tasks as Dask tasks: on a LocalCluster of `workers` processes (one thread each,
    default 2) or on the cluster at `scheduler`. Returns (rows sorted by index, interrupted):
    Ctrl-C cancels what has not finished and keeps the finished rows."""
    with Dispatcher(workers, scheduler) as dispatcher:
        return _collect(dispatcher, tasks, margins, progress)


# ------------------------------------------------------------------ the data handler
def _flat_row(row: dict, n_joints: int) -> dict:
    out = {k: v for k, v in row.items() if k != "rms_error_rad"}
    rms = row.get("rms_error_rad") or [None] * n_joints
    for j in range(n_joints):
        out[f"rms_error_joint{j + 1}_rad"] = rms[j] if j < len(rms) else None
    return out


def table_columns(rows: list[dict]) -> tuple[list[str], int]:
    n = max((len(r.get("rms_error_rad") or []) for r in rows), default=0)
    swept = [k for r in rows for k in r if k not in ROW_KEYS and k != "rms_error_rad"]
    swept = list(dict.fromkeys(swept))
    return (
        [
            "index",
            *swept,
            "status",
            *[f"rms_error_joint{j + 1}_rad" for j in range(n)],
            *[k for k in ROW_KEYS if k not in ("index", "status")],
        ],
        n,
    )


def write_rows(rows: list[dict], path: str) -> None:
    """Rows to a Parquet (.parquet, pyarrow) or CSV (.csv) file, one column per swept key and
    per metric (RMS per joint as rms_error_joint<j>_rad)."""
    columns, n = table_columns(rows)
    flat = [_flat_row(r, n) for r in rows]
    if path.endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: [r.get(c) for r in flat] for c in columns})
        pq.write_table(table, path)
    elif path.endswith(".csv"):
        import csv

        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            for r in flat:
                writer.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in columns})
    else:
        raise ConfigError("--out", f"must end in .parquet or .csv, got {path!r}")
