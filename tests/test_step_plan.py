"""The step plan (law/step_plan.py): one pure function decides the path of a sample, and the
law, the controller, the budget's prediction and the analysis's row all take it from there."""

import ast
import dataclasses
import pathlib

import numpy as np
import pytest

from npgmv_robotics.arm.plant_input import ManipulatorInput
from npgmv_robotics.law import compiled
from npgmv_robotics.law.step_plan import StepFacts, StepPlan, plan_step
from npgmv_robotics.loop.interfaces import Preview
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller, npgmv_is_structured

ARM = StepFacts(
    identical_channels=True,
    negative_diagonal_fc=True,
    m=7,
    n_blocks=11,
    fused=True,
    per_joint_model=True,
    arm_input=True,
    kernel_available=True,
    compiled=True,
)


def test_the_common_arm_design_runs_the_compiled_structured_step():
    plan = plan_step(ARM)
    assert plan == StepPlan(
        solve="structured",
        newton=False,
        one_system=True,  # 7 x 11: law/structured.py's size rule
        fused=True,
        channels=7,
        arm_step="compiled",
        configuration=False,
        m=7,
        n_blocks=11,
    )
    assert plan.structured
    assert plan.describe() == (
        "structured: 7 triangular systems of size 11, one back-substitution, in the compiled kernel"
    )


@pytest.mark.parametrize(
    "change, solve, newton",
    [
        (dict(identical_channels=False), "general", False),
        (dict(negative_diagonal_fc=False), "general", False),
        (dict(nonlinear_fc=True), "general", True),
        (dict(saturation_aware=True), "general", True),
        (dict(invertible_input=False), "general", False),
        (dict(coupled_input=True), "coupled", False),
        (dict(coupled_input=True, saturation_aware=True), "coupled", True),
    ],
)
def test_each_fact_that_breaks_the_structure_leaves_the_structured_solve(change, solve, newton):
    plan = plan_step(dataclasses.replace(ARM, **change))
    assert (plan.solve, plan.newton, plan.arm_step, plan.one_system) == (solve, newton, None, False)
    size = 77
    expected = {
        ("general", False): f"general: block back-substitution ({size} values)",
        ("general", True): f"general: block back-substitution, Newton per block ({size} values)",
        ("coupled", False): f"coupled: one dense solve of size {size}",
        ("coupled", True): f"coupled: one dense solve of size {size}",
    }[solve, newton]
    assert plan.describe() == expected


@pytest.mark.parametrize(
    "change, arm_step, configuration",
    [
        (dict(compiled=False), "numpy", False),
        (dict(kernel_available=False), "numpy", False),
        (dict(euclidean=False), "compiled", True),  # the kernel forms the configuration
        (dict(euclidean=False, compiled=False), None, False),  # NPGMV.control_at
        (dict(exact_damping=True), None, False),
        (dict(arm_input=False), None, False),
        (dict(fused=False), None, False),
    ],
)
def test_which_structured_arm_step_runs(change, arm_step, configuration):
    plan = plan_step(dataclasses.replace(ARM, **change))
    assert plan.solve == "structured"
    assert (plan.arm_step, plan.configuration) == (arm_step, configuration)
    if arm_step != "compiled":
        assert plan.describe() == "structured: one triangular system of size 77"


def test_fused_channels_and_the_size_rule():
    assert plan_step(dataclasses.replace(ARM, per_joint_model=False)).channels == 1
    assert plan_step(dataclasses.replace(ARM, fused=False)).channels == 1
    assert plan_step(dataclasses.replace(ARM, m=1)).channels == 1
    long = plan_step(dataclasses.replace(ARM, compiled=False, n_blocks=101))
    assert not long.one_system
    assert long.describe() == "structured: 7 triangular systems of size 101"


CASES = [
    ("paper-two-link", []),
    ("paper-two-link", ["controller.kp=[2000.0, 1000.0]"]),
    ("paper-two-link", ["controller.antiwindup_gain=3.0"]),
    ("paper-two-link", ["plant.tau_limit=30.0"]),
    ("arm", ["robot.model=kinova", "controller.horizon=5"]),
    ("arm", ["robot.urdf=urdf/damped_arm.urdf"]),
    ("arm", ["robot.model=z1", "controller.horizon=10"]),
]


@pytest.mark.parametrize("scenario, overrides", CASES)
def test_the_law_the_controller_and_the_budget_read_one_plan(scenario, overrides):
    """(The analysis's row reports `controller.plan`: tests/test_margins.py.)"""
    setup = Setup.from_config(load_config(scenario, overrides))
    controller = build_controller(setup.config, setup.robot)
    plan, law = controller.plan, controller.law
    assert plan.solve == law.plan.solve and plan.newton == law.plan.newton
    assert law.is_structured == plan.structured == (law.structured_solve is not None)
    assert npgmv_is_structured(setup.config, setup.robot) == plan.structured
    assert controller.step_path == plan.describe()
    assert controller.fused.channels == plan.channels
    assert (controller.compiled is not None) == (plan.arm_step == "compiled")
    if plan.arm_step == "compiled":
        assert isinstance(controller.compiled, compiled.CompiledStructuredStep)
    controller.compiled = None  # the plan is made again without the kernel
    assert controller.plan.arm_step in (None, "numpy") and controller.compiled is None
    if plan.structured and setup.robot.is_euclidean and plan.arm_step is not None:
        assert controller.plan.arm_step == "numpy"
        assert controller.step_path == law.solve_path


def test_compiled_can_only_be_set_to_none():
    setup = Setup.from_config(load_config("paper-two-link"))
    controller = build_controller(setup.config, setup.robot)
    with pytest.raises(TypeError, match="compiled can only be set to None"):
        controller.compiled = object()


@pytest.mark.parametrize("kernel", [True, False])
def test_the_law_records_the_u0_a_structured_step_applied(kernel):
    """The structured arm step tells the law its u0(t) (`NPGMV.record_u0`): last_U0 is the u0
    the step solved for, H^-1 (tau - n) at x^(t+k|t)."""
    setup = Setup.from_config(load_config("paper-two-link", ["controller.gravity_offset=false"]))
    controller = build_controller(setup.config, setup.robot)
    if not kernel:
        controller.compiled = None
    if controller.plan.arm_step is None:
        pytest.skip("the compiled kernel was not built")
    ref = setup.reference
    controller.law.last_U0 = None
    for i in range(3):
        preview = Preview(
            i, i * controller.ts, ref.window(i, controller.preview_samples), ref.v[i], ref.a[i]
        )
        tau = controller.step(np.array(ref.q[i]) + 1e-3, preview)
    H, n = controller.law.plant_input.inverse_affine_at(controller.fused.x_pred)
    u0 = controller.law.last_U0
    assert u0.shape == (1, 2)
    np.testing.assert_allclose(H @ u0[0] + n, tau, rtol=1e-10, atol=1e-10)


def test_the_arm_input_shows_its_model_and_data_read_only():
    setup = Setup.from_config(load_config("paper-two-link"))
    controller = build_controller(setup.config, setup.robot)
    plant_input = controller.law.plant_input
    assert isinstance(plant_input, ManipulatorInput)
    assert plant_input.model is setup.robot.model and plant_input.data is not setup.robot.data
    with pytest.raises(AttributeError):
        plant_input.model = None


MINE = [
    *sorted(pathlib.Path("npgmv_robotics/law").glob("*.py")),
    pathlib.Path("npgmv_robotics/arm/controller.py"),
    pathlib.Path("npgmv_robotics/arm/plant_input.py"),
    pathlib.Path("npgmv_robotics/arm/baselines.py"),
]


@pytest.mark.parametrize("path", MINE, ids=str)
def test_no_assert_guards_a_runtime_invariant_and_no_config_error_below_the_scenario(path):
    """`python -O` drops asserts, so the law and the arm's controller check explicitly; and
    they raise BadArgument naming their arguments, never ConfigError (the scenario layer maps
    arguments to the user's keys)."""
    root = pathlib.Path(__file__).resolve().parent.parent
    tree = ast.parse((root / path).read_text())
    asserts = [node.lineno for node in ast.walk(tree) if isinstance(node, ast.Assert)]
    assert asserts == [], f"{path}: assert at lines {asserts}"
    names = [
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    ]
    assert "ConfigError" not in names, path
