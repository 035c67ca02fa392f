"""The budget knows which designs are structured: their matrices are per joint, so a long
horizon that the dense estimate refuses fits, and the prediction made from the config before
anything is built is the path the built controller takes."""

import pytest

from npgmv_robotics.errors import ConfigError
from npgmv_robotics.scenario.budget import check_design_sizes, max_horizon
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup, build_controller, npgmv_is_structured

CASES = [
    ("paper-two-link", []),
    ("paper-two-link", ["controller.kp=[2000.0, 1000.0]"]),
    ("paper-two-link", ["controller.antiwindup_gain=3.0"]),
    ("paper-two-link", ["controller.antiwindup_gain=3.0", "controller.knows_tau_limit=false"]),
    ("paper-two-link", ["controller.derivative_filter_s=0.01", "estimator.disturbance_std=2.0"]),
    ("arm", ["robot.model=panda"]),
    ("arm", ["robot.urdf=urdf/damped_arm.urdf"]),  # N = 10: the damping is propagated
    ("arm", ["robot.urdf=urdf/damped_arm.urdf", "controller.horizon=1"]),
    ("arm", ["robot.urdf=urdf/damped_arm.urdf", "controller.model_friction=false"]),
]


@pytest.mark.parametrize("scenario, overrides", CASES)
def test_the_prediction_is_the_path_the_controller_takes(scenario, overrides):
    setup = Setup.from_config(load_config(scenario, overrides))
    controller = build_controller(setup.config, setup.robot)
    assert npgmv_is_structured(setup.config, setup.robot) == controller.law.is_structured


def test_a_long_structured_horizon_fits_where_the_dense_estimate_would_refuse_it():
    config = load_config("arm", ["robot.model=panda"])
    check_design_sizes(config, 7, horizon=1000, structured=True)  # 7 x 1001 per joint: fits
    with pytest.raises(ConfigError, match=r"choose N <= 386"):
        check_design_sizes(config, 7, horizon=1000, structured=False)
    with pytest.raises(ConfigError, match=r"per-joint matrices of size 2601.*N <= 2465"):
        check_design_sizes(config, 2, horizon=2600, structured=True)
    # NPGMV's own bound on the stacked values is said by the budget first
    assert max_horizon(24, structured=True) == 20000 // 24 - 1
    with pytest.raises(ConfigError, match=r"stacks 24024 values.*limit is 20000"):
        check_design_sizes(config, 24, horizon=1000, structured=True)
