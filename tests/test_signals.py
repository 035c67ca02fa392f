"""Signals, unbounded counts and misleading messages of sweep, tune and run (issue 26): SIGTERM is
a KeyboardInterrupt subclass that no `except Exception` swallows; an interrupted sweep keeps its
finished rows and a tune its best design, each said in the one line; a real-time run stopped by
Ctrl-C exits 130 and writes nothing; every count is refused before work with the estimate and
the limit; --scheduler and --seed are refused in one line naming the option, a scheduler that
does not answer within the connect timeout too; a closed stdout or pipe is named for what it is.
The subprocess tests send real signals at a known point (slow)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from npgmv_robotics.app import cli
from npgmv_robotics.app.cli import main
from npgmv_robotics.app.signals import Terminated
from npgmv_robotics.errors import ConfigError

CLI = [sys.executable, "-m", "npgmv_robotics.app.cli"]
SHORT = ["--set", "trajectory.settle_s=0.2"]


def one_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.strip() and "%" not in x]
    lines = [x for x in lines if "warning:" not in x and "sweep: " not in x[:24]]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def fake_row(task, margins=True):
    return {"index": task["index"], **task["point"], "status": "ok", "error": None}


# ----------------------------------------------------------------- SIGTERM is not an Exception
def test_sigterm_passes_every_except_exception_and_is_handled_as_an_interruption():
    assert issubclass(Terminated, KeyboardInterrupt) and not issubclass(Terminated, Exception)
    try:
        try:
            raise Terminated()
        except Exception:  # what run_point and evaluate_trial do with a failed point
            pytest.fail("SIGTERM became a row")
    except KeyboardInterrupt as exc:
        assert isinstance(exc, Terminated)


def test_sigterm_in_a_serial_sweep_keeps_the_finished_rows_and_says_so(
    tmp_path, capsys, monkeypatch
):
    from npgmv_robotics.analysis import sweep

    def run_point(task, margins=True):  # the second point is where SIGTERM lands
        if task["index"] == 1:
            raise Terminated()
        return fake_row(task)

    monkeypatch.setattr(sweep, "run_point", run_point)
    csv = tmp_path / "rows.csv"
    argv = ["sweep", "paper-two-link", "--grid", "controller.rho=1,0.5,0.2", "--serial"]
    code = main([*argv, "--out", str(csv), "--json"])
    captured = capsys.readouterr()
    assert code == 143
    line = one_line(captured.err)
    assert line == (
        f"npgmv-robotics: interrupted (terminated): sweep: 1 of 3 runs finished, kept "
        f"({csv}, stdout)"
    )
    assert csv.read_text().count("\n") == 2  # the header and the one finished row
    assert '"index": 0' in captured.out
    assert [p.name for p in tmp_path.iterdir()] == ["rows.csv"]  # no temporary file left


def _trial(task):
    n = task["number"]
    return {
        "number": n,
        "params": task["params"],
        "feasible": True,
        "value": 1.0 / (n + 1),
        "error": None,
        "margins": {"pole_radius": 0.97, "delay_margin": 1, "inertia_margin": [0.5, 2.0]},
        "nominal_rms_max_rad": 1.0 / (n + 1),
        "nominal_max_error_rad": 0.1,
        "saturated_fraction": 0.0,
        "robust_worst": None,
        "wall_s": 0.0,
    }


@pytest.fixture
def serial_tune(monkeypatch):
    """tune's trials run here (serially), by a function the test gives."""
    from npgmv_robotics.analysis import sweep, tune

    monkeypatch.setattr(tune, "Dispatcher", lambda *a, **k: sweep.Dispatcher(serial=True))

    def use(evaluate):
        monkeypatch.setattr(tune, "evaluate_trial", evaluate)

    return use


def test_an_interrupted_tune_keeps_its_best_design_so_far(tmp_path, capsys, serial_tune):
    def evaluate(task):
        if task["number"] >= 2:
            raise KeyboardInterrupt
        return _trial(task)

    serial_tune(evaluate)
    out = tmp_path / "best.toml"
    argv = ["tune", "paper-two-link", "--trials", "8", "--batch", "2", "--out", str(out)]
    assert main(argv) == 130
    line = one_line(capsys.readouterr().err)
    assert line == (
        f"npgmv-robotics: interrupted: tune: 2 of 8 trials done; the best so far (trial 1) "
        f"kept in {out} and on stdout"
    )
    assert "interrupted: the best so far" in out.read_text().splitlines()[0]
    assert [p.name for p in tmp_path.iterdir()] == ["best.toml"]


def test_nothing_feasible_is_said_on_stderr_under_quiet_and_json(capsys, serial_tune):
    def infeasible(task):
        return {**_trial(task), "feasible": False, "value": 1e3 + 100}

    serial_tune(infeasible)
    argv = ["tune", "paper-two-link", "--trials", "2", "--batch", "2", "--quiet", "--json"]
    assert main([*argv, "--min-delay-margin", "100"]) == 1
    captured = capsys.readouterr()
    assert '"best": null' in captured.out
    assert "npgmv-robotics: tune: no feasible design in 2 trials" in captured.err


def test_a_scenario_that_cannot_be_written_is_refused_before_the_trials(
    tmp_path, capsys, serial_tune, monkeypatch
):
    from npgmv_robotics.analysis import tune

    def no_trial(task):
        raise AssertionError("a trial ran")

    def dumps(document):
        raise TypeError("Object of type Fraction is not TOML serializable")

    serial_tune(no_trial)
    monkeypatch.setattr(tune.tomli_w, "dumps", dumps)
    out = tmp_path / "x.toml"
    assert main(["tune", "paper-two-link", "--trials", "2", "--out", str(out)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith("npgmv-robotics: error: --out: cannot write the scenario as TOML")
    assert list(tmp_path.iterdir()) == []


def test_sweep_rows_not_ok_are_warned_under_json(capsys, monkeypatch):
    from npgmv_robotics.analysis import sweep

    def run_point(task, margins=True):
        row = fake_row(task)
        if task["index"] == 1:
            row.update(status="unstable", error="non-finite torque at t = 0.1 s")
        return row

    monkeypatch.setattr(sweep, "run_point", run_point)
    argv = ["sweep", "paper-two-link", "--grid", "controller.rho=1,0.5", "--serial", "--json"]
    assert main([*argv, "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "npgmv-robotics: warning: sweep run 1 (controller.rho=0.5): unstable: non-finite "
        "torque at t = 0.1 s"
    ]


def test_a_realtime_run_stopped_by_ctrl_c_exits_130_and_writes_nothing(
    tmp_path, capsys, monkeypatch
):
    from npgmv_robotics.loop import realtime

    real = realtime.run_realtime

    def stopped_after_two(*args, **kwargs):  # what the loop's Ctrl-C flag does
        n = iter(range(10**9))
        return real(*args, stop=lambda: next(n) >= 1, **kwargs)

    monkeypatch.setattr(realtime, "run_realtime", stopped_after_two)
    png = tmp_path / "run.png"
    code = main(["run", "paper-two-link", *SHORT, "--realtime", "--plot", str(png), "--json"])
    captured = capsys.readouterr()
    assert code == 130 and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert lines[-1].startswith(
        "npgmv-robotics: interrupted: the real-time loop stopped after 2 of "
    ) and lines[-1].endswith("samples; nothing written")
    # the timing report before it: lines of at most 100 columns, each after the program's name
    (first,) = [i for i, line in enumerate(lines) if "real-time loop:" in line]
    report = lines[first:-1]
    assert report[0].startswith("npgmv-robotics: real-time loop: 2 of "), captured.err
    assert len(report) >= 3 and max(map(len, report)) <= 100, captured.err
    assert all(line.startswith("npgmv-robotics:   ") for line in report[1:]), captured.err
    assert report[-1].endswith("stopped early: stop() after 2 samples."), captured.err
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------- counts and options
BIG = ",".join(str(i) for i in range(1000))


@pytest.mark.parametrize(
    "args, line",
    [
        (
            ["sweep", "--grid", f"controller.rho={BIG}", "--grid", f"controller.lam={BIG}"],
            "--grid: 1000 x 1000 grid points make 1000000 runs; the limit is 100000",
        ),
        (
            ["sweep", "--vary", "plant.mass_scale=0.8:1.2", "--samples", "10000000"],
            "--samples: 10000000 Monte Carlo samples make 10000000 runs; the limit is 100000",
        ),
        (["tune", "--robust", "100000000"], "--robust: 100000000; the limit is 1000"),
        (["tune", "--trials", "100000000"], "--trials: 100000000; the limit is 10000"),
        (
            ["tune", "--trials", "5000", "--robust", "100"],
            "--robust: 5000 trials x (1 + 100 model errors) make 505000 runs; the limit",
        ),
        (["sweep", "--seed", "-1"], "--seed: must be an integer in 0..4294967295, got -1"),
        (["sweep", "--seed", "1099511627776"], "--seed: must be an integer in 0..4294967295"),
        (["tune", "--seed", "-1"], "--seed: must be an integer in 0..4294967295, got -1"),
        (["tune", "--seed", "1099511627776"], "--seed: must be an integer in 0..4294967295"),
        (["sweep", "--workers", "100000"], "--workers: 100000 processes on"),
        (["sweep", "--scheduler", "garbage"], "--scheduler: expected tcp://HOST:PORT"),
        (["sweep", "--scheduler", ""], "--scheduler: is empty"),
        (["tune", "--scheduler", "inproc://x"], "--scheduler: 'inproc://x' is an in-process"),
        (["tune", "--scheduler", "tls://10.0.0.5:8786"], "--scheduler: 'tls://10.0.0.5:8786': TLS"),
        (
            ["sweep", "--scheduler", "http://localhost:8787"],
            "--scheduler: 'http://localhost:8787' is a web address",
        ),
        (["sweep", "--scheduler", "tcp://host:99999"], "--scheduler: expected tcp://HOST:PORT"),
    ],
)
def test_counts_seeds_and_addresses_are_refused_before_any_work(args, line, capsys, monkeypatch):
    from npgmv_robotics.analysis import sweep

    def no_work(*a, **k):
        raise AssertionError("work started")

    monkeypatch.setattr(sweep, "open_dask", no_work)
    monkeypatch.setattr(sweep, "run_point", no_work)
    command, *rest = args
    assert main([command, "paper-two-link", *rest]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"npgmv-robotics: error: {line}"), err
    assert "out of memory" not in err


def test_the_planner_refuses_what_the_cli_would():
    from npgmv_robotics.analysis import sweep

    with pytest.raises(ConfigError, match="--grid: 400 x 400 points make 160000 runs"):
        sweep.plan_grid({"a.b": list(range(400)), "c.d": list(range(400))})
    with pytest.raises(ConfigError, match="--samples"):
        sweep.plan_monte_carlo({"plant.mass_scale": (0.8, 1.2)}, 10**7)
    with pytest.raises(ConfigError, match="--seed"):
        sweep.plan_monte_carlo({"plant.mass_scale": (0.8, 1.2)}, 2, seed=-1)


def _server(reply: bytes | None) -> tuple[str, socket.socket]:
    """A TCP server on a free port that accepts and answers `reply` (None: never answers)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []

    def serve():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            held.append(conn)
            if reply is not None:
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    return f"tcp://127.0.0.1:{srv.getsockname()[1]}", srv


@pytest.mark.parametrize(
    "reply, message",
    [
        (None, "did not answer within 1 s"),
        (b"\xff" * 64, "answered, but not as a Dask scheduler"),
        (b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n", "answered, but not as a Dask"),
    ],
)
def test_a_peer_that_is_not_a_dask_scheduler_is_named_within_the_timeout(
    reply, message, monkeypatch
):
    pytest.importorskip("dask.distributed")
    from npgmv_robotics.analysis import sweep

    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 1.0)
    address, srv = _server(reply)
    try:
        with pytest.raises(ConfigError) as caught:
            sweep.open_dask(None, address)
    finally:
        srv.close()
    assert caught.value.field == "--scheduler" and message in str(caught.value)


# ----------------------------------------------------------------- stdout
class BrokenStdout:
    def __init__(self, exc: OSError) -> None:
        self.exc = exc

    def write(self, text):
        raise self.exc

    def flush(self):
        raise self.exc

    def isatty(self):
        return False


def test_a_closed_pipe_exits_141_quietly_and_a_full_disk_names_stdout(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", BrokenStdout(BrokenPipeError(32, "Broken pipe")))
    assert main(["robots", "--json"]) == cli.EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(sys, "stdout", BrokenStdout(OSError(28, "No space left on device")))
    assert main(["robots", "--json"]) == 2
    assert capsys.readouterr().err == (
        "npgmv-robotics: error: stdout: cannot write the result: No space left on device\n"
    )


def test_a_closed_stdout_is_refused_before_the_work(capsys, monkeypatch):
    def no_work(args):
        raise AssertionError("the command ran")

    monkeypatch.setitem(cli.COMMANDS, "robots", no_work)
    monkeypatch.setattr(sys, "stdout", None)
    assert main(["robots", "--json"]) == 2
    assert "error: stdout: is closed" in capsys.readouterr().err


# ----------------------------------------------------------------- real signals (subprocesses)
def _start(args: list[str], cwd: Path, group: bool = False) -> subprocess.Popen:
    return subprocess.Popen(
        [*CLI, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        start_new_session=group,
    )


def _finish(proc: subprocess.Popen) -> tuple[str, str]:
    """(stdout, stderr) to the end (read through the same buffered files as `_after`)."""
    err = proc.stderr.read()
    out = proc.stdout.read()
    proc.wait(timeout=60)
    return out, err


def _after(proc: subprocess.Popen, text: str) -> str:
    """stderr up to the first line containing `text` (the known point)."""
    seen = ""
    for line in proc.stderr:
        seen += line
        if text in line:
            return seen
    raise AssertionError(f"never saw {text!r}: {seen}")


@pytest.mark.slow  # a subprocess sweep, terminated after its first row
def test_sigterm_to_a_serial_sweep_keeps_its_rows(tmp_path):
    grid = ["--grid", "controller.rho=1,0.5,0.2,0.1,0.05", "--no-margins"]
    args = ["sweep", "paper-two-link", *grid, "--serial", "--out", "rows.csv"]
    proc = _start([*args, "--set", "trajectory.settle_s=20"], tmp_path)
    seen = _after(proc, "%")
    proc.send_signal(signal.SIGTERM)
    out, err = _finish(proc)
    assert proc.returncode == 143, seen + err
    assert "interrupted (terminated): sweep: " in one_line(err) and "kept (rows.csv, stdout)" in err
    assert (tmp_path / "rows.csv").exists() and os.listdir(tmp_path) == ["rows.csv"]


@pytest.mark.slow  # a Dask sweep, the signal to the whole process group (as a terminal sends it)
@pytest.mark.parametrize(
    "sig, code, point",
    [(signal.SIGINT, 130, "%"), (signal.SIGTERM, 143, "%"), (signal.SIGINT, 130, "starting")],
)
def test_a_signal_to_the_group_of_a_dask_sweep_is_one_line(sig, code, point, tmp_path):
    pytest.importorskip("dask.distributed")
    args = ["sweep", "paper-two-link", "--grid", "controller.rho=1,0.5,0.2,0.1,0.05,0.02"]
    proc = _start([*args, "--no-margins", "--set", "trajectory.settle_s=10"], tmp_path, True)
    seen = _after(proc, "runs on a local Dask cluster")
    if point == "starting":
        time.sleep(0.7)  # the workers are being spawned (a start takes a second or two)
    else:
        seen += _after(proc, point)  # the first row is in
    os.killpg(proc.pid, sig)
    out, err = _finish(proc)
    assert "Traceback" not in err and "Error" not in err and "Exception" not in err, err
    if point == "starting":  # ignored while the workers start (they inherit SIG_IGN)
        assert proc.returncode in (0, code), seen + err
        return
    assert proc.returncode == code, seen + err
    line = one_line(err)
    assert line.startswith("npgmv-robotics: interrupted") and "runs finished, kept (stdout)" in line


@pytest.mark.slow  # a subprocess tune on Dask, terminated after its first batch
def test_sigterm_stops_a_tune_with_its_best_design_so_far(tmp_path):
    pytest.importorskip("optuna")
    args = ["tune", "paper-two-link", "--trials", "40", "--batch", "2", "--out", "best.toml"]
    proc = _start([*args, "--set", "trajectory.settle_s=0.3"], tmp_path, group=True)
    seen = _after(proc, "%")
    os.killpg(proc.pid, signal.SIGTERM)
    out, err = _finish(proc)
    assert proc.returncode == 143, seen + err
    line = one_line(err)
    assert "interrupted (terminated): tune: " in line and "of 40 trials done" in line, err
    assert "Traceback" not in err and "Error" not in err


@pytest.mark.slow  # a real-time run, Ctrl-C twice
def test_ctrl_c_twice_in_a_realtime_run_is_one_line_and_no_plot(tmp_path):
    args = ["run", "paper-two-link", "--realtime", "--plot", "run.png"]
    # plant.seed without noise: a notice said once the setup is built (the loop starts well
    # under a second later and lasts 11 s), a known point whatever the machine's load
    setting = ["--set", "trajectory.settle_s=10", "--set", "plant.seed=1"]
    proc = _start([*args, *setting], tmp_path)
    _after(proc, "plant.seed seeds the measurement noise")
    time.sleep(2.0)  # into the loop
    proc.send_signal(signal.SIGINT)
    seen = _after(proc, "real-time loop:")  # the loop has stopped: its timing is said
    proc.send_signal(signal.SIGINT)  # and a second Ctrl-C while the command ends
    out, err = _finish(proc)
    assert proc.returncode == 130, seen + err
    lines = err.strip().splitlines()  # the timing report's other lines, then the one line
    assert "Traceback" not in err, seen + err
    assert all(line.startswith("npgmv-robotics:   ") for line in lines[:-1]), seen + err
    assert lines[-1].startswith("npgmv-robotics: interrupted: the real-time loop stopped after ")
    assert os.listdir(tmp_path) == [] and out == ""


def test_a_second_interruption_keeps_what_the_first_kept():
    """A second Ctrl-C that lands while the first interruption propagates (in a finally, a
    context manager's exit: the real-time loop's BLAS hold) replaces it; the one line still says
    what the first kept (seen in CI: a bare 'interrupted' after a stopped real-time loop)."""
    from npgmv_robotics.app.signals import kept, what_was_kept

    first = kept(KeyboardInterrupt(), "the real-time loop stopped after 10 of 20 samples")
    with pytest.raises(KeyboardInterrupt) as caught:
        try:
            raise first
        finally:
            raise KeyboardInterrupt  # the second signal
    assert caught.value is not first
    assert what_was_kept(caught.value) == "the real-time loop stopped after 10 of 20 samples"
    with pytest.raises(KeyboardInterrupt) as other:
        try:
            raise ValueError("a failure, not an interruption")
        finally:
            raise KeyboardInterrupt
    assert what_was_kept(other.value) is None and what_was_kept(ValueError()) is None


INTERRUPTED_IMPORT = """
import os, signal, sys
import importlib.abc

class Interrupt(importlib.abc.MetaPathFinder):  # Ctrl-C while Pinocchio is being imported
    def find_spec(self, name, path, target=None):
        if name == "pinocchio":
            os.kill(os.getpid(), signal.SIGINT)
        return None

sys.meta_path.insert(0, Interrupt())
from npgmv_robotics.app.cli import main
sys.exit(main())
"""


@pytest.mark.slow  # a subprocess interrupted while it imports
def test_ctrl_c_during_the_imports_is_one_line_and_exit_130():
    proc = subprocess.run(
        [sys.executable, "-c", INTERRUPTED_IMPORT, "robots"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == "npgmv-robotics: interrupted\n"


def test_a_signal_pending_while_a_handler_is_swapped_does_not_escape():
    """CPython runs a received signal's Python handler before it swaps the handler; one that
    raises (here the old Ctrl-C handler) left the swap undone and escaped `signals_raise`."""
    import functools
    import operator
    import os
    import signal as signals
    import threading

    from npgmv_robotics.app.signals import _swap

    before = signals.getsignal(signals.SIGINT)

    def raising(signum, frame):
        raise KeyboardInterrupt

    def quiet(signum, frame):
        pass

    try:
        signals.signal(signals.SIGINT, raising)
        threading.Timer(0.05, os.kill, (os.getpid(), signals.SIGINT)).start()
        busy = functools.partial(sum, range(3 * 10**7))  # C: no signal check inside it
        swap = functools.partial(_swap, signals.SIGINT, quiet)
        list(map(operator.call, [busy, swap]))  # no check between the two either
        assert signals.getsignal(signals.SIGINT) is quiet
    finally:
        signals.signal(signals.SIGINT, before)


@pytest.mark.slow  # a local Dask cluster of one worker
def test_a_dask_sweep_leaves_distributeds_info_lines_out(monkeypatch):
    """The INFO lines distributed logs while a cluster closes after a signal (a comm closed,
    with a CommClosedError traceback: seen under load in test_a_signal_to_the_group_of_a_dask_
    sweep_is_one_line) are not printed: the command holds distributed's logger at WARNING, its
    warnings still shown."""
    import logging

    pytest.importorskip("dask.distributed")
    from npgmv_robotics.app.cli import main

    logger = logging.getLogger("distributed")
    monkeypatch.setattr(logger, "level", logging.INFO)
    args = ["sweep", "paper-two-link", "--grid", "controller.rho=1", "--no-margins"]
    assert main([*args, "--workers", "1", "--quiet", "--set", "trajectory.settle_s=0.1"]) == 0
    assert logger.getEffectiveLevel() == logging.WARNING
    assert not logging.getLogger("distributed.batched").isEnabledFor(logging.INFO)
