"""The MuJoCo plant (plants issue): the same URDF compiled by MuJoCo gives the same dynamics as
Pinocchio, locked joints, model error, continuous joints, damping and friction are honoured,
instabilities stop the run with a message, and bad inputs are refused in one line."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

mujoco = pytest.importorskip("mujoco")

from npgmv_robotics.arm.robot import Robot  # noqa: E402
from npgmv_robotics.errors import BadArgument, Notice  # noqa: E402
from npgmv_robotics.plants.base import Plant, PlantStopped  # noqa: E402
from npgmv_robotics.plants.mujoco import MuJoCoPlant  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TWO_LINK = REPO / "urdf" / "two_link_planar.urdf"
TS = 0.002


def make(robot, **options) -> tuple[MuJoCoPlant, list[str]]:
    """A plant and the notices it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plant = MuJoCoPlant(robot, **options)
    return plant, [str(w.message) for w in caught if issubclass(w.category, Notice)]


@pytest.fixture(scope="module")
def arms() -> dict[str, Robot]:
    return {
        "two_link": Robot.from_urdf(TWO_LINK),
        "panda": Robot.from_example_robot_data("panda"),
        "ur5": Robot.from_example_robot_data("ur5"),
    }


def one_link(
    tmp_path: Path,
    inertia=(0.1, 0.1, 0.1),
    damping=0.0,
    friction=0.0,
    end_mass: bool = True,
    meshes: bool = False,
    name: str = "one_link",
) -> Robot:
    """A link spinning about z with its centre of mass on the axis (no gravity torque), izz the
    joint inertia; built straight from Pinocchio's parser (no loading checks)."""
    ixx, iyy, izz = inertia
    mesh = (
        (
            '<visual><geometry><mesh filename="package://gone/meshes/link.stl"/></geometry>'
            '</visual><collision><geometry><mesh filename="missing.dae"/></geometry>'
            "</collision>"
        )
        if meshes
        else ""
    )
    inertial = (
        (
            f'<inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="{ixx}" '
            f'iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>'
        )
        if end_mass
        else ""
    )
    path = tmp_path / f"{name}.urdf"
    path.write_text(f"""<robot name="{name}">
  <link name="base"/>
  <joint name="j" type="revolute"><parent link="base"/><child link="l"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="10"/>
    <dynamics damping="{damping}" friction="{friction}"/></joint>
  <link name="l">{inertial}{mesh}</link>
  <transmission name="t"><type>transmission_interface/SimpleTransmission</type></transmission>
  <gazebo reference="l"><material>Gazebo/Grey</material></gazebo>
</robot>""")
    return Robot(pin.buildModelFromUrdf(str(path)), urdf_path=str(path))


# ------------------------------------------------------------------ references


def rk4_reference(robot: Robot, theta0, v0, taus, ts=TS, substeps=2):
    """Classical RK4 on pinocchio.aba (on the configuration manifold), no friction: the joint
    coordinates after each sample (continuous joints unwrapped by accumulating increments)."""
    model, data = robot.model, robot.model.createData()
    q, v, theta = (
        robot.configuration(np.asarray(theta0, float)),
        np.array(v0, float),
        np.array(theta0, float),
    )
    h, out = ts / substeps, []
    for tau in taus:
        q_start = q
        for _ in range(substeps):
            a1 = pin.aba(model, data, q, v, tau)
            v2 = v + 0.5 * h * a1
            a2 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v), v2, tau)
            v3 = v + 0.5 * h * a2
            a3 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v2), v3, tau)
            v4 = v + h * a3
            a4 = pin.aba(model, data, pin.integrate(model, q, h * v3), v4, tau)
            q = pin.integrate(model, q, h / 6 * (v + 2 * v2 + 2 * v3 + v4))
            v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        theta = theta + pin.difference(model, q_start, q)
        out.append(theta.copy())
    return np.array(out)


def torque_sequence(robot: Robot, n=250, seed=3):
    """Gravity compensation (at the reference pose) plus seeded sinusoids of about 2 rad/s²."""
    rng = np.random.default_rng(seed)
    q = robot.reference_pose()
    g, scale = robot.gravity(q), 2.0 * np.diag(robot.mass_matrix(q))
    w, phase = rng.uniform(3, 12, robot.nv), rng.uniform(0, 2 * np.pi, robot.nv)
    t = TS * np.arange(n)[:, None]
    return g + scale * np.sin(w * t + phase)


def run(plant, theta0, v0, taus, ts=TS):
    plant.reset(theta0, v0)
    out = []
    for tau in taus:
        plant.apply(tau, ts)
        out.append(plant.measure())
    return np.array(out)


def mujoco_mass_matrix(plant: MuJoCoPlant, theta) -> np.ndarray:
    m, d = plant.mj_model, mujoco.MjData(plant.mj_model)
    d.qpos[plant.qpos_address] = theta
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return full[np.ix_(plant.dof_address, plant.dof_address)]


# ------------------------------------------------------------------ 1-3: the same dynamics


@pytest.mark.parametrize("name", ["two_link", "panda", "ur5"])
def test_rigid_arm_trajectory_matches_rk4_on_pinocchio(arms, name):
    robot = arms[name]
    plant, notices = make(robot, urdf_friction=False)
    assert isinstance(plant, Plant)
    theta0 = robot.coordinates(robot.reference_pose())
    v0 = np.random.default_rng(1).uniform(-0.5, 0.5, robot.nv)
    taus = torque_sequence(robot)
    reference = rk4_reference(robot, theta0, v0, taus)
    measured = run(plant, theta0, v0, taus)
    assert np.abs(measured - theta0).max() > 0.05  # it really moved
    assert np.abs(measured - reference).max() <= 1e-8
    assert plant.t == pytest.approx(0.5)
    q, v = plant.state()
    np.testing.assert_array_equal(q, measured[-1])


@pytest.mark.parametrize("name", ["two_link", "panda", "ur5"])
def test_rigid_arm_trajectory_matches_the_rk4_plant(arms, name):
    rk4 = pytest.importorskip("npgmv_robotics.plants.rk4")
    robot = arms[name]
    theta0 = robot.coordinates(robot.reference_pose())
    v0 = np.random.default_rng(2).uniform(-0.5, 0.5, robot.nv)
    taus = torque_sequence(robot, seed=5)
    reference = run(rk4.RK4Plant(robot, substeps=2, urdf_friction=False), theta0, v0, taus)
    measured = run(make(robot, urdf_friction=False)[0], theta0, v0, taus)
    assert np.abs(measured - reference).max() <= 1e-8


@pytest.mark.parametrize("name", ["two_link", "panda", "ur5"])
def test_start_up_check_matches_pinocchio(arms, name):
    plant, notices = make(arms[name])
    check = plant.model_check
    assert check["states"] == 4
    assert check["mass_matrix"] <= 1e-9 and check["bias"] <= 1e-9
    assert sum("match at 4 states" in n for n in notices) == 1


def test_start_up_check_with_model_error(arms):
    nominal = arms["panda"]
    robot = nominal.with_model_error(payload_kg=2.0, payload_offset=[0, 0, 0.1], mass_scale=1.2)
    plant, _ = make(robot)
    assert plant.model_check["mass_matrix"] <= 1e-9 and plant.model_check["bias"] <= 1e-9
    # and it is the erroneous arm that MuJoCo runs, not the nominal one
    theta = nominal.coordinates(nominal.reference_pose())
    H_mj, H = mujoco_mass_matrix(plant, theta), nominal.mass_matrix(nominal.reference_pose())
    assert np.abs(H_mj - H).max() > 0.1 * np.abs(H).max()
    total = plant.mj_model.body_subtreemass[0]
    assert total == pytest.approx(
        1.2 * sum(i.mass for i in nominal.model.inertias) + 2.0, rel=0.05
    )  # + the unscaled fixed root link


def test_locked_joints_are_honoured(arms):
    plant, _ = make(arms["panda"])
    assert plant.mj_model.nv == plant.mj_model.nq == 7
    assert list(plant.dof_address) == list(range(7))
    # a locked joint at a non-zero value (revolute and continuous), composed into the origin
    kinova = Robot.from_example_robot_data("kinova")
    theta = np.random.default_rng(4).uniform(-2, 2, kinova.nv)
    locked = ["j2s6s200_joint_4", "j2s6s200_joint_3"]  # continuous, revolute
    robot = Robot.from_urdf(
        kinova.urdf_path, locked_joints=locked, reference_pose=kinova.configuration(theta)
    )
    assert robot.nv == 4
    plant, _ = make(robot)
    assert plant.mj_model.nv == 4
    assert plant.model_check["mass_matrix"] <= 1e-9 and plant.model_check["bias"] <= 1e-9
    # a locked mimic joint whose leader stays free is welded, not coupled to its leader
    fingers = Robot.from_example_robot_data("panda", locked_joints=["panda_finger_joint2"])
    plant, _ = make(fingers)
    assert plant.mj_model.nv == 8 and plant.mj_model.neq == 0
    assert plant.model_check["mass_matrix"] <= 1e-9 and plant.model_check["bias"] <= 1e-9


# ------------------------------------------------------------------ 4: continuous joints


def test_continuous_joint_passes_pi_without_a_jump():
    robot = Robot.from_example_robot_data("double_pendulum_continuous")
    robot.set_gravity(np.zeros(3))
    assert robot.joint_kinds() == ["continuous", "continuous"]
    plant, _ = make(robot, urdf_friction=False)
    theta0, v0 = np.array([3.0, -3.0]), np.array([4.0, -4.0])
    taus = np.zeros((200, 2))
    measured = run(plant, theta0, v0, taus)
    assert measured[-1, 0] > np.pi + 0.3 and measured[-1, 1] < -np.pi - 0.3
    steps = np.abs(np.diff(np.vstack([theta0, measured]), axis=0))
    assert steps.max() < 0.05  # no 2 pi jump
    assert np.abs(measured - rk4_reference(robot, theta0, v0, taus)).max() <= 1e-8


# ------------------------------------------------------------------ 5: friction


@pytest.mark.parametrize(
    "integrator, rtol", [("rk4", 1e-8), ("implicitfast", 2e-2), ("euler", 2e-2)]
)
def test_damping_decays_like_exp_minus_b_over_i(tmp_path, integrator, rtol):
    I, b = 0.1, 0.5
    robot = one_link(tmp_path, inertia=(I, I, I), damping=b)
    plant, notices = make(robot, integrator=integrator)
    np.testing.assert_array_equal(plant.damping, [b])
    assert plant.mj_model.dof_damping[0] == b
    plant.reset([0.0], [1.0])
    t, v = [], []
    for k in range(200):
        plant.apply([0.0], TS)
        t.append(plant.t)
        v.append(plant.state()[1][0])
    expected = np.exp(-b / I * np.array(t))
    np.testing.assert_allclose(v, expected, rtol=rtol)
    assert not any("substeps" in n for n in notices)  # b/I = 5 1/s: not stiff

    # urdf_friction=False removes it; viscous_friction adds on top of the URDF's
    free, _ = make(robot, integrator=integrator, urdf_friction=False)
    assert run(free, [0.0], [1.0], np.zeros((100, 1)))[-1, 0] == pytest.approx(0.2, rel=1e-12)
    more, _ = make(robot, integrator=integrator, viscous_friction=0.5)
    more.reset([0.0], [1.0])
    for _ in range(100):
        more.apply([0.0], TS)
    assert more.state()[1][0] == pytest.approx(math.exp(-10 * 0.2), rel=rtol)


def test_coulomb_friction_is_frictionloss(tmp_path):
    """MuJoCo reads <dynamics friction> as frictionloss: while sliding, a constant deceleration
    F/I; coulomb_friction adds to it."""
    robot = one_link(tmp_path, friction=0.05)
    plant, _ = make(robot)
    assert plant.mj_model.dof_frictionloss[0] == 0.05
    plant.reset([0.0], [1.0])
    for _ in range(200):
        plant.apply([0.0], TS)
    assert plant.state()[1][0] == pytest.approx(1.0 - 0.5 * 0.4, rel=1e-3)
    more, _ = make(robot, coulomb_friction=0.05)
    assert more.mj_model.dof_frictionloss[0] == pytest.approx(0.1)
    none, _ = make(robot, urdf_friction=False)
    assert none.mj_model.dof_frictionloss[0] == 0.0 and none.mj_model.dof_damping[0] == 0.0


# ------------------------------------------------------------------ 6: stiffness, instability


def test_rk4_raises_substeps_for_stiff_damping_and_stays_stable(tmp_path):
    I, b = 1e-4, 1.0  # b/I = 1e4 1/s, as in the issue
    robot = one_link(tmp_path, inertia=(I, I, I), damping=b)
    plant, _ = make(robot)  # rk4, 2 substeps
    assert plant.h_max * b / I == pytest.approx(2.785 / 2.5)
    plant.reset([0.0], [1.0])
    with pytest.warns(Notice, match=r"joint j .*b/I = 1e\+04 1/s.*18 substeps per 2 ms"):
        plant.apply([0.0], TS)
    q, v = plant.state()
    assert 0 <= v[0] < 1e-8 and q[0] == pytest.approx(I / b, rel=1e-3)  # v0 I/b travelled
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once only
        for _ in range(50):
            plant.apply([0.1], TS)
    assert plant.state()[1][0] == pytest.approx(0.1 / b, rel=1e-9)  # terminal speed tau/b

    # without the raise, RK4 at h b/I = 10 blows up, and the plant stops with a message
    unguarded, _ = make(robot)
    unguarded.h_max = math.inf
    unguarded.reset([0.0], [1.0])
    with pytest.raises(PlantStopped) as stop:
        for _ in range(50):
            unguarded.apply([0.0], TS)
    text = str(stop.value)
    assert "\n" not in text and "unstable at t = " in text and "joint j" in text
    assert "plant.substeps" in text and '"implicitfast"' in text

    # implicitfast and MuJoCo's Euler take the damping implicitly: no raise, no blow-up
    for integrator in ("implicitfast", "euler"):
        implicit, _ = make(robot, integrator=integrator)
        assert implicit.h_max == math.inf
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            run(implicit, [0.0], [1.0], np.zeros((20, 1)))
        assert 0 <= implicit.state()[1][0] < 1e-6


def test_absurd_torque_stops_the_run_quietly(tmp_path, monkeypatch, capfd):
    robot = one_link(tmp_path)
    plant, _ = make(robot)
    monkeypatch.chdir(tmp_path)
    plant.reset([0.0], [0.0])
    plant.apply([1.0], TS)
    with pytest.raises(PlantStopped) as stop:
        plant.apply([1e12], TS)
    text = str(stop.value)
    assert text.startswith("mujoco plant: unstable at t = 0.0040 s: ")
    assert "QACC" in text and "(joint j)" in text and "\n" not in text
    out, err = capfd.readouterr()
    assert "WARNING" not in out + err  # MuJoCo printed nothing,
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # and wrote no log file
    plant.reset([0.0], [0.0])  # a reset starts afresh
    plant.apply([1.0], TS)
    assert plant.state()[1][0] == pytest.approx(1.0 / 0.1 * TS)


# ------------------------------------------------------------------ building


def test_meshes_missing_and_extra_elements_are_fine(tmp_path):
    robot = one_link(tmp_path, meshes=True)
    plant, _ = make(robot)
    assert plant.mj_model.ngeom == 0
    assert plant.model_check["mass_matrix"] <= 1e-12


def test_compiler_warnings_become_one_notice(tmp_path, monkeypatch, capfd):
    """MuJoCo's own warnings (printed, and appended to MUJOCO_LOG.TXT in the working directory)
    are collected into one Notice, and MuJoCo's handler is restored."""
    import npgmv_robotics.plants.mujoco as module

    original = module.mujoco_spec

    def with_a_deprecated_attribute(robot, **options):  # MuJoCo's compiler warns on it
        spec, inertias = original(robot, **options)
        spec.compiler.settotalmass = 1.0  # the link's own mass: nothing changes
        return spec, inertias

    monkeypatch.setattr(module, "mujoco_spec", with_a_deprecated_attribute)
    monkeypatch.chdir(tmp_path)
    before = mujoco.get_mju_user_warning()
    plant, notices = make(one_link(tmp_path))
    assert any(
        n.startswith(
            "mujoco plant: MuJoCo warned while compiling one_link: compiler attribute "
            "'settotalmass' is deprecated"
        )
        for n in notices
    )
    assert plant.model_check["mass_matrix"] <= 1e-12
    assert mujoco.get_mju_user_warning() is before
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "WARNING" not in "".join(capfd.readouterr())


def test_balanced_inertia_is_reported_as_model_error(tmp_path):
    robot = one_link(tmp_path, inertia=(0.01, 0.01, 0.1))  # 0.01 + 0.01 < 0.1
    plant, notices = make(robot)
    assert plant.balanced_links == ["l"]
    assert any("link(s) l " in n and "balanceinertia" in n and "model error" in n for n in notices)
    assert plant.model_check["mass_matrix"] > 0.1  # izz was changed
    assert any("differ at 4 states" in n for n in notices)


def test_massless_moving_link_is_refused_in_one_line(tmp_path):
    with pytest.raises(BadArgument, match=r"^robot: MuJoCo cannot compile .*mass") as e:
        make(one_link(tmp_path, end_mass=False))
    assert "\n" not in str(e.value)


def test_mimic_joint_follows_pinocchio(tmp_path):
    """MuJoCo's importer couples a <mimic> joint by a soft equality constraint: independent in
    Pinocchio, it is independent here; coupled rigidly by Pinocchio, it is refused."""
    path = tmp_path / "mimic.urdf"
    inertial = (
        '<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" '
        'ixz="0" iyz="0"/></inertial>'
    )
    path.write_text(f"""<robot name="mimic"><link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <link name="l1">{inertial}</link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/>
    <origin xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="j1" multiplier="2" offset="0.1"/></joint>
  <link name="l2">{inertial}</link></robot>""")
    independent, _ = make(Robot(pin.buildModelFromUrdf(str(path)), urdf_path=str(path)))
    assert independent.mj_model.neq == 0 and independent.mj_model.nv == 2
    assert independent.model_check["mass_matrix"] <= 1e-12
    coupled = Robot(pin.buildModelFromUrdf(str(path), mimic=True), urdf_path=str(path))
    with pytest.raises(
        BadArgument, match=r"^robot: .*joints the controller's model does not drive: j2"
    ):
        MuJoCoPlant(coupled)


def test_a_robot_without_urdf_is_refused():
    robot = Robot(pin.buildModelFromUrdf(str(TWO_LINK)))
    with pytest.raises(BadArgument, match="^robot: .*urdf_path"):
        MuJoCoPlant(robot)


# ------------------------------------------------------------------ 7: bad inputs


def test_bad_inputs_are_refused_in_one_line(arms):
    plant, _ = make(arms["two_link"])
    bad_calls = [  # (call, the argument named)
        (lambda: plant.apply(np.zeros(3), TS), "tau"),
        (lambda: plant.apply(np.zeros((2, 1)), TS), "tau"),
        (lambda: plant.apply([np.nan, 0.0], TS), "tau"),
        (lambda: plant.apply([np.inf, 0.0], TS), "tau"),
        (lambda: plant.apply(np.zeros(2), 0.0), "duration"),
        (lambda: plant.apply(np.zeros(2), -TS), "duration"),
        (lambda: plant.apply(np.zeros(2), float("nan")), "duration"),
        (lambda: plant.reset(np.zeros(3), np.zeros(2)), "q0"),
        (lambda: plant.reset(np.zeros(2), [0.0, np.inf]), "v0"),
        (lambda: MuJoCoPlant(arms["two_link"], integrator="rk45"), "integrator"),
        (lambda: MuJoCoPlant(arms["two_link"], substeps=0), "substeps"),
        (
            lambda: MuJoCoPlant(arms["two_link"], viscous_friction=[1.0, 2.0, 3.0]),
            "viscous_friction",
        ),
        (lambda: MuJoCoPlant(arms["two_link"], coulomb_friction=-1.0), "coulomb_friction"),
    ]
    for call, argument in bad_calls:
        with pytest.raises(BadArgument) as e:
            call()
        assert e.value.argument == argument and "\n" not in str(e.value)
    # a huge but finite torque (whose square overflows) is no input error: it makes the plant
    # unstable
    plant.reset(np.zeros(2), np.zeros(2))
    with pytest.raises(PlantStopped, match="unstable at t = 0.0020 s"):
        plant.apply([1e200, 0.0], TS)


# ------------------------------------------------------------------ 7: the work a plant chooses


def test_the_substeps_the_plant_chooses_are_known_before_any_step(tmp_path):
    I, b = 1e-4, 1.0
    plant, _ = make(one_link(tmp_path, inertia=(I, I, I), damping=b))
    assert plant.substeps_for(TS) == 18  # ceil(2 ms / h_max), said before the first apply
    assert plant.substeps_for(TS / 100) == 2  # short samples need no raise
    with pytest.warns(Notice, match="18 substeps"):
        plant.apply([0.0], TS)
    assert plant._n == plant.substeps_for(TS)


def test_absurd_substeps_are_refused_by_the_plant_itself(tmp_path):
    from npgmv_robotics.plants.base import MAX_SUBSTEPS

    robot = one_link(tmp_path)
    for value in (10**9, MAX_SUBSTEPS + 1):
        with pytest.raises(
            BadArgument,
            match=rf"^substeps: {value} integration steps.*"
            rf"limit is {MAX_SUBSTEPS}$",
        ):
            MuJoCoPlant(robot, substeps=value)
    # damping whose RK4 step would need millions of substeps: refused before a step, naming
    # implicitfast; implicitfast takes it (unconditionally stable in the damping)
    stiff, _ = make(one_link(tmp_path, inertia=(1e-4,) * 3, damping=1e9))
    with pytest.raises(
        BadArgument,
        match=r"^substeps: .* 17953321365 steps per 2 ms.*limit is 100000.*implicitfast",
    ):
        stiff.substeps_for(TS)
    stiff.reset([0.0], [1.0])
    with pytest.raises(BadArgument, match="implicitfast"):
        stiff.apply([0.0], TS)
    assert stiff.t == 0.0
    implicit, _ = make(
        one_link(tmp_path, inertia=(1e-4,) * 3, damping=1e9), integrator="implicitfast"
    )
    assert implicit.substeps_for(TS) == 2
    # (from rest: MuJoCo flags an acceleration b v / I beyond 1e10 as unstable, whatever the
    # integrator)
    out = run(implicit, [0.0], [0.0], np.full((50, 1), 5.0))
    assert np.all(np.isfinite(out))
    assert implicit.state()[1][0] == pytest.approx(5.0 / 1e9, rel=1e-6)  # terminal speed tau/b


def test_a_long_sample_runs_as_several_mujoco_calls(tmp_path, monkeypatch):
    """Python runs signal handlers between bytecodes only: no mj_step call runs more than
    STEP_CHUNK steps, so Ctrl-C and SIGTERM are handled within one chunk."""
    from npgmv_robotics.plants import mujoco as module

    I, b = 1e-4, 1.0
    robot = one_link(tmp_path, inertia=(I, I, I), damping=b)
    plant, _ = make(robot, substeps=2500)
    reference, _ = make(robot, substeps=2500)
    calls: list[int] = []

    def step(m, d, nstep=1):
        calls.append(nstep)
        mujoco.mj_step(m, d, nstep)

    plant._step = step
    plant.reset([0.0], [1.0])
    reference.reset([0.0], [1.0])
    plant.apply([0.3], TS)
    reference.apply([0.3], TS)
    assert calls == [module.STEP_CHUNK, module.STEP_CHUNK, 500]
    np.testing.assert_array_equal(plant.state()[0], reference.state()[0])  # the same steps
    np.testing.assert_array_equal(plant.state()[1], reference.state()[1])
