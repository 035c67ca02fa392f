"""The arm in MuJoCo: the same URDF compiled by MuJoCo's own URDF importer, driven in joint
coordinates through the `Plant` interface.

What is modelled
----------------
The rigid-body dynamics of eq. (47) as MuJoCo computes them, H(q) q̈ + C(q, q̇) q̇ + g(q) = τ − f,
from the robot's URDF as the robot read it once (`robot.urdf`): MuJoCo's URDF importer reads its
text into a `mujoco.MjSpec` (`mujoco_spec`), edited so that it is the model the controller's
Pinocchio model describes:

- geometry dropped: every geom, mesh, material and texture is deleted from the spec, so a URDF
  whose meshes are missing runs; there are no contacts;
- compiler fusestatic = false, discardvisual = true: fusing static bodies would drop the
  rotational inertia of massless intermediate links (Panda's H was far off with it);
- the robot's locked joints (`robot.locked_joints`) are deleted, their body's placement composed
  with the joint's motion at its locked value (`robot.locked_configuration`);
- the robot's model error (`robot.model_error`, from `Robot.with_model_error`): every body's
  mass and inertia scaled by mass_scale, and a payload body (mass payload_kg at its origin,
  inertia 1e-6·payload_kg·I) at payload_offset_m in the body of the model's last joint, as
  Pinocchio's copy has it;
- position limits left out (limited = false) unless `joint_limits`, and always where the URDF's
  range is empty (lower = upper: no limits; the importer's warning about it is not repeated);
- fixed base (the URDF root is welded to the world, as in MuJoCo's importer), gravity
  `robot.model.gravity`, rotor inertia `robot.model.armature` (MuJoCo's dof_armature);
- joint friction f = B_v q̇ + Coulomb: MuJoCo 4's URDF importer itself reads
  <dynamics damping friction> into dof_damping and dof_frictionloss; the plant sets both from the
  robot (`robot.damping`, `robot.coulomb_friction`: the same numbers, one source) when
  `urdf_friction=True`, zeroes them when False, and adds `viscous_friction` (damping) and
  `coulomb_friction` (frictionloss) on top, scalar or per joint (model error: the controller does
  not see them). MuJoCo's frictionloss is a soft constraint: left at its defaults (solreffriction
  0.02 s, solimpfriction 0.9..0.95) a joint "held" below F_c creeps at (1 − d) τ / (d B I +
  (1 − d) b), d = 0.9, B = 2 / (0.95 · 0.02 s) (0.73 rad/s on a 1e-4 kg·m² wrist with
  b = 1 N·m·s/rad at 0.8 N·m of its 1 N·m; 0.04 rad/s on 0.01 kg·m²), so the plant, tuned against
  the exact stick-slip reference (`npgmv_robotics.plants.stick_slip`, docs/plants.md), runs
  MuJoCo's noslip solver on the friction rows (`NOSLIP_ITERATIONS` per step: no regularisation,
  no creep) and sets solreffriction's time constant to `FRICTION_TIMECONST_STEPS` time steps,
  MuJoCo's floor (a stopping joint then comes to rest within a few steps), only when there is
  Coulomb friction.

Each Pinocchio joint (named by `robot.joint_names_v`) must be a MuJoCo hinge (revolute,
continuous) or slide (prismatic); torques go into qfrc_applied at its dof address. A continuous
joint's hinge angle accumulates over turns, like a multi-turn encoder: that is the measurement.

Options
-------
integrator: "rk4" (MuJoCo's 4th-order Runge-Kutta, the default), "euler" (semi-implicit Euler,
with joint damping implicit) or "implicitfast" (damping and other velocity terms implicit);
each `apply(tau, duration)` runs `substeps` steps of duration / substeps. RK4 is explicit in the
damping: a stiff joint (large b/I) would blow up at a plain step, so the plant works out the
largest stable step h_max from the generalised eigenvalues of (B, H) at the reference pose and a
few random ones (h·λ_max ≤ 2.785/2.5, a factor 2.5 inside RK4's stability limit on the real axis)
and takes ceil(duration / h_max) substeps when that is more than `substeps`, saying so once
(`substeps_for(duration)` says it before any step; beyond `MAX_SUBSTEPS` it is refused, naming
"implicitfast", which takes damping implicitly: no step limit from it). A sample of more
than `STEP_CHUNK` steps runs as several mj_step calls, so that a signal is handled between them.
joint_limits: MuJoCo enforces the URDF position limits as soft constraints when True; False
(the default) leaves them out, as the Pinocchio plant does.

At start-up MuJoCo's mass matrix (mj_fullM) and bias forces (qfrc_bias = C q̇ + g; damping is
not in it) are compared with Pinocchio's at the reference pose and three seeded random states;
the largest relative differences are in `model_check` and reported in one Notice line.

Caveats
-------
- MuJoCo refuses inertias that violate the triangle inequality A + B ≥ C. The plant then compiles
  with balanceinertia="true", which changes them, and names the links: that is a difference
  from the controller's model, i.e. a model error (`model_check` shows its size).
- Coulomb friction is a constraint solved at every RK4 stage; a joint that reverses inside a step
  (no sticking in between) takes a velocity error of order (τ ± F_c) h / I there, which no damping
  forgets when there is none (2e-2 rad after 2 s on an undamped 0.01 kg·m² link; the rk4 plant's
  backward-Euler step 7e-4 rad). With damping, this plant agrees with the exact reference to
  2e-5 rad or better, and does not creep while sticking (docs/plants.md).
- MuJoCo refuses a moving link without mass (e.g. a massless link at the end of the chain) that
  Pinocchio accepts: lock that joint (robot.locked_joints) or give the link an inertial.
- A mimic joint that Pinocchio couples rigidly would be a soft equality constraint in MuJoCo:
  refused (lock it); a mimic joint that Pinocchio drives independently is independent here too.
- After an instability MuJoCo would reset itself and carry on; the plant disables that,
  checks MuJoCo's warnings and the state after every `apply` and raises `PlantStopped`.
- MuJoCo prints its warnings and appends them to MUJOCO_LOG.TXT in the working directory; the
  plant collects them instead: the importer's and the compiler's into one Notice (its handler
  is swapped only while building; the bindings issue the compiler's as Python warnings, handed to
  that handler), the simulation's into the `PlantStopped` message (the warning counters start at 1,
  and MuJoCo prints only at 0).
"""

from __future__ import annotations

import contextlib
import math
import warnings

import mujoco
import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import BadArgument, Notice, folded_c_output, notify, one_line, show
from npgmv_robotics.plants.base import (
    MAX_SUBSTEPS,
    PlantStopped,
    checked_duration,
    checked_substeps,
    checked_vector,
    per_joint_friction,
)

__all__ = ["MuJoCoPlant", "INTEGRATORS"]

INTEGRATORS = ("rk4", "euler", "implicitfast")
_RK4_REAL_LIMIT = 2.785  # RK4's stability interval on the negative real axis: h·λ ≤ 2.785
_RK4_SAFETY = 2.5  # h·λ_max ≤ 2.785 / 2.5 ≈ 1.1
_CHECK_STATES = 3  # random states in the start-up check, besides the reference pose
_PAYLOAD = "npgmv_payload"
# frictionloss tuned against the exact stick-slip reference (npgmv_robotics/plants/stick_slip.py,
# docs/plants.md): MuJoCo's noslip solver (the friction rows without the soft constraint's
# regularisation: no creep while sticking) with at most this many iterations per step, and
# solreffriction's time constant this many time steps (MuJoCo's floor, refsafe: the stiffest
# stable reference acceleration, a = -v / (0.95 * 1 step) on a sticking joint)
NOSLIP_ITERATIONS = 50
FRICTION_TIMECONST_STEPS = 2
# the most MuJoCo steps one mj_step call runs: a long sample is several calls, and between them
# Python runs its signal handlers (Ctrl-C, SIGTERM), which it cannot inside a C call
STEP_CHUNK = 1000
# the step of the central difference of MuJoCo's gravity torque in `linearised_dynamics` (rad on a
# hinge, m on a slide): near (45 ε)^(1/5), where its truncation and round-off errors meet
GRAVITY_FD_STEP = 1e-3


# ------------------------------------------------------------------ MuJoCo's model of the URDF


def _lock(spec, joint, values: np.ndarray) -> None:
    """Weld `joint` (deleted from `spec`) at configuration `values` (Pinocchio's nq values): its
    body's placement is composed with the joint's motion there."""
    body, name = joint.parent, joint.name
    kinds = mujoco.mjtJoint
    axis = np.asarray(joint.axis, dtype=float)
    norm = float(np.linalg.norm(axis))
    values = np.asarray(values, dtype=float)
    if joint.type in (kinds.mjJNT_HINGE, kinds.mjJNT_SLIDE) and not norm > 0:
        raise BadArgument(f"joint {name!r}", "has a zero axis: it cannot be locked")
    if joint.type == kinds.mjJNT_HINGE:  # revolute (1 value) or continuous (cos, sin)
        angle = math.atan2(values[1], values[0]) if values.size == 2 else float(values[0])
        motion = pin.SE3(pin.AngleAxis(angle, axis / norm).matrix(), np.zeros(3))
    elif joint.type == kinds.mjJNT_SLIDE:
        motion = pin.SE3(np.eye(3), float(values[0]) * axis / norm)
    elif joint.type == kinds.mjJNT_FREE and values.size == 7:
        motion = pin.XYZQUATToSE3(values)
    else:
        raise BadArgument(
            f"joint {name!r}",
            f"cannot be locked in the MuJoCo plant: it is a {kinds(joint.type).name} joint "
            "(revolute, continuous, prismatic, floating only)",
        )
    w, x, y, z = np.asarray(body.quat, dtype=float)
    here = pin.SE3(pin.Quaternion(w, x, y, z).normalized().matrix(), np.asarray(body.pos, float))
    placement = here * motion
    q = pin.Quaternion(placement.rotation)
    body.pos = placement.translation
    body.quat = [q.w, q.x, q.y, q.z]
    spec.delete(joint)


def mujoco_spec(robot, joint_limits: bool = False) -> tuple[mujoco.MjSpec, dict[str, np.ndarray]]:
    """MuJoCo's model of the robot's URDF, edited as the module docstring says: a `mujoco.MjSpec`
    from MuJoCo's URDF importer (on the text the robot read once, `robot.urdf`), and each link's
    inertia tensor as written (for naming the links MuJoCo had to balance)."""
    urdf = robot.urdf
    if urdf is None:
        raise BadArgument(
            "robot",
            f"the MuJoCo plant builds {robot.name} from its URDF, "
            "and this robot has none (its urdf_path is empty)",
        )
    outer = mujoco.get_mju_user_warning()
    heard: list[str] = []
    try:
        with _mujoco_warnings(mujoco, heard):
            spec = mujoco.MjSpec.from_string(urdf.text)
    except ValueError as exc:
        raise BadArgument(
            "robot", f"MuJoCo cannot read {robot.name}'s URDF {urdf.path!r}: {one_line(exc)}"
        ) from None
    for line in heard:  # an empty range means "no limits", and is left out below: not news
        if "has equal lower and upper limits" not in line:
            if outer is not None:
                outer(line)
            else:
                notify(f"mujoco plant: MuJoCo warned while reading {robot.name}: {line}")
    spec.compiler.fusestatic = False
    spec.compiler.discardvisual = True
    for element in [*spec.geoms, *spec.meshes, *spec.materials, *spec.textures]:
        spec.delete(element)  # no geometry: no contacts, and missing meshes do not matter
    joints = {j.name: j for j in spec.joints}
    # a mimic joint Pinocchio drives independently (or whose leader is locked or coupled) is
    # independent here too, and a locked one is welded: MuJoCo's importer couples a mimic joint
    # (name1) to its leader (name2) by a soft equality constraint
    free, locked = set(robot.joint_names_v), set(robot.locked_joints)
    for equality in list(spec.equalities):
        if equality.type == mujoco.mjtEq.mjEQ_JOINT and (
            equality.name1 in free or equality.name1 in locked or equality.name2 not in free
        ):
            spec.delete(equality)
    for name in robot.locked_joints:
        if name not in joints:
            raise BadArgument(
                "robot",
                f"locks joint {name!r}, and its URDF {urdf.path!r} has no joint of that name",
            )
        if name not in robot.locked_configuration:
            raise BadArgument(
                "robot",
                f"locks joint {name!r} but does not say at which value (its locked_configuration)",
            )
        _lock(spec, joints.pop(name), robot.locked_configuration[name])
    # position limits: left out unless asked for, and never when empty (MuJoCo warns on them)
    for joint in joints.values():
        if not joint_limits or not joint.range[0] < joint.range[1]:
            joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE

    error = robot.model_error or {}
    scale = float(error.get("mass_scale", 1.0))
    if scale != 1.0:
        for body in spec.bodies[1:]:
            body.mass = scale * body.mass
            body.fullinertia = scale * np.asarray(body.fullinertia)
            body.inertia = scale * np.asarray(body.inertia)
    payload = float(error.get("payload_kg", 0.0))
    if payload:
        last = robot.model.names[robot.model.njoints - 1]
        if last not in joints:
            raise BadArgument(
                "robot",
                f"its model error's payload goes on the child link of joint {last!r}, which "
                "the URDF does not give",
            )
        names = {b.name for b in spec.bodies}
        name = _PAYLOAD
        while name in names:
            name += "_"
        i = 1e-6 * payload
        joints[last].parent.add_body(
            name=name,
            pos=np.asarray(error.get("payload_offset_m", [0, 0, 0]), dtype=float),
            mass=payload,
            ipos=[0.0, 0.0, 0.0],  # the point mass at the body's origin (the default is unset)
            inertia=[i, i, i],
            explicitinertial=True,
        )

    inertias: dict[str, np.ndarray] = {}
    for body in spec.bodies[1:]:
        if body.explicitinertial:
            xx, yy, zz, xy, xz, yz = np.asarray(body.fullinertia, dtype=float)
            if np.all(np.isfinite(body.fullinertia)):
                inertias[body.name] = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
            else:  # given as principal moments
                inertias[body.name] = np.diag(np.asarray(body.inertia, dtype=float))
    return spec, inertias


# ------------------------------------------------------------------ the plant


class MuJoCoPlant:
    """The robot's URDF simulated by MuJoCo (module docstring), in joint coordinates.

    robot: an `npgmv_robotics.arm.robot.Robot` (the plant's copy, model errors included);
    substeps: MuJoCo steps per `apply` (at least; raised for RK4 on stiff damping);
    integrator: "rk4", "euler" or "implicitfast"; urdf_friction: apply the URDF's damping and
    friction; viscous_friction (N·m·s/rad) and coulomb_friction (N·m), scalar or per joint,
    add to them; joint_limits: let MuJoCo enforce the URDF position limits.

    Attributes: mj_model, mj_data (MuJoCo's), qpos_address and dof_address (per Pinocchio
    velocity coordinate), damping and frictionloss (per joint, as applied), h_max (the largest
    RK4 step the damping allows; inf otherwise), model_check (start-up comparison), t (s).
    """

    name = "mujoco"

    def __init__(
        self,
        robot,
        substeps: int = 2,
        integrator: str = "rk4",
        urdf_friction: bool = True,
        viscous_friction: np.ndarray | float = 0.0,
        coulomb_friction: np.ndarray | float = 0.0,
        joint_limits: bool = False,
    ) -> None:
        self._mujoco = mujoco
        substeps = checked_substeps(substeps)
        if integrator not in INTEGRATORS:
            raise BadArgument(
                "integrator",
                f"must be one of {', '.join(INTEGRATORS)}, got {show(integrator)}",
            )
        nv = robot.nv
        self.robot, self.nv, self.substeps, self.integrator = robot, nv, int(substeps), integrator
        viscous = per_joint_friction("viscous_friction", viscous_friction, nv)
        coulomb = per_joint_friction("coulomb_friction", coulomb_friction, nv)
        if urdf_friction:
            viscous = viscous + np.maximum(robot.damping, 0.0)
            coulomb = coulomb + np.maximum(robot.coulomb_friction, 0.0)
        self.damping, self.frictionloss = viscous, coulomb

        heard: list[str] = []
        with _mujoco_warnings(mujoco, heard):
            m = self._compile(robot, joint_limits)
        if heard:
            notify(
                f"mujoco plant: MuJoCo warned while compiling {robot.name}: "
                + "; ".join(one_line(h) for h in dict.fromkeys(heard))
            )
        self._map_joints(m, robot)
        dof = self.dof_address
        m.opt.integrator = {
            "rk4": mujoco.mjtIntegrator.mjINT_RK4,
            "euler": mujoco.mjtIntegrator.mjINT_EULER,
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        }[integrator]
        m.opt.gravity[:] = np.asarray(robot.model.gravity.linear, dtype=float)
        m.dof_damping[:] = 0.0
        m.dof_frictionloss[:] = 0.0
        m.dof_armature[:] = 0.0
        m.dof_damping[dof] = viscous
        m.dof_frictionloss[dof] = coulomb
        self._coulomb = bool(np.any(coulomb > 0))
        if self._coulomb:  # and solreffriction at each duration's step (_set_duration)
            m.opt.noslip_iterations = NOSLIP_ITERATIONS
        m.dof_armature[dof] = np.asarray(robot.model.armature, dtype=float)
        m.jnt_stiffness[:] = 0.0
        # MuJoCo would reset the state after a NaN/huge acceleration and carry on: stop instead
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        if not joint_limits:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        self.mj_model, self.mj_data = m, mujoco.MjData(m)

        with _mujoco_warnings(mujoco, heard):
            self.model_check, stiffest = self._check_model(self._check_states())
        self.h_max = math.inf
        self._stiffest = ""
        if integrator == "rk4" and stiffest is not None:
            lam, joint, b, inertia = stiffest
            self.h_max = _RK4_REAL_LIMIT / _RK4_SAFETY / lam
            self._stiffest = (
                f"joint {joint} has b = {b:.3g} N·m·s/rad on an effective inertia "
                f"of {inertia:.3g} kg·m² (b/I = {b / inertia:.3g} 1/s)"
            )
        check = self.model_check
        verdict = "match" if max(check["mass_matrix"], check["bias"]) <= 1e-6 else "differ"
        notify(
            f"mujoco plant: MuJoCo's and Pinocchio's dynamics of {robot.name} {verdict} at "
            f"{check['states']} states: mass matrix to {check['mass_matrix']:.1e}, bias forces "
            f"(C q̇ + g) to {check['bias']:.1e} (largest relative difference)"
        )

        # fast paths: views of MuJoCo's arrays, and slices when the addresses are 0..nv-1
        d = self.mj_data
        ident = np.arange(nv)
        self._q_index = (
            slice(0, nv) if np.array_equal(self.qpos_address, ident) else self.qpos_address
        )
        self._v_index = slice(0, nv) if np.array_equal(dof, ident) else dof
        self._qpos, self._qvel, self._qfrc = d.qpos, d.qvel, d.qfrc_applied
        self._warnings = d.warning.number
        self._quiet = np.ones_like(self._warnings).tobytes()
        self._shape = (nv,)
        self._step = mujoco.mj_step
        self._duration = None
        self._n = self.substeps
        self._told_substeps = False
        self.t = 0.0
        self._linearisation_data: mujoco.MjData | None = (
            None  # linearised_dynamics' own MjData, made when first asked
        )
        self.reset(np.array(robot.coordinates(robot.reference_pose()), dtype=float), np.zeros(nv))

    # ------------------------------------------------------------------ building

    def _compile(self, robot, joint_limits: bool):
        """MuJoCo's model of `mujoco_spec`, compiled; where MuJoCo refuses an inertia (A + B < C)
        compiled again with balanceinertia, and the links it changed named in a Notice."""
        mujoco = self._mujoco
        self.balanced_links: list[str] = []
        spec, inertias = mujoco_spec(robot, joint_limits=joint_limits)
        try:
            return _compiled(spec)
        except ValueError as exc:
            message = one_line(exc)
            if "balanceinertia" not in message and "A + B" not in message:
                raise BadArgument(
                    "robot", f"MuJoCo cannot compile {robot.name} ({robot.urdf_path}): {message}"
                ) from None
        spec.compiler.balanceinertia = True
        try:
            m = _compiled(spec)
        except ValueError as exc:
            raise BadArgument(
                "robot",
                f"MuJoCo cannot compile {robot.name} ({robot.urdf_path}): {one_line(exc)}",
            ) from None
        changed = []
        for body in range(1, m.nbody):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body)
            if name in inertias:
                principal = np.sort(np.linalg.eigvalsh(inertias[name]))
                scale = max(float(np.abs(principal).max()), 1e-300)
                if np.abs(np.sort(m.body_inertia[body]) - principal).max() > 1e-9 * scale:
                    changed.append(name)
        notify(
            f"mujoco plant: MuJoCo refused the inertia of {robot.name}'s link(s) "
            f"{', '.join(changed) or '(unknown)'} (principal moments violate A + B >= C) and "
            "changed it (balanceinertia): the plant differs there from the controller's "
            "model, a model error"
        )
        self.balanced_links = changed
        return m

    def _map_joints(self, m, robot) -> None:
        """qpos and dof address of each Pinocchio velocity coordinate, by joint name."""
        mujoco = self._mujoco
        hinge, slide = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
        names, kinds = robot.joint_names_v, robot.joint_kinds()
        qadr, dof, mj_joints = [], [], []
        for name, kind in zip(names, kinds):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if kind not in ("revolute", "continuous", "prismatic") or names.count(name) != 1:
                raise BadArgument(
                    f"joint {name!r}",
                    f"is a {kind} joint: the MuJoCo "
                    "plant drives revolute, continuous and prismatic joints only",
                )
            if j < 0:
                raise BadArgument(f"joint {name!r}", f"is not in MuJoCo's model of {robot.name}")
            expected = slide if kind == "prismatic" else hinge
            if m.jnt_type[j] != expected:
                raise BadArgument(
                    f"joint {name!r}",
                    f"is {kind} in Pinocchio but a "
                    f"{mujoco.mjtJoint(m.jnt_type[j]).name} joint in MuJoCo",
                )
            qadr.append(int(m.jnt_qposadr[j]))
            dof.append(int(m.jnt_dofadr[j]))
            mj_joints.append(j)
        extra = [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(m.njnt)
            if j not in mj_joints
        ]
        if extra or m.nv != len(dof):
            raise BadArgument(
                "robot",
                f"MuJoCo's model of {robot.name} has joints the "
                f"controller's model does not drive: {', '.join(map(str, extra))} "
                "(a mimic joint Pinocchio couples rigidly?); lock them (the robot's "
                "locked_joints)",
            )
        self.qpos_address = np.array(qadr, dtype=int)
        self.dof_address = np.array(dof, dtype=int)

    def _check_states(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The reference pose at rest and a few seeded random states inside the limits."""
        robot, nv = self.robot, self.nv
        lo, hi = robot.coordinate_limits()
        lo = np.where(np.isfinite(lo), lo, -np.pi)
        hi = np.where(np.isfinite(hi), hi, np.pi)
        rng = np.random.default_rng(20240611)
        states = [(np.array(robot.coordinates(robot.reference_pose()), float), np.zeros(nv))]
        for _ in range(_CHECK_STATES):
            states.append((rng.uniform(lo, hi), rng.uniform(-1.0, 1.0, nv)))
        return states

    def _check_model(self, states):
        """Largest relative differences of MuJoCo's H and C q̇ + g from Pinocchio's, and the
        stiffest damping (λ_max of H⁻¹B, joint, b, effective inertia) over `states`."""
        mujoco, m, d, robot = self._mujoco, self.mj_model, self.mj_data, self.robot
        dof = self.dof_address
        full = np.zeros((m.nv, m.nv))
        dh = db = 0.0
        stiffest = None
        for theta, v in states:
            mujoco.mj_resetData(m, d)
            d.qpos[self.qpos_address] = theta
            d.qvel[dof] = v
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, full)
            H_mj, b_mj = full[np.ix_(dof, dof)], d.qfrc_bias[dof]
            q = robot.configuration(theta)
            H, b = robot.mass_matrix(q), robot.nle(q, v)
            scale_h = float(np.abs(H).max())
            dh = max(dh, float(np.abs(H_mj - H).max()) / scale_h)
            db = max(db, float(np.abs(b_mj - b).max()) / max(float(np.abs(b).max()), scale_h))
            if np.any(self.damping > 0):
                lam = _largest_rate(self.damping, H_mj)
                if stiffest is None or lam > stiffest[0]:
                    inverse_diag = np.diag(np.linalg.inv(H_mj))
                    i = int(np.argmax(self.damping * inverse_diag))
                    stiffest = (
                        lam,
                        robot.joint_names_v[i],
                        float(self.damping[i]),
                        float(1.0 / inverse_diag[i]),
                    )
        mujoco.mj_resetData(m, d)
        return {"states": len(states), "mass_matrix": dh, "bias": db}, stiffest

    # ------------------------------------------------------------------ the model, linearised

    def linearised_dynamics(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, dg/dθ) of MuJoCo's compiled model at the pose θ at rest (θ: nv joint coordinates,
        a hinge's qpos for a revolute or continuous joint), both (nv, nv) in the order of the
        robot's velocity coordinates (`dof_address`): the plant's own linearisation of eq. (47)
        for the closed-loop margins (`npgmv_robotics.analysis.margins`), with whatever MuJoCo
        changed in compiling (balanceinertia) in it.

        H is MuJoCo's mass matrix (mj_fullM, rotor inertia included); g(θ) is MuJoCo's bias
        force at q̇ = 0 (qfrc_bias = C(θ, 0)·0 + g(θ)). MuJoCo has no analytic position
        derivative of it (mjd_inverseFD is a finite difference too), so dg/dθ is the fourth-order
        central difference (g(θ−2h) − 8g(θ−h) + 8g(θ+h) − g(θ+2h)) / 12h per coordinate, h =
        `GRAVITY_FD_STEP` (rad, or m on a slide): truncation h⁴ g⁽⁵⁾/30 and round-off about
        1.5 ε|g|/h, both near 1e-12 of |g| (exact for a gravity torque polynomial of degree ≤ 4
        in a slide's coordinate). It runs on an MjData of its own: the plant's state (qpos,
        qvel, time, warnings) is not touched."""
        theta = self._checked("theta", theta)
        mujoco, m = self._mujoco, self.mj_model
        d = self._linearisation_data
        if d is None:
            d = self._linearisation_data = mujoco.MjData(m)
        qadr, dof = self.qpos_address, self.dof_address

        def evaluate(at: np.ndarray):  # MuJoCo's data at `at`, at rest
            d.qpos[qadr] = at
            d.qvel[:] = 0.0
            mujoco.mj_fwdPosition(m, d)  # kinematics and the mass matrix (qM)
            mujoco.mj_fwdVelocity(m, d)  # qfrc_bias (here gravity alone: q̇ = 0)
            return d

        mujoco.mj_resetData(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, evaluate(theta), full)
        H = full[np.ix_(dof, dof)].copy()
        h = GRAVITY_FD_STEP
        dg = np.zeros((self.nv, self.nv))
        for j in range(self.nv):
            column = np.zeros(self.nv)
            for k, weight in ((-2, 1.0), (-1, -8.0), (1, 8.0), (2, -1.0)):
                at = theta.copy()
                at[j] += k * h
                column += weight * evaluate(at).qfrc_bias[dof]
            dg[:, j] = column / (12.0 * h)
        return H, dg

    # ------------------------------------------------------------------ Plant interface

    def reset(self, q0: np.ndarray, v0: np.ndarray) -> None:
        """Start at joint coordinates q0 and velocities v0 (nv each), at t = 0."""
        q0, v0 = self._checked("q0", q0), self._checked("v0", v0)
        m, d = self.mj_model, self.mj_data
        self._mujoco.mj_resetData(m, d)
        self._qpos[self._q_index] = q0
        self._qvel[self._v_index] = v0
        # MuJoCo prints a warning (and appends it to MUJOCO_LOG.TXT in the working directory)
        # only while its counter is 0; start the counters at 1 and report any increase ourselves
        self._warnings[:] = 1
        self.t = 0.0

    def measure(self) -> np.ndarray:
        """The joint coordinates now (nv): hinge angles accumulate over turns."""
        return self._qpos[self._q_index].copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) now: MuJoCo's qpos and qvel of the arm's joints, in joint coordinates."""
        return self._qpos[self._q_index].copy(), self._qvel[self._v_index].copy()

    def apply(self, tau: np.ndarray, duration: float) -> None:
        """Hold tau (nv) for `duration` s: substeps MuJoCo steps of duration / substeps."""
        try:
            raw = np.asarray(tau)
        except (TypeError, ValueError):  # ragged: refused by the check below
            raw = None
        # anything but float64 (ints converted; bool, complex, strings refused) by the check
        tau = raw if raw is not None and raw.dtype == np.float64 else self._checked("tau", tau)
        # cheap checks first: a sum is non-finite if an entry is (or if it overflows)
        if tau.shape != self._shape or not (math.isfinite(tau.sum()) or np.isfinite(tau).all()):
            self._checked("tau", tau)
        if duration != self._duration:
            self._set_duration(duration)
        self._qfrc[self._v_index] = tau
        n = self._n
        if n <= STEP_CHUNK:
            self._step(self.mj_model, self.mj_data, n)
        else:  # in chunks: signal handlers run between them
            while n > 0:
                self._step(self.mj_model, self.mj_data, min(n, STEP_CHUNK))
                n -= STEP_CHUNK
        qpos, qvel = self._qpos, self._qvel
        if self._warnings.tobytes() != self._quiet or not math.isfinite(qvel.sum() + qpos.sum()):
            self._stop(tau, duration)
        self.t += duration

    # ------------------------------------------------------------------ helpers

    def _checked(self, name: str, x) -> np.ndarray:
        return checked_vector(name, x, self.nv)

    def substeps_for(self, duration: float) -> int:
        """The MuJoCo steps `apply(tau, duration)` takes: `substeps`, raised for RK4 on stiff
        damping to ceil(duration / h_max) (the module docstring); known before any step, for the
        scenario's budget. One BadArgument naming substeps when that is beyond MAX_SUBSTEPS."""
        duration = checked_duration(duration)
        n = self.substeps
        if duration > n * self.h_max:
            n = math.ceil(duration / self.h_max)
        if n > MAX_SUBSTEPS:
            raise BadArgument(
                "substeps",
                f"integrator rk4 is explicit in joint damping and {self._stiffest}: it would "
                f"take {n} steps per {duration * 1e3:.4g} ms sample (steps <= "
                f"{self.h_max:.3g} s); the limit is {MAX_SUBSTEPS}: use integrator "
                '"implicitfast" (damping taken implicitly, no step limit from it) or less damping',
            )
        return n

    @property
    def work_per_substep(self) -> float:
        """Roughly what one MuJoCo step costs, in `pinocchio.aba` calls (for the scenario's time
        budget): RK4 four stages, Euler and implicitfast one (the noslip solver of Coulomb
        friction adds up to a third on xarm7, left out of this rough figure)."""
        return 3.0 if self.integrator == "rk4" else 1.0

    def _set_duration(self, duration) -> None:
        duration = checked_duration(duration)
        n = self.substeps_for(duration)
        if n > self.substeps:
            if not self._told_substeps:
                self._told_substeps = True
                notify(
                    f"mujoco plant: integrator rk4 is explicit in joint damping and "
                    f"{self._stiffest}: {n} substeps per {duration * 1e3:.4g} ms sample "
                    f"instead of {self.substeps} (steps <= {self.h_max:.3g} s); "
                    'plant.mujoco_integrator = "implicitfast" takes damping implicitly'
                )
        self._duration, self._n = duration, n
        self.mj_model.opt.timestep = duration / n
        if self._coulomb:  # solreffriction (time constant, damping ratio) at MuJoCo's floor
            self.mj_model.dof_solref[self.dof_address] = [
                FRICTION_TIMECONST_STEPS * duration / n,
                1.0,
            ]

    def _stop(self, tau: np.ndarray, duration: float) -> None:
        mujoco, d = self._mujoco, self.mj_data
        W = mujoco.mjtWarning
        what = "non-finite joint positions or velocities"
        # the likeliest cause first: a bad acceleration makes bad velocities, then positions
        for w in (
            W.mjWARN_BADQACC,
            W.mjWARN_BADQVEL,
            W.mjWARN_BADQPOS,
            W.mjWARN_INERTIA,
            W.mjWARN_CNSTRFULL,
            W.mjWARN_CONTACTFULL,
            W.mjWARN_BADCTRL,
        ):
            w = int(w)
            if self._warnings[w] > 1:
                info = int(d.warning[w].lastinfo)
                what = one_line(mujoco.mju_warningText(w, info))
                what = what.replace(" The simulation is unstable.", "").rstrip(".")
                name = (
                    self._dof_name(info)
                    if w in (int(W.mjWARN_BADQACC), int(W.mjWARN_BADQVEL), int(W.mjWARN_INERTIA))
                    else None
                )
                if name and f"DOF {info}" in what:
                    what = what.replace(f"DOF {info}", f"DOF {info} (joint {name})")
                break
        raise PlantStopped(
            f"mujoco plant: unstable at t = {self.t + duration:.4f} s: {what} (integrator "
            f"{self.integrator}, {self._n} substeps of {duration / self._n:.3g} s, |tau| up to "
            f"{np.abs(tau).max():.3g}); try more plant.substeps or "
            'plant.mujoco_integrator = "implicitfast"'
        )

    def _dof_name(self, dof: int) -> str | None:
        hits = np.flatnonzero(self.dof_address == dof)
        return self.robot.joint_names_v[int(hits[0])] if hits.size else None


def _compiled(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """spec.compile(), MuJoCo's compiler warnings handed to MuJoCo's warning handler (the
    bindings issue them as Python warnings, where the importer calls the handler): with
    `_mujoco_warnings` around both, they land in one list."""
    handler = mujoco.get_mju_user_warning()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with folded_c_output("MuJoCo's compiler"):
            model = spec.compile()
    for w in caught:
        if handler is not None and not issubclass(w.category, Notice):
            handler(str(w.message))
        else:
            warnings.warn(w.message, w.category, stacklevel=2)
    return model


@contextlib.contextmanager
def _mujoco_warnings(mujoco, heard: list[str]):
    """Collect MuJoCo's warnings into `heard` instead of letting it print them and append them to
    MUJOCO_LOG.TXT in the working directory (MuJoCo's handler is process-wide: restored after)."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(heard.append)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _largest_rate(damping: np.ndarray, H: np.ndarray) -> float:
    """λ_max of H⁻¹ B, B = diag(damping): the largest generalised eigenvalue of (B, H)."""
    L = np.linalg.cholesky(H)
    Linv = np.linalg.inv(L)
    S = (Linv * damping) @ Linv.T
    return float(np.linalg.eigvalsh(0.5 * (S + S.T)).max())
