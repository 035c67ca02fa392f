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
import logging
import math
import os
import signal
import threading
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
from npgmv_robotics.loop.run_io import joint_units
from npgmv_robotics.scenario.budget import duration_text, estimate_run_s
from npgmv_robotics.scenario.schema import apply_override, load_flat, parse_override, validate
from npgmv_robotics.scenario.setup import Setup, npgmv_is_structured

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
    "run_here",
    "run_on_dask",
    "write_rows",
    "ROW_KEYS",
    "INTEGER_KEYS",
    "MAX_RUNS",
    "MAX_SWEEP_S",
    "MAX_SEED",
    "check_runs",
    "check_seed",
    "check_workers",
    "check_sweep_time",
    "run_estimate_s",
    "check_scheduler",
    "count_points",
    "signals_deferred",
]

# ------------------------------------------------------------------ the budget of a sweep
MAX_RUNS = 100_000  # closed-loop runs of one sweep or tune (each task is held in memory)
MAX_SWEEP_S = 24 * 3600.0  # what a sweep or a tune may take, estimated with scenario.budget
MAX_SEED = 2**32 - 1  # NumPy's legacy RandomState (Optuna's samplers) takes 32-bit seeds
WORKERS_PER_CPU = 4  # local worker processes per CPU (each a Python with NumPy and Pinocchio)
CONNECT_TIMEOUT_S = 10.0  # to reach a Dask scheduler and hear it answer
# what the local cluster's worker processes start with (a Nanny passes the config it was
# created under to its worker)
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


def check_seed(seed: object, key: str = "--seed") -> int:
    """A seed is an integer in 0..MAX_SEED (what every generator used here takes)."""
    if (
        isinstance(seed, bool)
        or not isinstance(seed, (int, np.integer))
        or not (0 <= seed <= MAX_SEED)
    ):
        raise ConfigError(key, f"must be an integer in 0..{MAX_SEED}, got {seed!r}")
    return int(seed)


def count_points(grid: Mapping[str, Sequence], vary: Mapping, samples: int) -> int:
    """How many runs a sweep plans (the grid's product times the Monte Carlo samples), without
    planning them."""
    n = math.prod(len(v) for v in grid.values())
    return n * (samples if vary else 1)


def check_runs(runs: int, key: str, what: str) -> None:
    """Refuse, before anything is planned, more than MAX_RUNS closed-loop runs (`what` says
    where the count comes from)."""
    if runs > MAX_RUNS:
        raise ConfigError(key, f"{what} make {runs} runs; the limit is {MAX_RUNS}")


def run_estimate_s(setup: Setup, config=None) -> float:
    """Seconds for one run of `config` (default: the setup's, whose plant is then asked for the
    substeps it chooses: `Setup.estimate_run_s`) on the setup's arm and reference
    (scenario.budget.estimate_run_s)."""
    if config is None or config is setup.config:  # the plant's own substeps counted too
        return float(setup.estimate_run_s())
    return estimate_run_s(
        config,
        setup.robot.nv,
        setup.reference.n_samples,
        structured=npgmv_is_structured(config, setup.robot),
    )


def check_sweep_time(total_s: float, runs: int, workers: int, key: str, what: str) -> float:
    """Refuse `runs` runs estimated to take `total_s` seconds on one core, shared among
    `workers`, when that is more than MAX_SWEEP_S; returns the estimate in seconds."""
    wall = total_s / max(1, workers)
    if wall > MAX_SWEEP_S:
        raise ConfigError(
            key,
            f"{what} make {runs} runs of about {duration_text(total_s / max(runs, 1))} each: "
            f"about {duration_text(wall)} on {workers} worker{'s' * (workers != 1)}; the limit "
            f"is {duration_text(MAX_SWEEP_S)}",
        )
    return wall


def check_workers(workers: object) -> None:
    """At least 1 local worker process, at most WORKERS_PER_CPU per CPU."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {workers}")
    cpus = os.cpu_count() or 1
    if workers > WORKERS_PER_CPU * cpus:
        raise ConfigError(
            "--workers",
            f"{workers} processes on {cpus} CPU{'s' * (cpus != 1)}; the limit is "
            f"{WORKERS_PER_CPU * cpus} ({WORKERS_PER_CPU} per CPU)",
        )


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
    n = math.prod(len(v) for v in grid.values())
    check_runs(n, "--grid", " x ".join(str(len(v)) for v in grid.values()) + " points")
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def plan_monte_carlo(
    vary: dict[str, tuple[float, float]], samples: int, seed: int = 0
) -> list[dict]:
    """`samples` seeded uniform draws of every varied key (integers rounded for
    INTEGER_KEYS)."""
    if not vary:
        return [{}]
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ConfigError("--samples", f"must be an integer >= 1, got {samples!r}")
    check_runs(samples, "--samples", f"{samples} Monte Carlo samples")
    rng = np.random.default_rng(check_seed(seed))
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
    if len(grid_points) > 1 and len(mc_points) > 1:
        check_runs(
            len(grid_points) * len(mc_points),
            "--samples",
            f"{len(grid_points)} grid points x {len(mc_points)} samples",
        )
    return [{**g, **m} for g in grid_points for m in mc_points]


def make_tasks(
    spec: str,
    overrides: Sequence[str],
    points: list[dict],
    workers: int = 1,
    key: str = "--grid",
) -> list[dict]:
    """One task (plain data) per point, every one validated here, before anything runs: a bad key
    or value is refused naming the key, and the first point's Setup is built (robot, reference)
    so that such errors too come before the sweep, and the sweep's time is estimated from it
    (on `workers` processes) and refused beyond MAX_SWEEP_S (naming `key`)."""
    check_runs(len(points), key, f"{len(points)} points")
    flat, source = load_flat(spec, overrides)
    tasks: list[dict[str, Any]] = []
    total_s, setup = 0.0, None
    for i, point in enumerate(points):
        task_flat = dict(flat)
        for name, value in point.items():
            apply_override(task_flat, name, value)
        config = validate(task_flat, source)
        if setup is None:
            setup = Setup.from_config(config)
            total_s += run_estimate_s(setup)
        else:
            total_s += run_estimate_s(setup, config)  # each point's own substeps, horizon, ...
        tasks.append({"index": i, "point": dict(point), "flat": task_flat, "source": str(source)})
    check_sweep_time(total_s, len(points), workers, key, f"{len(points)} points")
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
            kinds = setup.robot.joint_kinds()
            row[JOINTS_KEY] = [
                [name, joint_units(kind)["position"]]
                for name, kind in zip(setup.robot.joint_names_v, kinds)
            ]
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
_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_deferred(ignore_sigint: bool = False) -> Generator[list[int], None, None]:
    """SIGINT and SIGTERM noted inside the block and delivered when it ends (the previous
    handler called, or the signal raised again under the default one): for what must not be
    cut in the middle, a Dask cluster starting or closing (a Ctrl-C in its start-up leaves
    workers half-started, and an AssertionError at exit). ignore_sigint: SIGINT is ignored
    instead, which the processes started in the block inherit and keep (Dask's workers: a
    Ctrl-C at the terminal reaches the whole process group, and this process closes them); a
    Ctrl-C in the block itself (a local cluster's start, about a second) is then lost. Outside
    the main thread the block runs as it is. Yields the list of the signals noted so far."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous: dict[int, Any] = {s: signal.getsignal(s) for s in _SIGNALS}

    def note(signum, frame) -> None:
        caught.append(signum)

    for sig in _SIGNALS:
        signal.signal(sig, note)
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield caught
    finally:
        for number, handler in previous.items():
            signal.signal(number, signal.SIG_DFL if handler is None else handler)
    if caught:
        signum = caught[0]
        handler = previous[signum]
        if callable(handler):
            handler(signum, None)
        elif handler != signal.SIG_IGN:
            os.kill(os.getpid(), signum)


def check_scheduler(address: object) -> str:
    """A Dask scheduler's address as `tcp://HOST:PORT` (or HOST:PORT): anything else is refused
    in one line naming --scheduler before any connection (TLS needs certificates this command
    does not take; an in-process address names no scheduler a new process can reach; a web
    address is the dashboard's, not the scheduler's)."""
    example = "tcp://HOST:PORT, e.g. tcp://10.0.0.5:8786"
    if not isinstance(address, str) or not address.strip():
        raise ConfigError("--scheduler", f"is empty: give the scheduler's address ({example})")
    text = address.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    scheme = scheme.lower()
    if scheme in ("http", "https"):
        raise ConfigError(
            "--scheduler",
            f"{address!r} is a web address (the dashboard's?): give the scheduler's own "
            f"address ({example}; port 8786 by default)",
        )
    if scheme == "tls":
        raise ConfigError(
            "--scheduler",
            f"{address!r}: TLS needs certificates, which this command does not take: use a "
            "tcp:// address, or call analysis.sweep from Python with a dask Client of your own",
        )
    if scheme == "inproc":
        raise ConfigError(
            "--scheduler",
            f"{address!r} is an in-process address: no scheduler runs in a new process; give "
            f"{example}, or leave --scheduler out for a local cluster",
        )
    if scheme != "tcp":
        raise ConfigError("--scheduler", f"{address!r}: only tcp:// is supported ({example})")
    host, colon, port = rest.rstrip("/").rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError("--scheduler", f"expected {example}, got {address!r}")
    return f"tcp://{rest.rstrip('/')}"


def _probe_scheduler(address: str, timeout: float) -> None:
    """Connect to `address`, hear it answer Dask's handshake and identify itself as a
    scheduler, all within `timeout` seconds (Dask's own connect timeout does not cover the
    handshake: a server that accepts and never answers would hang the client). Whatever
    answers otherwise (garbage, an HTTP server, a worker) is one ConfigError."""
    import asyncio

    from distributed.comm import connect

    async def ask() -> dict:
        comm = await connect(address, timeout=timeout)  # Dask's handshake included
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            with contextlib.suppress(Exception):
                await comm.close()

    async def bounded() -> dict:  # the handshake and the answer (TCP is checked before)
        return await asyncio.wait_for(ask(), timeout)

    try:
        asyncio.get_running_loop()
    except RuntimeError:  # no loop runs in this thread: the usual case, the CLI's
        pass
    else:  # called from a running event loop (a notebook): Dask's client alone decides
        return
    import socket

    where = f"the Dask scheduler at {address!r}"
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    try:  # first the TCP connection alone: refused, unreachable or silent are told apart
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = "no connection" if isinstance(exc, TimeoutError) else exc.strerror or exc
        raise ConfigError("--scheduler", f"cannot reach {where} ({reason})") from None
    try:
        answer = asyncio.run(bounded())
    except (TimeoutError, asyncio.TimeoutError):
        raise ConfigError(
            "--scheduler",
            f"{where} did not answer within {timeout:g} s (a server that accepts "
            "connections but does not speak Dask's protocol?)",
        ) from None
    except OSError as exc:
        raise ConfigError("--scheduler", f"cannot reach {where} ({one_line(exc)})") from None
    except Exception as exc:  # garbage read as a frame: MemoryError, ValueError, ...
        raise ConfigError(
            "--scheduler",
            f"{address!r} answered, but not as a Dask scheduler ({type(exc).__name__})",
        ) from None
    kind = answer.get("type") if isinstance(answer, dict) else None
    if kind != "Scheduler":
        raise ConfigError(
            "--scheduler",
            f"{address!r} is a Dask {kind}, not a scheduler"
            if isinstance(kind, str)
            else f"{address!r} answered, but not as a Dask scheduler",
        )


def open_dask(workers: int | None, scheduler: str | None):
    """(client, cluster): a LocalCluster of `workers` processes with one thread each (default
    2, at most WORKERS_PER_CPU per CPU; cluster is then to be closed after the client), or a
    client of the running cluster at `scheduler` (cluster None), reached and heard within
    CONNECT_TIMEOUT_S. A bad count, a bad address or a peer that is not a Dask scheduler is one
    ConfigError. Signals are deferred while the cluster starts, and its workers ignore SIGINT
    (this process closes them)."""
    import dask
    from dask.distributed import Client, LocalCluster

    check_workers(workers)
    if scheduler is None:
        failed: Exception | None = None
        # the workers' statistical profiler (a stack sample every 10 ms, in the event loop of
        # a worker whose one thread runs the task) is for Dask's dashboard, which is off: it
        # cost 5-8 % of a panda trial's CPU time (docs/benchmarks.md, target 3)
        with signals_deferred(ignore_sigint=True) as caught, dask.config.set(LOCAL_WORKER_CONFIG):
            try:
                cluster = LocalCluster(
                    n_workers=workers or 2,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=50,
                )
                try:
                    client = Client(cluster)
                except BaseException:
                    cluster.close()
                    raise
            except Exception as exc:
                if not caught:  # a failure of its own, not of workers killed by the signal
                    raise
                failed = exc
        if failed is not None:  # the signal was delivered and did not raise (ignored)
            raise RunStopped(f"the local Dask cluster did not start ({one_line(failed)})")
        return client, cluster
    address = check_scheduler(scheduler)
    with signals_deferred():
        _probe_scheduler(address, CONNECT_TIMEOUT_S)
        try:
            return Client(address, timeout=CONNECT_TIMEOUT_S), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                "--scheduler", f"cannot reach the Dask scheduler at {address!r} ({one_line(exc)})"
            ) from None


def _lost(exc: BaseException, dispatcher: Dispatcher) -> RunStopped:
    """A connection to the cluster lost while it ran (a worker or the scheduler gone)."""
    where = "the local Dask cluster" if dispatcher.cluster is not None else "the Dask scheduler"
    return RunStopped(f"lost the connection to {where} ({type(exc).__name__}: {one_line(exc)})")


class _DaskShutdownFilter(logging.Filter):
    """Drops asyncio's "Task exception was never retrieved" for distributed's AllExit: the
    client cancelling, as it closes, a gather that an interruption left waiting (a Ctrl-C or
    SIGTERM during a sweep or tune would otherwise print its traceback under the one line)."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return type(exc).__name__ != "AllExit"


_DASK_SHUTDOWN = _DaskShutdownFilter()


class Dispatcher:
    """Where the sampler's calls run, for sweeps and tuning alike: in this process (`serial`),
    on a LocalCluster of `workers` processes with one thread each (default 2), or on the running
    Dask scheduler at `scheduler`. Each call is a pure function of plain data, so the results do
    not depend on where it ran. Use it as a context manager (the cluster is closed after, with
    signals deferred). An interruption (KeyboardInterrupt, or a subclass for SIGTERM) cancels
    what has not finished and is raised again; a lost connection is a RunStopped."""

    def __init__(
        self, workers: int | None = None, scheduler: str | None = None, serial: bool = False
    ) -> None:
        self.client = self.cluster = None
        if not serial:
            logging.getLogger("asyncio").addFilter(_DASK_SHUTDOWN)  # once: the same object
            self.client, self.cluster = open_dask(workers, scheduler)

    def _cancel(self, futures: list) -> None:
        if self.client is not None:
            with signals_deferred(), contextlib.suppress(Exception):
                self.client.cancel(futures)

    def map(self, function: Callable[..., Any], tasks: Sequence[Any], **kwargs: Any) -> list:
        """function(task, **kwargs) for every task, the results in the tasks' order."""
        if self.client is None:
            return [function(task, **kwargs) for task in tasks]
        from distributed import KilledWorker

        futures = self.client.map(function, tasks, pure=False, **kwargs)
        try:
            return self.client.gather(futures)
        except KeyboardInterrupt:
            self._cancel(futures)
            raise
        except (OSError, KilledWorker) as exc:  # distributed's CommClosedError is an OSError
            self._cancel(futures)
            raise _lost(exc, self) from None

    def as_completed(
        self,
        function: Callable[..., Any],
        tasks: Sequence[Any],
        lost: Callable[[Any, BaseException], Any] | None = None,
        **kwargs: Any,
    ) -> Generator[Any, None, None]:
        """function(task, **kwargs) for every task, each result as soon as it is ready (in the
        tasks' order when serial); what has not finished is cancelled if the caller stops (an
        exception, Ctrl-C). lost(task, exc): the result of a task whose worker died under it
        (KilledWorker: a segfault, the OOM killer), instead of ending the run."""
        if self.client is None:
            for task in tasks:
                yield function(task, **kwargs)
            return
        from dask.distributed import as_completed
        from distributed import KilledWorker

        futures = self.client.map(function, tasks, pure=False, **kwargs)
        task_of = {future.key: task for future, task in zip(futures, tasks)}
        try:
            for future in as_completed(futures):
                try:
                    yield future.result()
                except KilledWorker as exc:
                    if lost is None:
                        raise _lost(exc, self) from None
                    yield lost(task_of[future.key], exc)
        except OSError as exc:
            self._cancel(futures)
            raise _lost(exc, self) from None
        except BaseException:
            self._cancel(futures)
            raise

    def close(self) -> None:
        """Close the client and the cluster (signals deferred meanwhile; what they say while
        closing is not the user's concern)."""
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        with signals_deferred():
            if client is not None:
                with contextlib.suppress(Exception):
                    client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()

    def __enter__(self) -> Dispatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _lost_row(task: dict, exc: BaseException) -> dict:
    """The row of a point whose worker died running it (a crash or the OOM killer)."""
    return {
        "index": task["index"],
        **task["point"],
        "status": "error",
        "error": f"the worker running this point died ({type(exc).__name__}: {one_line(exc)})",
    }


def _collect(
    dispatcher: Dispatcher,
    tasks: list[dict],
    margins: bool,
    progress: Callable[[int, int], None] | None,
) -> tuple[list[dict], KeyboardInterrupt | None]:
    """(rows sorted by index, the interruption or None): Ctrl-C or SIGTERM (a KeyboardInterrupt
    subclass) keeps the rows finished by then."""
    rows: list[dict] = []
    try:
        points = dispatcher.as_completed(run_point, tasks, lost=_lost_row, margins=margins)
        with contextlib.closing(points) as done:
            for row in done:
                rows.append(row)
                if progress:
                    progress(len(rows), len(tasks))
    except KeyboardInterrupt as exc:
        return sorted(rows, key=lambda r: r["index"]), exc
    return sorted(rows, key=lambda r: r["index"]), None


def run_serial(
    tasks: list[dict], margins: bool = True, progress: Callable[[int, int], None] | None = None
) -> list[dict]:
    """Run the tasks one after the other in this process; the rows in the tasks' order (an
    interruption is raised again: `run_here` keeps the finished rows)."""
    rows, interrupted = run_here(tasks, margins, progress)
    if interrupted is not None:
        raise interrupted
    return rows


def _collected(
    dispatcher: Callable[[], Dispatcher],
    tasks: list[dict],
    margins: bool,
    progress: Callable[[int, int], None] | None,
) -> tuple[list[dict], KeyboardInterrupt | None]:
    """`_collect` on a dispatcher opened and closed here; a signal while it closes (a second
    Ctrl-C, a SIGTERM after the first) keeps the rows `_collect` returned."""
    collected: tuple[list[dict], KeyboardInterrupt | None] | None = None
    try:
        with dispatcher() as opened:
            collected = _collect(opened, tasks, margins, progress)
    except KeyboardInterrupt as exc:
        if collected is None:
            raise
        return collected[0], collected[1] or exc
    if collected is None:  # unreachable: _collect returns or raises
        raise RuntimeError("the sweep's dispatcher returned no rows")
    return collected


def run_here(
    tasks: list[dict], margins: bool = True, progress: Callable[[int, int], None] | None = None
) -> tuple[list[dict], KeyboardInterrupt | None]:
    """Run the tasks one after the other in this process. Returns (rows in the tasks' order,
    the interruption or None): Ctrl-C or SIGTERM keeps the finished rows."""
    return _collected(lambda: Dispatcher(serial=True), tasks, margins, progress)


def run_on_dask(
    tasks: list[dict],
    workers: int | None = None,
    scheduler: str | None = None,
    margins: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], KeyboardInterrupt | None]:
    """Run the tasks as Dask tasks: on a LocalCluster of `workers` processes (one thread each,
    default 2) or on the cluster at `scheduler`. Returns (rows sorted by index, the
    interruption or None): Ctrl-C or SIGTERM cancels what has not finished and keeps the
    finished rows."""
    return _collected(lambda: Dispatcher(workers, scheduler), tasks, margins, progress)


# ------------------------------------------------------------------ the data handler
# a row's joints: [[name, unit of its coordinate], ...] (run_point), for the RMS columns' names
JOINTS_KEY = "joints"


def rms_columns(rows: list[dict], n: int) -> list[str]:
    """The names of the per-joint RMS columns: rms_error_<joint name>_<unit> (rad, or m for a
    prismatic joint) when every row that says its joints says the same n joints; else
    rms_error_joint<j>_rad."""
    said = [tuple(tuple(j) for j in r[JOINTS_KEY]) for r in rows if r.get(JOINTS_KEY)]
    if said and len(said[0]) == n and all(x == said[0] for x in said):
        return [f"rms_error_{name}_{unit}" for name, unit in said[0]]
    return [f"rms_error_joint{j + 1}_rad" for j in range(n)]


def _flat_row(row: dict, names: list[str]) -> dict:
    out = {k: v for k, v in row.items() if k not in ("rms_error_rad", JOINTS_KEY)}
    rms = row.get("rms_error_rad") or [None] * len(names)
    for j, name in enumerate(names):
        out[name] = rms[j] if j < len(rms) else None
    return out


def table_columns(rows: list[dict]) -> tuple[list[str], list[str]]:
    """The file's columns, and of them the per-joint RMS columns (`rms_columns`)."""
    n = max((len(r.get("rms_error_rad") or []) for r in rows), default=0)
    swept = [
        k for r in rows for k in r if k not in ROW_KEYS and k not in ("rms_error_rad", JOINTS_KEY)
    ]
    swept = list(dict.fromkeys(swept))
    names = rms_columns(rows, n)
    return (
        [
            "index",
            *swept,
            "status",
            *names,
            *[k for k in ROW_KEYS if k not in ("index", "status")],
        ],
        names,
    )


def write_rows(rows: list[dict], path: str) -> None:
    """Rows to a Parquet (.parquet, pyarrow) or CSV (.csv) file, one column per swept key and
    per metric (RMS per joint as rms_error_<joint name>_<rad or m>, `rms_columns`)."""
    columns, names = table_columns(rows)
    flat = [_flat_row(r, names) for r in rows]
    suffix = path.lower()  # as outputs.check_output compares them
    if suffix.endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: [r.get(c) for r in flat] for c in columns})
        pq.write_table(table, path)
    elif suffix.endswith(".csv"):
        import csv

        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            for r in flat:
                writer.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in columns})
    else:
        raise ConfigError("--out", f"must end in .parquet or .csv, got {path!r}")
