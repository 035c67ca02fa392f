"""A validated Config -> the robot, reference, controller and plant it names, and one run of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npgmv_robotics.arm.controller import ArmNPGMVController
from npgmv_robotics.arm.baselines import ComputedTorqueController, PDController
from npgmv_robotics.app.config import Config
from npgmv_robotics.arm.default_reference import default_trajectory
from npgmv_robotics.errors import ConfigError
from npgmv_robotics.law.linear import Weighting
from npgmv_robotics.loop.reference import Reference, check_position_limits, generate_reference, load_trajectory
from npgmv_robotics.arm.robot import Robot, usable_limit
from npgmv_robotics.loop.simulate import PlantOptions, SimulationResult, simulate


def per_joint_vector(config: Config, key: str, n: int) -> np.ndarray:
    """A per-joint setting (scalar or list) as an (n,) array, length checked."""
    value = np.asarray(config.get(key), dtype=float)
    if value.ndim == 0:
        return np.full(n, float(value))
    if value.shape != (n,):
        raise ConfigError(key, f"has {value.size} values, the robot has {n} joints")
    return value


def load_robot(config: Config) -> Robot:
    """The arm, with its locked joints and, where robot.gravity is given, that gravity (m/s^2),
    which the controller's model and the simulated plant then share."""
    section = config.sections["robot"]
    if section["urdf"] is not None:
        robot = Robot.from_urdf(config.resolve_path("robot.urdf"), section["package_dirs"],
                                locked_joints=section["locked_joints"] or ())
    else:
        robot = Robot.from_example_robot_data(section["model"], section["locked_joints"])
    if section["gravity"] is not None:
        robot.set_gravity(np.array(section["gravity"]))
    return robot


def load_reference(config: Config, robot: Robot) -> Reference:
    """The trajectory file's reference, or the default one; in joint coordinates (nv), checked
    against the position limits by sampling (ruckig does not enforce them)."""
    tr = config.sections["trajectory"]
    if tr["file"] is None:
        spec = default_trajectory(robot, tr["amplitude"], tr["velocity_scale"], tr["dwell_s"])
    else:
        spec = load_trajectory(config.resolve_path("trajectory.file"))
        if spec.n_joints != robot.nv:
            raise ConfigError("trajectory.waypoints", f"have {spec.n_joints} joints, the robot "
                              f"has {robot.nv} joint coordinates ({', '.join(robot.joint_names_v)})")
    reference = generate_reference(spec, config.get("controller.ts"), settle_s=tr["settle_s"])
    check_position_limits(reference, *robot.coordinate_limits(), robot.joint_names_v)
    return reference


def torque_limit(config: Config, robot: Robot) -> np.ndarray:
    """plant.tau_limit, else the URDF's effortLimit; a joint whose URDF limit is zero or infinite
    (double_pendulum, bravo7's continuous joints) is left unsaturated (inf)."""
    if config.get("plant.tau_limit") is None:
        limit = robot.effort_limit
        return np.where(usable_limit(limit), limit, np.inf)
    return per_joint_vector(config, "plant.tau_limit", robot.nv)


def pd_gains(config: Config, n: int) -> tuple[np.ndarray, np.ndarray]:
    """K_P, K_D of the weighting P_c: from controller.bandwidth_rad_s (K_P = w^2, K_D = 2 zeta w,
    the same for every joint) when given, else controller.kp, controller.kd."""
    c = config.sections["controller"]
    if c["bandwidth_rad_s"] is not None:
        w, zeta = c["bandwidth_rad_s"], c["damping"]
        return w**2 * np.eye(n), 2 * zeta * w * np.eye(n)
    return (np.diag(per_joint_vector(config, "controller.kp", n)),
            np.diag(per_joint_vector(config, "controller.kd", n)))


def torque_scale(config: Config, robot: Robot) -> np.ndarray:
    """S with F_ck = -rho S^-1 and the PD baseline tau = S C_PD e: I ("none", the paper's
    F_ck = -rho I), or diag H(q) at the reference pose ("inertia": P_c's gains then act as
    accelerations, so one set of gains suits arms of any size)."""
    if config.get("controller.fc_scaling") == "inertia":
        return np.diag(np.diag(robot.mass_matrix(robot.reference_pose())))
    return np.eye(robot.nv)


def build_controller(config: Config, robot: Robot, kind: str | None = None,
                     horizon: int | None = None):
    """The controller named by controller.type (or `kind`), horizon overridable for compare."""
    c = config.sections["controller"]
    n, ts = robot.nv, c["ts"]
    Kp, Kd = pd_gains(config, n)
    S = torque_scale(config, robot)
    kind = kind or c["type"]
    if kind == "pd":
        return PDController(S @ Kp, S @ Kd, ts)
    if kind == "computed_torque":
        return ComputedTorqueController(robot, Kp, Kd, ts)
    est, w = config.sections["estimator"], config.sections["weighting"]
    Pc = None if w["D"] is None else Weighting(
        Aw=np.zeros((0, 0)) if w["A"] is None else w["A"], Bw=w["B"], Cw=w["C"], Dw=w["D"])
    return ArmNPGMVController(
        robot, ts, Kp, Kd, c["horizon"] if horizon is None else horizon, rho=c["rho"],
        torque_scale=S, gravity_offset=c["gravity_offset"],
        lam=c["lam"], delay=c["delay"], meas_noise_std=est["meas_noise_std"],
        accel_noise_std=est["accel_noise_std"],
        tau_limit=torque_limit(config, robot) if c["knows_tau_limit"] else None, Pc=Pc,
        disturbance_std=est["disturbance_std"], stability_check=c["stability_check"],
        antiwindup_gain=c["antiwindup_gain"])


def plant_options(config: Config, robot: Robot) -> PlantOptions:
    p = config.sections["plant"]
    return PlantOptions(tau_limit=torque_limit(config, robot), actuation_delay=p["delay"],
                        substeps=p["substeps"], meas_noise_std=p["meas_noise_std"],
                        seed=p["seed"],
                        viscous_friction=per_joint_vector(config, "plant.viscous_friction",
                                                          robot.nv),
                        coulomb_friction=per_joint_vector(config, "plant.coulomb_friction",
                                                          robot.nv))


def plant_robot(config: Config, robot: Robot) -> Robot:
    """The simulated arm: the controller's model, or a copy with the plant.* model errors (a
    payload on the last link, masses and inertias scaled); the controllers never see it."""
    p = config.sections["plant"]
    if not p["payload_kg"] and p["mass_scale"] == 1.0:
        return robot
    return robot.with_model_error(payload_kg=p["payload_kg"],
                                  payload_offset=np.array(p["payload_offset_m"]),
                                  mass_scale=p["mass_scale"])


@dataclass
class Setup:
    """Everything a run needs, built once (a compare reuses it for every controller)."""

    config: Config
    robot: Robot        # the model the controllers use
    reference: Reference
    plant: PlantOptions
    plant_robot: Robot | None = None  # the simulated arm (None: `robot`; differs under plant.*)

    def __post_init__(self) -> None:
        if self.plant_robot is None:
            self.plant_robot = self.robot

    @classmethod
    def from_config(cls, config: Config) -> Setup:
        robot = load_robot(config)
        return cls(config, robot, load_reference(config, robot), plant_options(config, robot),
                   plant_robot(config, robot))

    def run(self, kind: str | None = None, horizon: int | None = None,
            progress=None) -> SimulationResult:
        controller = build_controller(self.config, self.robot, kind, horizon)
        return simulate(self.plant_robot, controller, self.reference, self.plant,
                        progress=progress)
