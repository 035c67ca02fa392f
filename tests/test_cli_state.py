"""The command leaves the process as it found it (issue 19 item 5): no pyplot imported and no
matplotlib backend switched, the warning printer and the SIGTERM handler put back, file
descriptor 2 redirected only around the C calls that print; and its exit codes: 2 bad input,
1 a run stopped, 70 an internal error (with --debug, its traceback), 130 Ctrl-C, 143 SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import warnings

import pytest

from npgmv_robotics.app import cli
from npgmv_robotics.app.cli import main
from npgmv_robotics.errors import (
    BadArgument,
    ConfigError,
    DependencyError,
    Notice,
    RunStopped,
    folded_c_output,
    notes,
)


def python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120
    )


# ----------------------------------------------------------------- matplotlib
@pytest.mark.slow  # a subprocess run
def test_a_run_without_plot_imports_no_pyplot():
    proc = python(
        """
        import sys
        import npgmv_robotics.app.cli as cli
        assert "matplotlib.pyplot" not in sys.modules, "at import"
        code = cli.main(["run", "paper-two-link", "--quiet", "--json"])
        print("code", code)
        print("pyplot", "matplotlib.pyplot" in sys.modules)
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-2:] == ["code 0", "pyplot False"], proc.stdout


@pytest.mark.slow  # a subprocess run with plots
def test_plots_keep_the_users_backend(tmp_path):
    # the user chose a backend (svg: available headless) before the plots are written
    proc = python(
        f"""
        import sys
        import matplotlib
        matplotlib.use("svg")
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_report import make_result
        from npgmv_robotics.app.report import plot_compare, plot_run
        from npgmv_robotics.app.outputs import plot_formats
        run = make_result()[0]
        plot_run(run, {str(tmp_path / "run.png")!r})
        plot_compare([("PD", run), ("N = 1", run)], {str(tmp_path / "compare.png")!r})
        print("formats", ".png" in plot_formats() and ".pdf" in plot_formats())
        print("pyplot", "matplotlib.pyplot" in sys.modules)
        print("backend", matplotlib.get_backend())
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["formats True", "pyplot False", "backend svg"]
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "compare.png").stat().st_size > 20_000


# ----------------------------------------------------------------- what main restores
def user_sigterm(signum, frame):  # a handler the user (or the test) installed
    raise AssertionError("not called")


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "paper-two-link", "--quiet"],
        ["run", "paper-two-link", "--set", "controller.horizn=3"],  # ends in an error
    ],
)
def test_main_puts_back_the_warning_printer_the_filters_and_the_sigterm_handler(argv, capsys):
    def printer(*args, **kwargs):
        raise AssertionError("main's own printer must be in place while it runs")

    previous_handler = signal.signal(signal.SIGTERM, user_sigterm)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = printer
            filters = list(warnings.filters)
            code = main(argv)
            assert warnings.showwarning is printer
            assert warnings.filters == filters
        assert signal.getsignal(signal.SIGTERM) is user_sigterm
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
    assert code == (0 if len(argv) == 3 else 2)
    assert "Traceback" not in capsys.readouterr().err


def test_main_leaves_file_descriptor_2_alone_while_a_command_runs():
    # a subprocess, so that stderr is the process's real one (not pytest's capture): what a
    # library or a Dask worker writes there during a long command shows as it is written
    proc = python(
        """
        import os
        from npgmv_robotics.app import cli

        before = os.fstat(2)
        seen = []

        def command(args):
            now = os.fstat(2)
            seen.append((now.st_dev, now.st_ino) == (before.st_dev, before.st_ino))
            os.write(2, b"a library speaking\\n")
            return 0

        cli.COMMANDS["robots"] = command
        print(cli.main(["robots"]), seen)
        """
    )
    assert proc.stdout.split() == ["0", "[True]"], proc.stderr
    assert "a library speaking" in proc.stderr.splitlines()


# ----------------------------------------------------------------- folding C output per call
def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_what_is_written_to_fd_2_in_the_block_becomes_one_notice(capfd):
    fds = open_fds()
    with pytest.warns(Notice) as heard:
        with folded_c_output("libfoo"):
            os.write(2, b"Error:   first line\n   at line 3 of foo.cpp\nlast\n")
    assert capfd.readouterr().err == ""  # nothing reached the terminal
    assert [str(w.message) for w in heard] == [
        "libfoo printed: Error: first line (and 2 more lines)"
    ]
    assert open_fds() == fds
    os.write(2, b"after\n")  # fd 2 is back where it was
    assert capfd.readouterr().err == "after\n"


def test_what_is_written_before_an_exception_is_a_note_on_it(capfd):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no Notice on this path
        with pytest.raises(ValueError) as caught:
            with folded_c_output("libfoo"):
                os.write(2, b"libfoo: bad joint\n")
                raise ValueError("invalid model")
    assert caught.value.__notes__ == ["libfoo printed: libfoo: bad joint"]
    assert capfd.readouterr().err == ""
    # a caller's translation `raise ... from None` keeps it reachable for the CLI's line
    try:
        try:
            raise caught.value
        except ValueError:
            raise ConfigError("robot.urdf", "cannot parse") from None
    except ConfigError as exc:
        assert notes(exc) == ["libfoo printed: libfoo: bad joint"]


def test_a_silent_block_says_nothing_and_captures_nest(capfd):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with folded_c_output("outer"):
            with folded_c_output("inner"):
                pass
    with pytest.warns(Notice) as heard:
        with folded_c_output("outer"):
            with folded_c_output("inner"):
                os.write(2, b"deep\n")
    assert [str(w.message) for w in heard] == ["inner printed: deep"]
    assert capfd.readouterr().err == ""


def test_urdfdom_output_is_folded_into_the_error_line(tmp_path, capfd):
    urdf = tmp_path / "nolimit.urdf"
    urdf.write_text(
        '<robot name="nolim"><link name="b"/><joint name="j" type="revolute">'
        '<parent link="b"/><child link="l"/><axis xyz="0 0 1"/></joint><link name="l">'
        '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" '
        'ixz="0" iyz="0"/></inertial></link></robot>'
    )
    assert main(["run", str(urdf)]) == 2
    err = capfd.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    line = err.strip()
    assert line.startswith("npgmv-robotics: error: robot.urdf")
    assert "Pinocchio's URDF parser printed: Error: Joint [j] is of type REVOLUTE" in line


# ----------------------------------------------------------------- exit codes
class Bug(Exception):
    pass


def raiser(exc: BaseException):
    def command(args):
        raise exc

    return command


@pytest.mark.parametrize(
    "exc, code, line",
    [
        (ConfigError("controller.horizon", "must be >= 0"), 2, "error: controller.horizon: "),
        (BadArgument("horizon", "must be >= 0, got -1"), 2, "error: horizon: must be >= 0"),
        (DependencyError("crocoddyl is not installed"), 2, "error: crocoddyl is not installed"),
        (RunStopped("non-finite torque at t = 0.1 s"), 1, "run stopped: non-finite torque"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (OSError(28, "No space left on device", "out.png"), 2, "error: out.png: No space left"),
        (MemoryError(), 2, "error: out of memory"),
        (
            Bug("index 3 is out of bounds"),
            70,
            "internal error: Bug: index 3 is out of bounds (run with --debug for the "
            "traceback; please report it)",
        ),
        (ZeroDivisionError(), 70, "internal error: ZeroDivisionError: ZeroDivisionError ("),
    ],
)
def test_exit_codes_and_their_lines(exc, code, line, monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "robots", raiser(exc))
    assert main(["robots"]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("npgmv-robotics: " + line), err


def test_the_exit_codes_are_the_ones_docs_contributing_and_main_document():
    """Every EXIT_ constant of the CLI is a code docs/contributing.md's "Exit codes" paragraph and
    main's docstring give, and every code they give is one of the constants."""
    import re
    from pathlib import Path

    codes = {v for k, v in vars(cli).items() if k.startswith("EXIT_")}
    docs = Path(__file__).resolve().parent.parent / "docs" / "contributing.md"
    text = docs.read_text()
    paragraph = text[text.index("## Exit codes") :].split("\n## ")[0]
    documented = {int(c) for c in re.findall(r"(?:Exit |; |, |^)(\d{1,3})\b", paragraph, re.M)}
    docstring = {int(c) for c in re.findall(r"(?:- |; |, )(\d{1,3}) ", main.__doc__ or "")}
    assert codes == documented | {0}, (codes, documented)
    assert codes <= docstring, (codes, docstring)


def test_sigterm_during_a_command_exits_143_and_the_handler_is_put_back(monkeypatch, capsys):
    def command(args):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10_000_000):  # the handler runs at the next bytecode check
            pass
        raise AssertionError("SIGTERM did not stop the command")

    monkeypatch.setitem(cli.COMMANDS, "robots", command)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["robots"]) == 143
    assert capsys.readouterr().err == "npgmv-robotics: interrupted (terminated)\n"
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize("argv", [["--debug", "robots"], ["robots", "--debug"]])
def test_debug_prints_the_traceback_then_the_line(argv, monkeypatch, capsys):
    def deep_in_the_code(args):
        raise Bug("unexpected")

    monkeypatch.setitem(cli.COMMANDS, "robots", deep_in_the_code)
    assert main(argv) == 70
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "Traceback (most recent call last):"
    assert any("deep_in_the_code" in line for line in err)
    assert err[-2].endswith("Bug: unexpected")
    assert err[-1] == "npgmv-robotics: internal error: Bug: unexpected (please report it)"


def test_debug_shows_the_traceback_of_a_bad_input_too(monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "robots", raiser(ConfigError("robot.model", "unknown")))
    assert main(["--debug", "robots"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and err.endswith(
        "npgmv-robotics: error: robot.model: unknown\n"
    )


def test_without_debug_the_option_is_off():
    args = cli._parser().parse_args(["robots"])
    assert args.debug is False
    assert cli._parser().parse_args(["run", "arm", "--debug"]).debug is True


def test_folding_without_room_for_the_capture_runs_uncaptured_and_leaks_nothing(monkeypatch):
    """A full /tmp: the capture's file cannot be made; the C call runs as it is, no descriptor
    is left open, and an exception of the block is not chained to the capture's failure."""
    import os
    import tempfile

    from npgmv_robotics.errors import folded_c_output

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tempfile, "TemporaryFile", full)
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(5):
        with folded_c_output("urdfdom"):
            pass
    assert len(os.listdir("/proc/self/fd")) == before
    with pytest.raises(ValueError) as info:
        with folded_c_output("urdfdom"):
            raise ValueError("inside")
    assert info.value.__context__ is None
