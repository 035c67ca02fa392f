"""Defaults that hold, on every arm (issue 21, item 4): with defaults alone every arm that
`robots` lists and every shipped URDF runs a design certified for the default [uncertainty] set,
tracks with status ok on the rk4 and the MuJoCo plant, and within 3x the error of the scenario's
nominal design on the rigid model (benchmarks/default_design_survey.py prints the table of
docs/robustness.md).

bravo7_no_ee is left out: in air its gravity at the reference pose needs more torque than its
URDF allows (test_arms.py::test_bravo7_cannot_hold_itself_in_air), so no design holds it.
chain24 (24 joints) takes the closed form's long-chain branch (analysis/default_design.py:
Lambda_N = K_D Ts where the inertia-normalised H has a mode far lighter than any other arm's).
Its rigid-model reference is the bench's design (rho = 0.1, app/bench.py): the scenario's own,
rho = 1, lags the chain's whipping tip beyond 0.1 rad (diverged, 6.8e-2 rad RMS), so it is no
yardstick."""

from __future__ import annotations

import numpy as np
import pytest

from npgmv_robotics.analysis.closed_loop import analyze
from npgmv_robotics.analysis.default_design import LIGHT_MODE_FLOOR, lightest_mode, robust_default
from npgmv_robotics.analysis.design_cache import arm_specs
from npgmv_robotics.loop.metrics import metrics
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup

CANNOT_HOLD_ITSELF = {"bravo7_no_ee"}
ARMS = [a for a in arm_specs() if a[0] not in CANNOT_HOLD_ITSELF]
ARMS = [pytest.param(*a, id=a[0]) for a in ARMS]
RIGID = ["controller.design=given", "plant.urdf_friction=false", "controller.model_friction=false"]
RIGID_DESIGN = {"chain24": ["controller.rho=0.1"]}  # the bench's (module docstring)


def _worst_rms(setup: Setup) -> tuple[float, str]:
    record = metrics(setup.run(), setup.loop.tau_limit)
    return max(record["rms_error_rad"]), record["status"]


@pytest.mark.slow  # every arm: the robust analysis and three runs each (chain24 the longest)
@pytest.mark.parametrize("name, spec, overrides", ARMS)
def test_defaults_alone_are_certified_and_track_on_both_plants(name, spec, overrides):
    pytest.importorskip("mujoco")
    rigid_overrides = [*overrides, *RIGID, *RIGID_DESIGN.get(name, [])]
    rigid, status = _worst_rms(Setup.from_config(load_config(spec, rigid_overrides)))
    assert status == "ok", f"{name}: the rigid-model design: {status}"
    for engine in ("rk4", "mujoco"):
        given = Setup.from_config(load_config(spec, [*overrides, f"plant.engine={engine}"]))
        setup, line = robust_default(given)
        assert line is not None and "no closed-form design" not in line, line
        robust = analyze(setup, ("npgmv",), margins=False, robust_detail=False)["controllers"][0]
        assert robust["robust"]["radius"] < 1.0, f"{name} ({engine}): {line}"
        rms, status = _worst_rms(setup)
        assert status == "ok" and np.isfinite(rms), f"{name} ({engine}): {status}"
        assert rms <= 3.0 * rigid, f"{name} ({engine}): {rms:.3g} rad vs rigid {rigid:.3g}"


def test_only_chain24_takes_the_long_chain_branch():
    """The branch changes no other arm's design: its lightest normalised-inertia mode is far
    below the floor, every other arm's far above it."""
    modes = {
        name: lightest_mode(Setup.from_config(load_config(spec, overrides)).robot)
        for name, spec, overrides in arm_specs()
    }
    assert modes.pop("chain24") < LIGHT_MODE_FLOOR / 5
    assert min(modes.values()) > 3 * LIGHT_MODE_FLOOR, modes
