"""The crocoddyl NMPC baseline: the start-up check against pinocchio.aba (testable without
crocoddyl), and, where a working crocoddyl is installed (the nmpc extra), the controller itself."""

import sys
import types
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from npgmv_robotics.arm import nmpc
from npgmv_robotics.arm.nmpc import CrocoddylNMPC, check_forward_dynamics
from npgmv_robotics.arm.robot import Robot
from npgmv_robotics.errors import BadArgument, DependencyError
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.loop.reference import generate_reference, load_trajectory
from npgmv_robotics.loop.simulate import LoopOptions, simulate
from npgmv_robotics.plants.rk4 import RK4Plant

ROOT = Path(__file__).resolve().parents[1]


class _Arm:
    """Just what the check needs: a Pinocchio model and a name."""

    def __init__(self, model, name):
        self.model, self.name = model, name


@pytest.fixture(scope="module")
def two_link():
    return Robot.from_urdf(ROOT / "urdf" / "two_link_planar.urdf")


@pytest.fixture(scope="module")
def arm_in_gravity():
    return _Arm(pin.buildSampleModelManipulator(), "sample manipulator")


def aba_of(model):
    data = model.createData()
    return lambda q, v, tau: pin.aba(model, data, q, v, tau)


# ------------------------------------------------------------- the check, without crocoddyl


def test_check_accepts_pinocchio_aba(two_link, arm_in_gravity):
    for arm in (two_link, arm_in_gravity):
        assert check_forward_dynamics(aba_of(arm.model), arm) == 0.0


def test_check_refuses_forward_dynamics_that_lose_gravity(arm_in_gravity):
    # the failure of crocoddyl 3.2.1 beside pin 4.1.0: accelerations without gravity
    no_gravity = arm_in_gravity.model.copy()
    no_gravity.gravity.linear[:] = 0.0
    with pytest.raises(DependencyError) as info:
        check_forward_dynamics(
            aba_of(no_gravity), arm_in_gravity, what="crocoddyl 9.9 with pinocchio 9.9"
        )
    err = str(info.value)
    assert err.startswith(
        "crocoddyl 9.9 with pinocchio 9.9 computes wrong forward dynamics (max error "
    )
    assert "install the nmpc extra: pip install -e '.[nmpc]'" in err


def test_check_refuses_small_errors_and_reports_their_size(two_link):
    aba = aba_of(two_link.model)
    with pytest.raises(DependencyError, match=r"max error 0\.001 rad/s\^2"):
        check_forward_dynamics(lambda q, v, tau: aba(q, v, tau) + 1e-3, two_link)


def test_check_refuses_broken_candidates(two_link):
    def raises(q, v, tau):
        raise MemoryError("std::bad_alloc")

    with pytest.raises(DependencyError, match="failed to compute forward dynamics"):
        check_forward_dynamics(raises, two_link)
    with pytest.raises(DependencyError, match="shape"):
        check_forward_dynamics(lambda q, v, tau: np.zeros(3), two_link)
    with pytest.raises(DependencyError, match="wrong forward dynamics"):
        check_forward_dynamics(lambda q, v, tau: np.full(2, np.nan), two_link)


def test_missing_crocoddyl_is_a_dependency_error(two_link, monkeypatch):
    monkeypatch.setitem(sys.modules, "crocoddyl", None)  # import crocoddyl -> ImportError
    with pytest.raises(DependencyError) as info:
        CrocoddylNMPC(two_link, 0.002, 5)
    assert "crocoddyl is not importable" in str(info.value)
    assert "pip install -e '.[nmpc]'" in str(info.value)
    assert nmpc.crocoddyl_version() is None


def test_constructor_refuses_wrong_crocoddyl_dynamics(two_link, monkeypatch):
    """The constructor runs the check before building anything: a crocoddyl whose dynamics lose
    gravity is refused (crocoddyl itself is replaced by a stand-in, so this runs anywhere)."""
    monkeypatch.setitem(sys.modules, "crocoddyl", types.SimpleNamespace(__version__="3.2.1"))

    def wrong(robot):
        model = robot.model.copy()
        model.gravity.linear[:] = 0.0
        return aba_of(model), None

    monkeypatch.setattr(nmpc, "crocoddyl_forward_dynamics", wrong)
    with pytest.raises(DependencyError) as info:
        CrocoddylNMPC(two_link, 0.002, 5)
    assert str(info.value).startswith(
        f"crocoddyl 3.2.1 with pinocchio {pin.__version__} computes wrong forward dynamics"
    )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"horizon": 0}, "horizon"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"integrator": "rk2"}, "integrator"),
    ],
)
def test_bad_settings_name_the_argument(two_link, kwargs, field):
    args = {"horizon": 5, **kwargs}
    with pytest.raises(BadArgument) as info:
        CrocoddylNMPC(two_link, 0.002, args.pop("horizon"), **args)
    assert info.value.argument == field


# ------------------------------------------------------------------- with crocoddyl


def _working_crocoddyl_or_skip(robot):
    if nmpc.crocoddyl_version() is None:
        pytest.skip("crocoddyl is not installed (the nmpc extra: pip install -e '.[nmpc]')")
    try:
        nmpc.check_crocoddyl(robot)
    except DependencyError as exc:
        pytest.skip(f"the start-up check refuses this crocoddyl: {exc}")


@pytest.fixture(scope="module")
def croc(two_link):
    _working_crocoddyl_or_skip(two_link)
    return two_link


def test_crocoddyl_matches_aba_on_the_arms(croc):
    ur5 = Robot.load("ur5")
    for robot in (croc, ur5):
        assert nmpc.check_crocoddyl(robot) < 1e-9


def test_interface_and_warm_start(croc):
    c = CrocoddylNMPC(croc, 0.002, 5, max_iterations=1, check=False)
    assert c.name == "nmpc" and c.preview_samples == 5
    q0 = np.zeros(2)
    window = np.tile([0.01, -0.02], (6, 1))
    preview = Preview(0, 0.0, window, np.zeros(2), np.zeros(2))
    tau1 = c.step(q0, preview)
    assert tau1.shape == (2,) and np.all(np.isfinite(tau1))
    assert c.iterations == [1]
    # a second step warm-starts from the first solution, shifted
    c.step(q0, preview)
    assert len(c.iterations) == 2
    c.reset()
    assert c.iterations == [] and c._warm is None
    np.testing.assert_allclose(c.step(q0, preview), tau1, rtol=1e-12, atol=1e-12)
    # solved to convergence, the first torque moves the arm towards the reference
    conv = CrocoddylNMPC(croc, 0.002, 5, max_iterations=50, check=False)
    tau = conv.step(q0, preview)
    assert conv.solver.stop < 1e-6
    a = croc.forward_dynamics(q0, np.zeros(2), tau)
    assert np.all(np.sign(a) == np.sign(window[1] - q0))


def test_tracks_paper_two_link(croc):
    ref = generate_reference(
        load_trajectory(ROOT / "trajectories" / "paper_two_link.toml"), 0.002, settle_s=0.0
    )
    result = simulate(
        RK4Plant(croc),
        CrocoddylNMPC(croc, 0.002, 10, max_iterations=1, check=False),
        ref,
        LoopOptions(tau_limit=np.full(2, 1e4)),
    )
    rms = np.sqrt(np.mean((result.q_ref - result.q) ** 2, axis=0))
    assert np.all(rms < 1e-4), rms  # PD: about 2e-2, 7e-3 rad
