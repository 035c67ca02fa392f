"""No Python call crashes the process through the compiled kernel (npgmv_robotics/_armstep.c,
law/compiled.py): an object whose __init__ did not run or failed, buffers resized or dropped
under it, buffers outside the memory it holds, bad arguments, and a stale build.

Each crash case runs in a subprocess, which must end with a Python exception (exit code 1 and
the exception's line on stderr), never a signal (a negative return code).
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from npgmv_robotics.law import compiled

if not compiled.available():
    if os.environ.get("NPGMV_REQUIRE_KERNEL"):
        raise RuntimeError("NPGMV_REQUIRE_KERNEL is set but npgmv_robotics._armstep was not built")
    pytest.skip("the compiled kernel was not built with this install", allow_module_level=True)

# a panda controller (N = 3), and the kernel's arguments made as law/compiled.py makes them
PRELUDE = """
import gc
import numpy as np
from npgmv_robotics._armstep import ArmStep
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller

setup = Setup.from_config(load_config("arm", ["robot.model=panda", "controller.horizon=3"]))
controller = build_controller(setup.config, setup.robot)
ref = setup.reference
preview = Preview(0, 0.0, ref.window(0, controller.preview_samples), ref.v[0], ref.a[0])
q0 = np.array(ref.q[0])

def arguments(controller):
    fused, solve = controller.fused, controller.law.structured_solve
    m = solve.m
    own = bytearray(16 * m)
    mine = np.frombuffer(own)
    return dict(
        **fused.buffers(), Ys=solve.Ys, d=solve.d, sqrt_d=solve.sqrt_d,
        inv_sqrt_d=solve.inv_sqrt_d, half_ts_b=None, b_v=None, v=None, disturbance=None,
        tau_limit=None, tau=mine[:m], u0=mine[m:], memory=(fused.memory, own),
        channels=fused.channels, offset=True,
    )

H, n, g = np.eye(7), np.zeros(7), np.zeros(7)
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", PRELUDE + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def _ends_with_exception(proc: subprocess.CompletedProcess, line: str) -> None:
    """Exit code 1 (a Python exception, not a signal) whose last stderr line is `line`."""
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert proc.stderr.strip().splitlines()[-1] == line, proc.stderr[-2000:]


NOT_INITIALISED = "RuntimeError: ArmStep: not initialised (its __init__ did not run, or failed)"


@pytest.mark.slow  # a subprocess per crash case
@pytest.mark.parametrize(
    "call",
    [
        "finish(np.zeros((0, 0)), np.zeros(0), np.zeros(0))",
        "finish(np.zeros((0, 0)), np.zeros(0), None)",
        "advance(np.zeros(7), np.zeros(7))",
        "reset()",
        "eigensolves()",
    ],
)
def test_a_kernel_whose_init_never_ran_refuses_every_method(call):
    _ends_with_exception(_run(f"ArmStep.__new__(ArmStep).{call}"), NOT_INITIALISED)


@pytest.mark.slow  # a subprocess per crash case
@pytest.mark.parametrize(
    "change, error",
    [
        # the case: tau has no copy() (the old kernel failed at its very last step)
        ("tau=memoryview(np.zeros(7))", "TypeError: ArmStep: tau must be a NumPy array"),
        ("tau_limit=np.ones(3)", "ValueError: ArmStep: tau_limit has 3 values, expected 7"),
        ("tau=np.zeros(7)", "ValueError: ArmStep: tau must be a view of one of memory's"),
        ("memory=(bytes(8),)", "TypeError: ArmStep: memory must hold bytearrays"),
        ("memory=()", "ValueError: ArmStep: memory must be 1 to 4 bytearrays"),
        ("offset='yes', channels=-1", "ValueError: ArmStep: d, Ys or channels have no valid"),
    ],
)
def test_an_init_that_fails_leaves_no_half_built_object(change, error):
    """The failed __init__ raises its own error; the object then refuses finish() (where the
    old kernel called a NULL pointer), and a second __init__ with good arguments builds it."""
    proc = _run(
        f"""
        kernel = ArmStep.__new__(ArmStep)
        bad = dict(arguments(controller), {change})
        try:
            kernel.__init__(**bad)
        except Exception as exc:
            print(type(exc).__name__ + ": " + str(exc))
        else:
            raise SystemExit("accepted")
        try:
            kernel.finish(H, n, g)
        except RuntimeError as exc:
            print("then:", exc)
        kernel.__init__(**arguments(controller))
        assert kernel.advance(q0, q0)
        print("rebuilt:", kernel.finish(H, n, g).shape)
        kernel.__init__(**arguments(controller))
        """
    )
    first, then, rebuilt = proc.stdout.splitlines()
    assert first.startswith(error), first
    assert then == "then: ArmStep: not initialised (its __init__ did not run, or failed)"
    assert rebuilt == "rebuilt: (7,)"
    _ends_with_exception(proc, "RuntimeError: ArmStep: already initialised")


@pytest.mark.slow  # a subprocess per crash case
@pytest.mark.parametrize(
    "resize, error",
    [
        (
            "controller.fused._s.resize(10, refcheck=False)",
            "ValueError: cannot resize this array: it does not own its data",
        ),
        (
            "controller.fused._out.resize(10, refcheck=False)",
            "ValueError: cannot resize this array: it does not own its data",
        ),
        (
            "controller.compiled.tau.resize(100, refcheck=False)",
            "ValueError: cannot resize this array: it does not own its data",
        ),
        (
            "controller.fused.memory.extend(bytes(800))",
            "BufferError: Existing exports of data: object cannot be re-sized",
        ),
        (
            "controller.compiled._memory.clear()",
            "BufferError: Existing exports of data: object cannot be re-sized",
        ),
    ],
)
def test_the_memory_the_kernel_works_in_cannot_be_resized_under_it(resize, error):
    """The issue's case (`_s.resize(10, refcheck=False)`, then `step`, aborted in free()) and
    its kin: every buffer the kernel shares is a view of a bytearray it holds."""
    proc = _run(
        f"""
        controller.step(q0, preview)
        {resize}
        controller.step(q0, preview)
        """
    )
    _ends_with_exception(proc, error)


@pytest.mark.slow  # a subprocess
def test_a_kernel_outlives_everything_python_held():
    """The controller, the fused step and the arrays gone: the kernel still holds its memory
    (and its own copies of the design data), and runs."""
    proc = _run(
        """
        kernel = ArmStep(**arguments(controller))
        del controller, setup
        gc.collect()
        for _ in range(3):
            assert kernel.advance(q0, q0)
            tau = kernel.finish(H, n, g)
        print(np.isfinite(tau).all(), tau.shape, kernel.eigensolves())
        """
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["True", "(7,)", "(3,", "0)"]


@pytest.mark.slow  # a subprocess per crash case
@pytest.mark.parametrize(
    "call, error",
    [
        ("finish(np.eye(3), n, g)", "ValueError: H must be a 7 x 7 float64 matrix"),
        ("finish(np.eye(7, dtype=np.float32), n, g)", "ValueError: H must be a 7 x 7 float64"),
        ("finish(None, n, g)", "TypeError: a bytes-like object is required, not 'NoneType'"),
        ("finish(H, np.zeros(3), g)", "ValueError: n must have 7 values"),
        ("finish(H, n, None)", "ValueError: g must have 7 values"),
        ("finish(H, n)", "TypeError: finish(H, n, g) takes 3 arguments"),
        ("advance(q0)", "TypeError: advance(y, r_newest) takes 2 arguments"),
        ("advance(q0[:3], q0)", "ValueError: y must have 7 values"),
        ("advance(q0, 'abc')", "ValueError: could not convert string to float: 'abc'"),
    ],
)
def test_bad_arguments_are_refused(call, error):
    proc = _run(f"kernel = ArmStep(**arguments(controller))\nkernel.{call}")
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert proc.stderr.strip().splitlines()[-1].startswith(error), proc.stderr[-2000:]


@pytest.mark.slow  # a subprocess
def test_outputs_that_overlap_the_product_are_refused():
    """BLAS would read what it writes: out may not share memory with M or s."""
    proc = _run(
        """
        a = arguments(controller)
        s = a["s"]
        a["out"] = np.frombuffer(controller.fused.memory)[-a["out"].size - 1 : -1]
        ArmStep(**a)
        """
    )
    _ends_with_exception(proc, "ValueError: ArmStep: out overlaps M or s")


def test_the_built_kernel_is_the_version_this_package_speaks():
    from npgmv_robotics import _armstep

    assert _armstep.ABI_VERSION == compiled.ABI_VERSION == 2
    assert compiled.unavailable_reason() == ""


@pytest.mark.slow  # a subprocess
def test_a_stale_kernel_is_refused_with_a_clear_message():
    """A build whose ABI_VERSION is not the Python side's: a RuntimeWarning at import saying
    how to rebuild, `available()` False, the controller on the NumPy step, and the compiled
    step refused in one line."""
    code = """
    import warnings
    import npgmv_robotics._armstep as kernel
    kernel.ABI_VERSION = 1  # as a stale build would say
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        from npgmv_robotics.law import compiled
    print(compiled.available(), len(caught), caught[0].category.__name__)
    print(str(caught[0].message))
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup, build_controller
    setup = Setup.from_config(load_config("paper-two-link"))
    controller = build_controller(setup.config, setup.robot)
    print(controller.compiled is None, controller.plan.arm_step)
    compiled.CompiledStructuredStep(controller.fused, controller.law.structured_solve, True)
    """
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300
    )
    lines = proc.stdout.splitlines()
    assert lines[0] == "False 1 RuntimeWarning", proc.stdout + proc.stderr
    assert "is a stale build: its ABI_VERSION is 1, this package needs 2; rebuild" in lines[1]
    assert lines[2] == "True numpy"
    _ends_with_exception(proc, f"RuntimeError: the compiled kernel is not available: {lines[1]}")


def test_the_controller_after_the_guards_is_the_numpy_step():
    """The guards change nothing in what the kernel computes: 30 samples of panda within 1e-9
    of the NumPy step (tests/test_compiled.py holds the rest)."""
    from npgmv_robotics.loop.interfaces import Preview
    from npgmv_robotics.scenario.schema import load_config
    from npgmv_robotics.scenario.setup import Setup, build_controller

    setup = Setup.from_config(load_config("arm", ["robot.model=panda", "controller.horizon=5"]))
    fast = build_controller(setup.config, setup.robot)
    slow = build_controller(setup.config, setup.robot)
    slow.compiled = None
    assert fast.plan.arm_step == "compiled" and slow.plan.arm_step == "numpy"
    ref = setup.reference
    for i in range(30):
        preview = Preview(i, i * fast.ts, ref.window(i, fast.preview_samples), ref.v[i], ref.a[i])
        q = np.array(ref.q[i]) + 1e-3 * np.sin(np.arange(7) + i)
        a, b = fast.step(q, preview), slow.step(q, preview)
        assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(b).max())
