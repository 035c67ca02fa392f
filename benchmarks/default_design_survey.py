"""The robust default design on every arm (issue 21, item 4): the table of docs/robustness.md.

For every arm that `npgmv-robotics robots` lists and every shipped URDF, with defaults alone
(`run MODEL` / `run FILE.urdf`): which design the robust default takes (kept or closed form), its
robust pole radius over the default [uncertainty] set, its worst-joint RMS error (rad) and
status on the rk4 and the MuJoCo plant, against the nominal design of the scenario on the rigid
model (`controller.design = "given"`, no URDF friction; chain24's the bench's, rho = 0.1: the
scenario's own lags its tip beyond 0.1 rad), and the ratio.

    python3 benchmarks/default_design_survey.py [--only z1 so101 ...]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings

from npgmv_robotics.analysis.closed_loop import analyze
from npgmv_robotics.analysis.default_design import robust_default
from npgmv_robotics.analysis.design_cache import arm_specs
from npgmv_robotics.loop.metrics import metrics
from npgmv_robotics.scenario.schema import load_config
from npgmv_robotics.scenario.setup import Setup

RIGID = ["controller.design=given", "plant.urdf_friction=false", "controller.model_friction=false"]
RIGID_DESIGN = {"chain24": ["controller.rho=0.1"]}  # as tests/test_default_design_survey.py


def run(setup: Setup) -> tuple[float, str]:
    try:
        record = metrics(setup.run(), setup.loop.tau_limit)
    except Exception as exc:  # a run stopped on a non-finite state
        return float("inf"), type(exc).__name__
    return max(record["rms_error_rad"]), record["status"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    os.environ["NPGMV_DESIGN_CACHE"] = tempfile.mkdtemp()  # the shipped designs, not the user's
    print("| arm | design taken | robust radius | rk4 | MuJoCo | rigid-model design | ratio |")
    print("|---|---|---|---|---|---|---|")
    for name, spec, overrides in arm_specs():
        if args.only is not None and name not in args.only:
            continue
        t0 = time.perf_counter()
        cells = []
        taken, radius = "", float("nan")
        for engine in ("rk4", "mujoco"):
            setup, line = robust_default(
                Setup.from_config(load_config(spec, [*overrides, f"plant.engine={engine}"]))
            )
            if engine == "rk4":
                taken = "kept" if "kept for this arm" in (line or "") else "closed form"
                radius = analyze(setup, ("npgmv",), margins=False, robust_detail=False)[
                    "controllers"
                ][0]["robust"]["radius"]
            cells.append(run(setup))
        rigid_overrides = [*overrides, *RIGID, *RIGID_DESIGN.get(name, [])]
        rigid, _ = run(Setup.from_config(load_config(spec, rigid_overrides)))
        worst = max(rms for rms, _ in cells)
        print(
            f"| {name} | {taken} | {radius:.4f} | {cells[0][0]:.2g} {cells[0][1]} | "
            f"{cells[1][0]:.2g} {cells[1][1]} | {rigid:.2g} | {worst / rigid:.2g} |"
            f"  <!-- {time.perf_counter() - t0:.0f} s -->",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
