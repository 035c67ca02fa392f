"""Robot: the paper's two-link arm (eq. 47) checked against its closed-form dynamics, and loading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from npgmv_robotics.arm.robot import Robot
from npgmv_robotics.errors import BadArgument

REPO = Path(__file__).resolve().parents[1]
TWO_LINK = REPO / "urdf" / "two_link_planar.urdf"

# Paper, section V.
M1, L1, M2, I1, LC1, I2, LC2 = 1.0, 1.0, 2.0, 0.12, 0.5, 0.25, 0.6


def paper_H(q: np.ndarray) -> np.ndarray:
    c2 = np.cos(q[1])
    h11 = M1 * LC1**2 + I1 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2) + I2
    h12 = M2 * L1 * LC2 * c2 + M2 * LC2**2 + I2
    h22 = M2 * LC2**2 + I2
    return np.array([[h11, h12], [h12, h22]])


def paper_C(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    h = M2 * L1 * LC2 * np.sin(q[1])
    return np.array([[-h * v[1], -h * (v[0] + v[1])], [h * v[0], 0.0]])


@pytest.fixture(scope="module")
def arm() -> Robot:
    return Robot.from_urdf(TWO_LINK)


@pytest.fixture(scope="module")
def samples() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(47)
    return [
        (rng.uniform(-np.pi, np.pi, 2), rng.uniform(-10, 10, 2), rng.uniform(-100, 100, 2))
        for _ in range(20)
    ]


def test_two_link_description(arm: Robot) -> None:
    assert arm.nq == arm.nv == 2
    assert arm.joint_names == ["joint1", "joint2"]
    assert arm.model.existFrame("tip")
    np.testing.assert_array_equal(arm.effort_limit, [1e4, 1e4])
    np.testing.assert_array_equal(arm.velocity_limit, [10.0, 10.0])
    np.testing.assert_allclose(arm.lower_position_limit, [-3.14159] * 2)
    np.testing.assert_allclose(arm.upper_position_limit, [3.14159] * 2)
    np.testing.assert_array_equal(arm.neutral(), [0.0, 0.0])
    assert arm.visual_model is not None and arm.visual_model.ngeoms > 0
    assert arm.collision_model is not None and arm.collision_model.ngeoms > 0
    assert arm.urdf_path == str(TWO_LINK)


def test_tip_at_end_of_link2(arm: Robot) -> None:
    import pinocchio as pin

    q = np.array([0.3, -0.8])
    pin.framesForwardKinematics(arm.model, arm.data, q)
    tip = arm.data.oMf[arm.model.getFrameId("tip")].translation
    expected = [
        L1 * np.cos(q[0]) + 1.2 * np.cos(q[0] + q[1]),
        L1 * np.sin(q[0]) + 1.2 * np.sin(q[0] + q[1]),
        0,
    ]
    np.testing.assert_allclose(tip, expected, atol=1e-12)


def test_mass_matrix_matches_paper(arm: Robot, samples) -> None:
    for q, _, _ in samples:
        H = arm.mass_matrix(q)
        assert H.shape == (2, 2)
        np.testing.assert_array_equal(H, H.T)
        np.testing.assert_allclose(H, paper_H(q), rtol=0, atol=1e-10)


def test_coriolis_matches_paper(arm: Robot, samples) -> None:
    for q, v, _ in samples:
        np.testing.assert_allclose(arm.coriolis(q, v), paper_C(q, v) @ v, rtol=0, atol=1e-10)
        # horizontal plane: nle is the Coriolis term alone
        np.testing.assert_allclose(arm.nle(q, v), paper_C(q, v) @ v, rtol=0, atol=1e-10)


def test_gravity_is_zero(arm: Robot, samples) -> None:
    for q, _, _ in samples:
        np.testing.assert_allclose(arm.gravity(q), 0.0, atol=1e-12)


def test_forward_dynamics_matches_paper(arm: Robot, samples) -> None:
    for q, v, tau in samples:
        expected = np.linalg.solve(paper_H(q), tau - paper_C(q, v) @ v)
        np.testing.assert_allclose(arm.forward_dynamics(q, v, tau), expected, rtol=1e-10, atol=1e-9)


def test_returned_arrays_are_not_views(arm: Robot) -> None:
    q0, q1 = np.array([0.1, 0.2]), np.array([1.0, 2.0])
    v = np.array([0.5, -0.5])
    H0, n0, a0 = arm.mass_matrix(q0), arm.nle(q0, v), arm.forward_dynamics(q0, v, np.ones(2))
    H0c, n0c, a0c = H0.copy(), n0.copy(), a0.copy()
    arm.mass_matrix(q1), arm.nle(q1, v), arm.forward_dynamics(q1, v, -np.ones(2))
    np.testing.assert_array_equal(H0, H0c)
    np.testing.assert_array_equal(n0, n0c)
    np.testing.assert_array_equal(a0, a0c)


def test_integrate_difference_roundtrip(arm: Robot) -> None:
    q0, dv = np.array([0.2, -0.4]), np.array([0.3, 0.1])
    q1 = arm.integrate(q0, dv)
    np.testing.assert_allclose(q1, q0 + dv)
    np.testing.assert_allclose(arm.difference(q0, q1), dv)


def test_load_dispatches_on_urdf_suffix() -> None:
    robot = Robot.load(str(TWO_LINK))
    assert robot.nv == 2 and robot.name == "two_link_planar"


def test_example_robot_data_ur5() -> None:
    robot = Robot.load("ur5")
    assert robot.nq == robot.nv == 6
    assert len(robot.joint_names) == 6
    assert np.all(np.isfinite(robot.effort_limit)) and np.all(robot.effort_limit > 0)
    q = robot.neutral() + 0.3
    H = robot.mass_matrix(q)
    np.testing.assert_array_equal(H, H.T)
    assert np.all(np.linalg.eigvalsh(H) > 0)
    assert np.linalg.norm(robot.gravity(q)) > 1.0  # a real arm, vertical gravity


def test_unknown_example_robot_data_name() -> None:
    with pytest.raises(BadArgument) as info:
        Robot.load("no_such_robot")
    assert str(info.value).startswith("name: unknown example-robot-data model 'no_such_robot'")
    assert "ur5" in str(info.value)
    assert info.value.argument == "name"


def test_missing_urdf(tmp_path: Path) -> None:
    with pytest.raises(BadArgument) as info:
        Robot.load(str(tmp_path / "nowhere.urdf"))
    assert info.value.argument == "urdf" and "URDF file not found" in str(info.value)


@pytest.mark.parametrize(
    "text",
    [
        "this is not xml <robot",
        "<?xml version='1.0'?><config><a/></config>",
        "<robot name='r'><link name='a'/><joint name='j' type='revolute'><parent link='a'/>"
        "<child link='missing'/></joint></robot>",
    ],
    ids=["not-xml", "not-urdf", "bad-urdf"],
)
def test_garbage_urdf(tmp_path: Path, text: str) -> None:
    path = tmp_path / "garbage.urdf"
    path.write_text(text)
    with pytest.raises(BadArgument) as info:
        Robot.from_urdf(path)
    assert info.value.argument == "urdf"
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------- reduced models, coordinates


def test_default_locks_and_fixed_base():
    panda = Robot.load("panda")
    assert panda.nq == panda.nv == 7 and "panda_finger_joint1" not in panda.joint_names
    so100 = Robot.load("so100")  # the loader's free flyer is not added; the gripper is locked
    assert so100.nq == 5 and "root_joint" not in so100.joint_names
    # the fingers are two branches after panda_joint7: with none locked the tree is refused
    with pytest.raises(
        BadArgument,
        match=r"^name: branched tree: after joint "
        r"'panda_joint7' the joints split into "
        r"\[panda_finger_joint1\] and \[panda_finger_joint2\]",
    ):
        Robot.load("panda", locked_joints=[])
    assert Robot.load("panda", locked_joints=["panda_finger_joint2"]).nq == 8


def test_locking_an_unknown_joint_names_it():
    with pytest.raises(BadArgument, match="^locked_joints: no joint named 'no_such_joint'"):
        Robot.from_example_robot_data("ur5", locked_joints=["no_such_joint"])


def test_reduced_model_keeps_the_dynamics_at_the_lock_pose():
    """The reduced Panda's H(q) is the 8-DOF model's H (finger 1 free) restricted to the arm
    joints, finger 1 at the lock pose (an independent check of buildReducedModel through crba
    on the larger model)."""
    full = Robot.load("panda", locked_joints=["panda_finger_joint2"])
    arm = Robot.load("panda")
    rng = np.random.default_rng(0)
    q_arm = arm.reference_pose() + 0.1 * rng.normal(size=7)
    q_full = np.concatenate([q_arm, full.reference_pose()[7:]])
    np.testing.assert_allclose(arm.mass_matrix(q_arm), full.mass_matrix(q_full)[:7, :7], atol=1e-10)


def test_coordinates_and_configuration_are_inverse_for_continuous_joints():
    kinova = Robot.load("kinova")
    rng = np.random.default_rng(1)
    theta = rng.uniform(-3, 3, kinova.nv)
    np.testing.assert_allclose(kinova.coordinates(kinova.configuration(theta)), theta, atol=1e-12)
    lo, hi = kinova.coordinate_limits()
    kinds = kinova.joint_kinds()
    assert [np.isinf(hi[i]) for i in range(6)] == [k == "continuous" for k in kinds]


def test_reference_pose_is_inside_the_limits():
    for name in ("panda", "z1", "xarm7", "talos_arm"):
        robot = Robot.load(name)
        theta = robot.coordinates(robot.reference_pose())
        lo, hi = robot.coordinate_limits()
        assert np.all(theta >= lo) and np.all(theta <= hi), name


def test_every_known_model_loads_fixed_base_with_1_dof_joints():
    from npgmv_robotics.arm.robot import KNOWN_MODELS

    for name in KNOWN_MODELS:
        robot = Robot.load(name)
        assert all(j.nv == 1 for j in robot.model.joints[1:]), name
        assert list(robot.model.parents)[1:] == list(range(robot.model.njoints - 1)), name


def test_load_passes_check_inertia_on():
    with pytest.raises(BadArgument) as info:
        Robot.load("ur5", check_inertia="maybe")
    assert info.value.argument == "check_inertia"
