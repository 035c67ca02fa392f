"""Does stepping several uncertainty corners' plants together pay (issue 22, target 4)?

    python3 benchmarks/batched_plants.py [--robots panda two_link] [--corners 2 4 8]
        [--engines mujoco rk4] [--samples 600] [--repeats 5]

For each robot, engine and K, `npgmv_robotics.app.bench_batch.measure_batch` side by side in one
run (medians over `--repeats` alternating repetitions, wall and CPU µs per control sample for all
K corners; the corners: mass_scale evenly over [0.8, 1.25], a payload of 2 %..10 % of the moving
mass, `bench_batch.corner_errors`):

(a) plants only, each corner's recorded torques replayed: K `apply` calls one after another, and
    the batch: MuJoCo's rollout (`bench_batch.RolloutBatch`, one `mujoco.rollout.Rollout` call
    per sample) on the calling thread and on a pool of 2; rk4's batched state
    (`plants.rk4_batch.RK4Batch`);
(b) the whole closed loop of K NPGMV N = 10 controllers and K plants: K `simulate` runs one after
    another (the product), the K loops in lock step (`loop.together.simulate_together`) with K
    `apply` calls, and in lock step with the batch; every way's runs asserted equal to the
    `simulate` runs (states and torques, to 1e-12);
(c) why rk4's aba calls cannot be merged: `RK4Plant.apply` per corner beside its 4 x substeps
    `pinocchio.aba` calls, and `pinocchio.abaInParallel` per state on a batch of K states of ONE
    model (its ModelPool holds per-thread copies of one model: K corners, K models, cannot share
    a call; what RK4Batch saves is the Python around the aba calls).

The load (`os.getloadavg`) is printed beside the figures: the machine's other work swings the
absolute times; the ratios are measured side by side, and the CPU times are the work.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from npgmv_robotics.app.bench_batch import (  # noqa: E402
    corner_setup,
    measure_batch,
    measurement_text,
)

#: bench name -> (shipped scenario, overrides), as app/bench.py's arms
ROBOTS: dict[str, tuple[str, list[str]]] = {
    "panda": ("arm", ["robot.model=panda"]),
    "two_link": ("paper-two-link", []),
}


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure_rk4(name: str, k: int, samples: int, repeats: int) -> dict:
    """(c): the rk4 plant's apply beside its aba calls and abaInParallel on K states."""
    import pinocchio as pin

    spec, overrides = ROBOTS[name]
    setup, ref, plants, _ = corner_setup(spec, overrides, k, samples, engine="rk4")
    ts = ref.ts
    robot = setup.robot
    rng = np.random.default_rng(0)
    q = np.stack([robot.configuration(ref.q[0]) for _ in range(k)], axis=1)
    v = rng.normal(size=(robot.nv, k)) * 0.1
    tau = rng.normal(size=(robot.nv, k))
    reps = 2000
    models = [p.robot.model for p in plants]  # each corner's own model
    datas = [m.createData() for m in models]

    def applies():
        for p in plants:
            p.reset(ref.q[0], np.zeros(robot.nv))
        for _ in range(reps // 10):
            for p in plants:
                p.apply(np.zeros(robot.nv), ts)

    def abas():
        aba = pin.aba
        for _ in range(reps):
            for j in range(k):
                aba(models[j], datas[j], q[:, j], v[:, j], tau[:, j])

    pool1 = pin.ModelPool(robot.model, 1)
    pool2 = pin.ModelPool(robot.model, 2)
    a = np.empty((robot.nv, k))

    def parallel(pool, threads):
        def run():
            for _ in range(reps):
                pin.abaInParallel(threads, pool, q, v, tau, a)

        return run

    ways = {"apply": applies, "aba": abas, "abaInParallel1": parallel(pool1, 1)}
    ways["abaInParallel2"] = parallel(pool2, 2)
    med = {label: _median_time(way, repeats) for label, way in ways.items()}
    n = plants[0].substeps_for(ts)
    return {
        "robot": name,
        "K": k,
        "substeps": n,
        "apply_us": med["apply"] / (reps // 10) / k * 1e6,  # per corner and sample
        "aba_us": med["aba"] / reps / k * 1e6,  # per call
        "abaInParallel1_us": med["abaInParallel1"] / reps / k * 1e6,  # per state
        "abaInParallel2_us": med["abaInParallel2"] / reps / k * 1e6,
        "load": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=list(ROBOTS))
    parser.add_argument("--corners", nargs="+", type=int, default=[2, 4, 8])
    parser.add_argument(
        "--engines", nargs="+", default=["mujoco", "rk4"], choices=["mujoco", "rk4"]
    )
    parser.add_argument("--samples", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")  # the plants' start-up notices
    print(f"cores {os.cpu_count()}, load {os.getloadavg()}")
    for engine in args.engines:
        for name in args.robots:
            for k in args.corners:
                spec, overrides = ROBOTS[name]
                row = measure_batch(name, spec, overrides, k, args.samples, args.repeats, engine)
                print(measurement_text(row), flush=True)
                assert row["equal"], f"{name} {engine} K={k}: a way's runs differ from simulate's"
    for name in args.robots:
        row = measure_rk4(name, max(args.corners), args.samples, args.repeats)
        print(
            f"{name:>8s} rk4 K={row['K']} load {row['load']:.1f}: apply {row['apply_us']:.1f} µs "
            f"per corner ({row['substeps']} substeps = {4 * row['substeps']} aba of "
            f"{row['aba_us']:.2f} µs = {4 * row['substeps'] * row['aba_us']:.1f} µs); "
            f"abaInParallel per state: 1 thread {row['abaInParallel1_us']:.2f} µs, "
            f"2 threads {row['abaInParallel2_us']:.2f} µs (one model only)"
        )
    print(f"load at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
