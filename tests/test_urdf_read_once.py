"""The URDF is read and parsed once (issue 19, item 6): `read_urdf` gives one document that the
Robot keeps and hands to the checks, the mesh lookup, the geometry, the MuJoCo plant and viz; and
what Pinocchio's model already says (joint types, limits, friction, inertias) is read there, with
the same answers as the file's."""

from __future__ import annotations

import builtins
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from npgmv_robotics.arm import robot as robot_module
from npgmv_robotics.arm.robot import KNOWN_MODELS, Robot
from npgmv_robotics.arm.urdf_checks import joint_kind, read_urdf

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def counted(monkeypatch):
    """Count the opens of each file and the calls of `read_urdf`; make the file-reading Pinocchio
    builders and ElementTree's file parser fail, so that nothing reads the URDF behind our back."""
    opens: dict[str, int] = {}
    reads: list[str] = []
    real_open, real_read = builtins.open, robot_module.read_urdf

    def counting_open(file, *args, **kwargs):
        if isinstance(file, (str, os.PathLike)):
            key = os.path.realpath(os.fspath(file))
            opens[key] = opens.get(key, 0) + 1
        return real_open(file, *args, **kwargs)

    def counting_read(path, *args, **kwargs):
        reads.append(os.path.realpath(path))
        return real_read(path, *args, **kwargs)

    def refuse(*args, **kwargs):
        raise AssertionError("the URDF was read from its file a second time")

    monkeypatch.setattr(builtins, "open", counting_open)
    monkeypatch.setattr(robot_module, "read_urdf", counting_read)
    monkeypatch.setattr(pin, "buildModelFromUrdf", refuse)
    monkeypatch.setattr(pin, "buildGeomFromUrdf", refuse)
    monkeypatch.setattr(ET, "parse", refuse)
    return opens, reads


def test_the_urdf_is_read_once_by_the_robot_its_geometry_the_mujoco_plant_and_viz(
    tmp_path, counted
):
    from npgmv_robotics.app import viz

    path = tmp_path / "two_link_planar.urdf"
    shutil.copy(REPO / "urdf" / "two_link_planar.urdf", path)
    opens, reads = counted
    opens.clear()  # the copy's own open
    robot = Robot.from_urdf(path)
    assert robot.visual_model is not None and robot.collision_model is not None
    robot.check_meshes()
    viz.uses_collision_meshes(robot)
    plant_arm = robot.with_model_error(mass_scale=1.1, payload_kg=0.2)
    mujoco = pytest.importorskip("mujoco")
    from npgmv_robotics.plants.mujoco import MuJoCoPlant

    with pytest.warns(UserWarning):  # the start-up check's notice
        plant = MuJoCoPlant(plant_arm)
    assert plant.mj_model.nbody >= 3 and mujoco is not None
    real = os.path.realpath(path)
    assert reads == [real]
    assert opens.get(real) == 1
    assert plant_arm.urdf is robot.urdf  # one document, shared by the plant's copy


def test_a_robot_built_from_a_model_reads_its_urdf_on_first_use_once(tmp_path):
    path = tmp_path / "arm.urdf"
    shutil.copy(REPO / "urdf" / "rrp_arm.urdf", path)
    robot = Robot(pin.buildModelFromUrdf(str(path)), urdf_path=str(path))
    first = robot.urdf
    assert first is not None and first.path == str(path)
    assert robot.urdf is first
    assert Robot(robot.model).urdf is None


@pytest.mark.parametrize("name", KNOWN_MODELS)
def test_the_model_built_from_the_text_is_the_model_built_from_the_file(name):
    """Pinocchio's model from the document's text equals the one from the file, and its joint
    types agree with the URDF's type attribute (which the checks no longer read)."""
    urdf_path = Robot.from_example_robot_data(name).urdf_path
    document = read_urdf(urdf_path)
    from_text = pin.buildModelFromXML(document.text)
    from_file = pin.buildModelFromUrdf(urdf_path)
    assert list(from_text.names) == list(from_file.names)
    for attribute in (
        "lowerPositionLimit",
        "upperPositionLimit",
        "effortLimit",
        "velocityLimit",
        "damping",
        "friction",
    ):
        np.testing.assert_array_equal(
            getattr(from_text, attribute), getattr(from_file, attribute), err_msg=attribute
        )
    for a, b in zip(from_text.inertias, from_file.inertias):
        np.testing.assert_array_equal(a.toDynamicParameters(), b.toDynamicParameters())
    for j in range(1, from_text.njoints):
        declared = document.joints[from_text.names[j]].get("type")
        assert joint_kind(from_text.joints[j]) == declared, (name, from_text.names[j])
