"""A validated Config -> the robot, reference, controller and plant it names, and one run of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arm_npgmv import ArmNPGMVController
from .baselines import ComputedTorqueController, PDController
from .config import Config
from .errors import ConfigError
from .linear import Weighting
from .reference import Reference, check_position_limits, generate_reference, load_trajectory
from .robot import Robot
from .simulate import PlantOptions, SimulationResult, simulate


def per_joint_vector(config: Config, key: str, n: int) -> np.ndarray:
    """A per-joint setting (scalar or list) as an (n,) array, length checked."""
    value = np.asarray(config.get(key), dtype=float)
    if value.ndim == 0:
        return np.full(n, float(value))
    if value.shape != (n,):
        raise ConfigError(key, f"has {value.size} values, the robot has {n} joints")
    return value


def load_robot(config: Config) -> Robot:
    robot = config.sections["robot"]
    if robot["urdf"] is not None:
        return Robot.from_urdf(config.resolve_path("robot.urdf"), robot["package_dirs"])
    return Robot.from_example_robot_data(robot["model"])


def load_reference(config: Config, robot: Robot) -> Reference:
    if config.get("trajectory.file") is None:
        raise ConfigError("trajectory.file", "required: a TOML file of waypoints and limits")
    spec = load_trajectory(config.resolve_path("trajectory.file"))
    if spec.n_joints != robot.nq:
        raise ConfigError("trajectory.waypoints", f"have {spec.n_joints} joints, the robot has "
                          f"{robot.nq}")
    reference = generate_reference(spec, config.get("controller.ts"),
                                   settle_s=config.get("trajectory.settle_s"))
    check_position_limits(reference, robot.lower_position_limit, robot.upper_position_limit,
                          robot.joint_names)
    return reference


def torque_limit(config: Config, robot: Robot) -> np.ndarray:
    if config.get("plant.tau_limit") is None:
        limit = robot.effort_limit
        if not np.all(np.isfinite(limit)) or np.any(limit <= 0):
            raise ConfigError("plant.tau_limit", "the robot's effortLimit is zero or missing; "
                              "give plant.tau_limit (N·m)")
        return limit
    return per_joint_vector(config, "plant.tau_limit", robot.nv)


def build_controller(config: Config, robot: Robot, kind: str | None = None,
                     horizon: int | None = None):
    """The controller named by controller.type (or `kind`), horizon overridable for compare."""
    c = config.sections["controller"]
    n, ts = robot.nv, c["ts"]
    Kp = np.diag(per_joint_vector(config, "controller.kp", n))
    Kd = np.diag(per_joint_vector(config, "controller.kd", n))
    kind = kind or c["type"]
    if kind == "pd":
        return PDController(Kp, Kd, ts, difference=robot.difference)
    if kind == "computed_torque":
        return ComputedTorqueController(robot, Kp, Kd, ts)
    est, w = config.sections["estimator"], config.sections["weighting"]
    Pc = None if w["D"] is None else Weighting(
        Aw=np.zeros((0, 0)) if w["A"] is None else w["A"], Bw=w["B"], Cw=w["C"], Dw=w["D"])
    return ArmNPGMVController(
        robot, ts, Kp, Kd, c["horizon"] if horizon is None else horizon, rho=c["rho"],
        lam=c["lam"], delay=c["delay"], meas_noise_std=est["meas_noise_std"],
        accel_noise_std=est["accel_noise_std"], tau_limit=torque_limit(config, robot), Pc=Pc)


def plant_options(config: Config, robot: Robot) -> PlantOptions:
    p = config.sections["plant"]
    return PlantOptions(tau_limit=torque_limit(config, robot), actuation_delay=p["delay"],
                        substeps=p["substeps"], meas_noise_std=p["meas_noise_std"],
                        seed=p["seed"])


@dataclass
class Setup:
    """Everything a run needs, built once (a compare reuses it for every controller)."""

    config: Config
    robot: Robot
    reference: Reference
    plant: PlantOptions

    @classmethod
    def from_config(cls, config: Config) -> Setup:
        robot = load_robot(config)
        return cls(config, robot, load_reference(config, robot), plant_options(config, robot))

    def run(self, kind: str | None = None, horizon: int | None = None,
            progress=None) -> SimulationResult:
        controller = build_controller(self.config, self.robot, kind, horizon)
        return simulate(self.robot, controller, self.reference, self.plant, progress=progress)
