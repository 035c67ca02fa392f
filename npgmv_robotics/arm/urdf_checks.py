"""A URDF as written, read and checked before the arm is built: the joints that are locked by
default (grippers and mimic joints), and the refusals of what the controller cannot control (a
floating, planar or branched joint tree; position limits with lower > upper; masses and inertias
that are not physical). Each refusal is one `ConfigError` naming the joint or link and the key
that fixes it."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from npgmv_robotics.errors import ConfigError, one_line

__all__ = [
    "default_locked_joints",
    "read_urdf",
    "mimics",
    "check_structure",
    "check_limits",
    "check_inertias",
    "check_bodies",
    "GRIPPER_WORDS",
    "TINY_PRISMATIC_RANGE_M",
]

# The default-locking rule (see `default_locked_joints`).
GRIPPER_WORDS: tuple[str, ...] = ("finger", "gripper", "knuckle")
TINY_PRISMATIC_RANGE_M = 0.1
# Relative tolerance of the triangle inequality on principal moments (x the trace).
_TRIANGLE_RTOL = 1e-9


def read_urdf(path: str, key: str) -> ET.Element:
    """The URDF's XML root, checked here first: the message is clearer than urdfdom's (which
    would also print to stderr)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(key, f"{path!r} is not valid XML ({one_line(exc)})") from None
    except OSError as exc:
        raise ConfigError(key, f"cannot read {path!r} ({one_line(exc)})") from None
    if root.tag != "robot":
        raise ConfigError(
            key, f"{path!r} is not a URDF (root element <{root.tag}>, expected <robot>)"
        )
    return root


def _urdf_joints(root: ET.Element | None) -> dict[str, ET.Element]:
    """The URDF's <joint> elements by name (children of <robot> only: a <transmission>'s <joint>
    is a reference, not a joint)."""
    if root is None:
        return {}
    return {j.get("name", ""): j for j in root.findall("joint")}


def mimics(root: ET.Element | None) -> dict[str, str]:
    """Mimic joint -> the joint it follows, for the URDF's non-fixed joints with <mimic>."""
    out = {}
    for name, joint in _urdf_joints(root).items():
        mimic = joint.find("mimic")
        if mimic is not None and joint.get("type") != "fixed":
            out[name] = mimic.get("joint", "")
    return out


def _descendants(model: pin.Model) -> list[list[int]]:
    """For each joint id, the ids of the joints that move with it (its subtree, itself excluded)."""
    out: list[list[int]] = [[] for _ in range(model.njoints)]
    for k in range(1, model.njoints):
        j = model.parents[k]
        while j > 0:
            out[j].append(k)
            j = model.parents[j]
    return out


def default_locked_joints(model: pin.Model, root: ET.Element | None) -> list[str]:
    """The joints locked when robot.locked_joints is not given: the gripper and mimic joints.

    The rule, for the joints of the model as Pinocchio parsed the URDF (`root`, its XML):

    - every mimic joint (a non-fixed joint with ``<mimic>``): it is never driven independently;
    - gripper joints: prismatic joints of range below `TINY_PRISMATIC_RANGE_M` (0.1 m), joints
      whose name contains "finger", "gripper" or "knuckle" (any case), and a joint that mimic
      joints follow when its followers sit beside it (not all in its own subtree) and nothing
      after it stays free: the two sides of a gripper;
    - but never a joint that has joints after it (descendants) which this rule leaves free: a
      joint of the main chain stays, whatever its name.

    Returns the names in model order. It gives `DEFAULT_LOCKED_JOINTS` for the example-robot-data
    models, and nothing for the other `KNOWN_MODELS`.
    """
    names = list(model.names)
    joints = _urdf_joints(root)
    mimic = {n: leader for n, leader in mimics(root).items() if model.existJointName(n)}
    mimic_ids = {model.getJointId(n) for n in mimic}
    below = _descendants(model)

    def gripper(j: int) -> bool:
        name = names[j]
        if any(word in name.lower() for word in GRIPPER_WORDS):
            return True
        element = joints.get(name)
        if element is not None and element.get("type") == "prismatic":
            joint = model.joints[j]
            lo = model.lowerPositionLimit[joint.idx_q]
            hi = model.upperPositionLimit[joint.idx_q]
            return bool(0 < hi - lo < TINY_PRISMATIC_RANGE_M)
        return False

    locked = {j for j in range(1, model.njoints) if gripper(j)} | mimic_ids
    leaders: dict[int, list[int]] = {}
    for follower, leader in mimic.items():
        if model.existJointName(leader):
            leaders.setdefault(model.getJointId(leader), []).append(model.getJointId(follower))
    for j, followers in leaders.items():
        beside = any(f not in below[j] for f in followers)
        if beside and all(d in locked for d in below[j]):
            locked.add(j)
    changed = True
    while changed:  # a joint with free joints after it is part of the main chain: keep it free
        changed = False
        for j in sorted(locked - mimic_ids):
            if any(d not in locked for d in below[j]):
                locked.discard(j)
                changed = True
    return [names[j] for j in sorted(locked)]


def _joint_kind(model: pin.Model, j: int, joints: dict[str, ET.Element]) -> str:
    element = joints.get(model.names[j])
    kind = element.get("type") if element is not None else None
    if kind:
        return kind
    short = model.joints[j].shortname()
    return {
        "JointModelFreeFlyer": "floating",
        "JointModelPlanar": "planar",
        "JointModelSpherical": "spherical",
    }.get(short, short)


def _child_links(root: ET.Element | None) -> dict[str, str]:
    """Joint name -> its child link, from the URDF."""
    out = {}
    for name, joint in _urdf_joints(root).items():
        child = joint.find("child")
        if child is not None:
            out[name] = child.get("link", "")
    return out


def check_structure(
    model: pin.Model, root: ET.Element | None, key: str, locked: Sequence[str], name: str
) -> None:
    """Refuse what the controller cannot control: no joint at all, a joint of more than one
    degree of freedom (floating, planar), or a branched tree of actuated joints."""
    joints = _urdf_joints(root)
    if model.nv == 0:
        raise ConfigError(
            key,
            f"{name} has no joint to control (every joint is fixed"
            + (" or locked by robot.locked_joints)" if locked else ")"),
        )
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nv != 1:
            kind = _joint_kind(model, j, joints)
            raise ConfigError(
                key,
                f"joint {model.names[j]!r} is {kind} ({joint.nv} degrees of "
                "freedom); the controller drives a fixed-base serial chain of "
                "1-DOF joints (revolute, prismatic, continuous): lock it with "
                f"robot.locked_joints = {json.dumps(list(locked) + [model.names[j]])}",
            )
    below = _descendants(model)
    for j in range(1, model.njoints):
        if model.parents[j] == j - 1:
            continue
        parent = model.parents[j]
        children = [k for k in range(1, model.njoints) if model.parents[k] == parent]
        branches = [[model.names[c]] + [model.names[d] for d in below[c]] for c in children]
        keep = max(range(len(branches)), key=lambda i: len(branches[i]))
        others = [n for i, b in enumerate(branches) if i != keep for n in b]
        where = "the base" if parent == 0 else f"joint {model.names[parent]!r}"
        listing = " and ".join("[" + ", ".join(b) + "]" for b in branches)
        raise ConfigError(
            key,
            f"branched tree: after {where} the joints split into {listing}; "
            "the controller drives one serial chain: choose it with "
            f"robot.locked_joints (e.g. robot.locked_joints = "
            f"{json.dumps(list(locked) + others)} keeps {branches[keep][0]!r})",
        )


def check_limits(model: pin.Model, key: str, skip: Sequence[str] = ()) -> None:
    """Refuse position limits with lower > upper (lower == upper means "no limits"), on the
    single-coordinate joints not in `skip` (the locked ones)."""
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or model.names[j] in skip:
            continue
        lo = model.lowerPositionLimit[joint.idx_q]
        hi = model.upperPositionLimit[joint.idx_q]
        if lo > hi:
            raise ConfigError(
                key,
                f"joint {model.names[j]!r}: position limits lower = {lo:g} > "
                f"upper = {hi:g}; fix its <limit> in the URDF (lower = upper means "
                "no limits)",
            )


def _floats(element: ET.Element | None, names: Sequence[str], link: str, key: str) -> list[float]:
    values = []
    for n in names:
        text = "0" if element is None else element.get(n, "0")
        try:
            values.append(float(text))
        except ValueError:
            raise ConfigError(
                key, f"link {link!r}: <inertial> {n}={text!r} is not a number"
            ) from None
    return values


def _inertia_problems(
    root: ET.Element | None, locked: Sequence[str], key: str = "robot.urdf"
) -> list[str]:
    """Per URDF link with an <inertial>: what is not physical, one message per link.

    A link that moves (some joint between it and the root is neither fixed nor locked) must have
    mass > 0; every mass must be >= 0; every inertia tensor positive definite and its principal
    moments A <= B <= C must satisfy A + B >= C (to 1e-9 x the trace). A zero tensor is accepted
    on a link attached by a fixed (or locked) joint, or at the root: a point mass, or a massless
    frame such as tool0 (mass 0 and tensor 0), which Pinocchio merges into the link it is fixed to.
    """
    if root is None:
        return []
    locked_set = set(locked)
    parent_of: dict[str, tuple[str, str, str]] = {}  # child link -> (joint, type, parent link)
    for jname, joint in _urdf_joints(root).items():
        child, parent = joint.find("child"), joint.find("parent")
        if child is not None and parent is not None:
            parent_of[child.get("link", "")] = (
                jname,
                joint.get("type", ""),
                parent.get("link", ""),
            )

    def moves(link: str) -> bool:
        seen = set()
        while link in parent_of and link not in seen:
            seen.add(link)
            jname, kind, link = parent_of[link]
            if kind != "fixed" and jname not in locked_set:
                return True
        return False

    problems = []
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        name = link.get("name", "")
        (mass,) = _floats(inertial.find("mass"), ["value"], name, key)
        ixx, ixy, ixz, iyy, iyz, izz = _floats(
            inertial.find("inertia"), ["ixx", "ixy", "ixz", "iyy", "iyz", "izz"], name, key
        )
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        if not (np.isfinite(mass) and np.all(np.isfinite(tensor))):
            problems.append(f"link {name!r}: mass or inertia is not finite")
            continue
        via = parent_of.get(name)  # (joint, type, parent link) attaching this link
        rigid = via is None or via[1] == "fixed" or via[0] in locked_set
        zero = not np.any(tensor)
        if mass < 0:
            problems.append(f"link {name!r}: negative mass ({mass:g} kg)")
        elif mass == 0 and moves(name) and not (zero and rigid):
            problems.append(f"link {name!r}: mass 0 on a link that moves (it must be > 0)")
        elif zero:
            if not rigid:
                problems.append(
                    f"link {name!r}: inertia is zero on a link that moves with its "
                    "own joint (it must be positive definite)"
                )
        else:
            moments = np.linalg.eigvalsh(tensor)
            a, b, c = moments
            if a <= 0:
                problems.append(
                    f"link {name!r}: inertia is not positive definite (principal "
                    f"moments {a:.6g}, {b:.6g}, {c:.6g})"
                )
            elif a + b < c - _TRIANGLE_RTOL * (a + b + c):
                problems.append(
                    f"link {name!r}: inertia violates A + B >= C ({a:.6g} + {b:.6g} < {c:.6g})"
                )
    return problems


def check_inertias(
    root: ET.Element | None, locked: Sequence[str], key: str, check_inertia: str
) -> list[str]:
    """Refuse (check_inertia = "error") what `_inertia_problems` finds, or return it as notices
    to issue ("warn")."""
    problems = _inertia_problems(root, locked, key)
    if problems and check_inertia == "error":
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ConfigError(
            key, f'{problems[0]}{more}; fix the URDF or set robot.check_inertia = "warn"'
        )
    return [
        f'warning: {key}: {problem} (loaded anyway: robot.check_inertia = "warn")'
        for problem in problems
    ]


def check_bodies(model: pin.Model, root: ET.Element | None, key: str) -> None:
    """Every joint must move a body with mass > 0 and a positive-definite rotational inertia
    (model.inertias, after Pinocchio merged the fixed and locked links): then H(q) is positive
    definite at every q. Refused whatever robot.check_inertia says."""
    children = _child_links(root)
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        name = model.names[j]
        child = children.get(name, name)
        body = f"the body it moves (link {child!r} and the links fixed to it)"
        mass, rot = float(inertia.mass), np.asarray(inertia.inertia, float)
        if not (np.isfinite(mass) and np.all(np.isfinite(rot))):
            raise ConfigError(
                key,
                f"joint {name!r}: {body} has a mass or inertia that is not finite; fix the URDF",
            )
        if mass <= 0:
            raise ConfigError(
                key,
                f"joint {name!r}: {body} has mass {mass:g} kg, so H(q) is "
                f"singular; give link {child!r} a mass > 0 in the URDF or lock the "
                "joint with robot.locked_joints",
            )
        moments = np.linalg.eigvalsh(0.5 * (rot + rot.T))
        if moments[0] <= 0:
            raise ConfigError(
                key,
                f"joint {name!r}: {body} has a rotational inertia that is not "
                f"positive definite (principal moments "
                f"{', '.join(f'{m:.6g}' for m in moments)}), so H(q) can be "
                f"singular; fix the <inertial> of link {child!r} in the URDF",
            )
