"""meshcat views of a run, checked in a real browser: the HTML animation is rendered by headless
Chromium (Debian package ``chromium``, installed by .ci/run) and the screenshots are compared.

- the arm is drawn: a clear share of the pixels differ from the same page with the scene's content
  (/meshcat: arm, ghost, paths) deleted;
- the animation moves it: the page seeked to two times of the animation gives two different
  pictures, and each is the picture of the still written for the sample at that time (so the
  animation's tracks carry the run's poses, not only some motion);
- the UR5, whose visual meshes draw only in part, is drawn from its collision meshes;
- the reference ghost is drawn in its own colour (translucent green), distinct from the arm's,
  and from the arm's geometry: the page with the ghost is at most 1.5x the page of the arm alone;
- the camera sees the whole arm from above: its setting in the page puts it above the base and
  above every joint of the run, with every joint in its field of view; in the screenshot, the
  arm's pixels lie inside the frame, and a floor facing up at the height of the highest joint
  shows (the camera is above it) while one facing down does not.

The browser tests skip only when /usr/bin/chromium is absent.
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

from npgmv_robotics.app import viz
from npgmv_robotics.arm.robot import Robot
from npgmv_robotics.loop.simulate import SimulationResult
from npgmv_robotics.scenario.schema import PROJECT_ROOT, load_config
from npgmv_robotics.scenario.setup import Setup

CHROMIUM = "/usr/bin/chromium"
needs_chromium = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason=f"headless Chromium not installed ({CHROMIUM} absent; `apt-get install chromium`, "
    "as .ci/run does)",
)

WINDOW = (800, 600)
DIFFERS = 24  # a pixel differs when a channel changes by more than this (of 255)
EMPTY_SCENE = "viewer.delete_path(['meshcat']);"


def seek(t: float) -> str:
    return f"viewer.animator.pause(); viewer.animator.seek({t!r});"


def screenshot(html: Path, png: Path, script: str | None = None) -> np.ndarray:
    """Render `html` in headless Chromium (after running `script` in the page, once meshcat's own
    scripts have run) and return the screenshot as an (H, W, 3) int array."""
    page = html
    if script is not None:
        text = html.read_text(encoding="utf-8")
        end = text.rfind("</body>")
        page = png.with_suffix(".html")
        page.write_text(text[:end] + f"<script>{script}</script>" + text[end:], encoding="utf-8")
    with tempfile.TemporaryDirectory() as profile:
        run = subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={profile}",
                "--virtual-time-budget=5000",
                f"--window-size={WINDOW[0]},{WINDOW[1]}",
                f"--screenshot={png}",
                page.resolve().as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert run.returncode == 0 and png.exists(), f"chromium failed: {run.stderr[-2000:]}"
    from PIL import Image

    with Image.open(png) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=int)
    assert pixels.shape == (WINDOW[1], WINDOW[0], 3)
    return pixels


def differing(a: np.ndarray, b: np.ndarray) -> float:
    """Share of the pixels that differ between two screenshots."""
    return float((np.abs(a - b).max(axis=2) > DIFFERS).mean())


def meshcat_servers() -> set[int]:
    """Process ids of the meshcat-server subprocesses of this process."""
    pids = set()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and b"meshcat.servers.zmqserver" in cmd:
            pids.add(int(entry))
    return pids


@pytest.fixture(scope="module")
def two_link():
    """The paper's arm under NPGMV, out to the end of the first move and back (no settling)."""
    setup = Setup.from_config(load_config("paper-two-link", ["trajectory.settle_s=0"]))
    return setup.robot, setup.run()


def still_result(robot: Robot, n: int = 5, ref_offset=()) -> SimulationResult:
    """A run that holds the robot's reference pose (for drawing tests that need no simulation);
    its reference is `ref_offset` (rad, on the first joints) away, so that the ghost stands apart
    from the arm."""
    theta = np.tile(robot.coordinates(robot.reference_pose()), (n, 1))
    zeros = np.zeros((n, robot.nv))
    theta_ref = theta.copy()
    offset = np.asarray(ref_offset, float)[: robot.nv]
    theta_ref[:, : len(offset)] += offset
    return SimulationResult(
        "still", 0.1, np.arange(n) * 0.1, theta, zeros, theta_ref, zeros, zeros, np.zeros(n), 0.0
    )


#: Reference minus arm (rad, first joints) in the picture tests: the UR5's ghost lifts its upper
#: arm, so the run is not flat and its top is high (the camera used to frame such a UR5 from
#: below its highest joint).
GHOST_OFFSET = (0.0, -0.8, 0.0)
GREEN = 30  # a pixel is green when its green channel exceeds red and blue by this (of 255)


def load_arm(name: str) -> Robot:
    if name == "two_link":
        return Robot.load(str(PROJECT_ROOT / "urdf" / "two_link_planar.urdf"))
    return Robot.load(name)


@pytest.fixture(scope="module")
def arm_pages(tmp_path_factory):
    """pages(name) -> (robot, result, page with the ghost, page of the arm alone): stills of the
    arm's reference pose, the ghost GHOST_OFFSET away; built once per arm."""
    cache = {}
    folder = tmp_path_factory.mktemp("pages")

    def pages(name: str):
        if name not in cache:
            robot = load_arm(name)
            result = still_result(robot, ref_offset=GHOST_OFFSET)
            cache[name] = (
                robot,
                result,
                viz.pose_html(robot, result, folder / f"{name}.html"),
                viz.pose_html(robot, result, folder / f"{name}_alone.html", ghost=False),
            )
        return cache[name]

    return pages


def page_commands(html: Path) -> list[dict]:
    """The drawing commands of a page written by viz (its npgmv_commands list), decoded."""
    text = html.read_text(encoding="utf-8")
    listing = text.split("var npgmv_commands = [", 1)[1].split("];", 1)[0]
    return [
        umsgpack.unpackb(base64.b64decode(b)) for b in re.findall(r'"([A-Za-z0-9+/=]+)"', listing)
    ]


def page_camera(html: Path) -> tuple[np.ndarray, np.ndarray]:
    """(target, camera position), world frame, base at the origin, from the page's settings:
    the scene's translation (the camera looks at the origin, so the target is minus it) and the
    camera node's position (y-up, relative to the target)."""
    cmds = page_commands(html)
    shift = next(c for c in cmds if c["type"] == "set_transform" and c["path"] == "/meshcat")
    cam = next(
        c
        for c in cmds
        if c["type"] == "set_property"
        and c["property"] == "position"
        and c["path"] == "/Cameras/default/rotated/<object>"
    )
    target = -np.asarray(shift["matrix"], float)[12:15]  # column-major 4x4
    x, y_up, z = cam["value"]
    return target, target + np.array([x, -z, y_up])


def joint_origins(robot: Robot, result: SimulationResult) -> np.ndarray:
    """Every joint origin (world frame) of the arm and of the reference over the run."""
    model, data = robot.model, robot.model.createData()
    points = []
    for rows in (result.q, result.q_ref):
        for theta in rows:
            pin.forwardKinematics(model, data, robot.configuration(theta))
            points.extend(np.array(M.translation) for M in data.oMi)
    return np.array(points)


def drawn(picture: np.ndarray, empty: np.ndarray) -> np.ndarray:
    """Mask of the pixels where `picture` differs from the empty scene."""
    return np.abs(picture - empty).max(axis=2) > DIFFERS


def greenness(pixels: np.ndarray) -> np.ndarray:
    """How much green exceeds red and blue, per pixel."""
    return pixels[..., 1] - np.maximum(pixels[..., 0], pixels[..., 2])


def floors_script(height: float, size: float) -> str:
    """Delete the arm, ghost, paths and axes; add, at `height` above the base, a red floor that
    faces up and a blue one that faces down (three.js draws the front face only): the red one
    shows when the camera is above that height, the blue one when it is below."""

    def plane(name: str, colour: int, flip: bool) -> str:
        s = -1 if flip else 1
        obj = {
            "metadata": {"version": 4.5, "type": "Object"},
            "geometries": [
                {"uuid": f"{name}-g", "type": "PlaneGeometry", "width": size, "height": size}
            ],
            "materials": [
                {"uuid": f"{name}-m", "type": "MeshBasicMaterial", "color": colour, "side": 0}
            ],
            "object": {
                "uuid": f"{name}-o",
                "type": "Mesh",
                "geometry": f"{name}-g",
                "material": f"{name}-m",
                "matrix": [1, 0, 0, 0, 0, s, 0, 0, 0, 0, s, 0, 0, 0, height, 1],
            },
        }
        return json.dumps({"type": "set_object", "path": f"/meshcat/{name}", "object": obj})

    return (
        "viewer.delete_path(['meshcat', 'robot']);"
        "viewer.delete_path(['meshcat', 'reference']);"
        "viewer.delete_path(['meshcat', 'paths']); viewer.delete_path(['Axes']);"
        f"viewer.handle_command({plane('floor_up', 0xFF0000, False)});"
        f"viewer.handle_command({plane('floor_down', 0x0000FF, True)});"
    )


# ----------------------------------------------------------------------------- without a browser


def test_end_effector_frames():
    two = Robot.load(str(PROJECT_ROOT / "urdf" / "two_link_planar.urdf"))
    assert two.model.frames[viz.end_effector_frame(two.model)].name == "tip"
    ur5 = Robot.load("ur5").model
    assert ur5.frames[viz.end_effector_frame(ur5)].name == "tool0"
    panda = Robot.load("panda").model
    assert panda.frames[viz.end_effector_frame(panda)].name == "panda_hand_tcp"


@pytest.mark.slow  # each arm's meshes parsed
@pytest.mark.parametrize("name", ["ur5", "ur10", "ur3", "panda"])
def test_fallback_table_agrees_with_the_detection_rule(name):
    robot = Robot.load(name)
    broken = [
        g.meshPath
        for g in robot.visual_model.geometryObjects
        if g.meshPath.lower().endswith(".dae") and viz.dae_draws_in_part(g.meshPath)
    ]
    assert bool(broken) == viz.COLLISION_FALLBACK[name]
    assert viz.uses_collision_meshes(robot) == viz.COLLISION_FALLBACK[name]
    assert (
        viz.uses_collision_meshes(robot, use_collision=not viz.COLLISION_FALLBACK[name])
        != viz.COLLISION_FALLBACK[name]
    )


@pytest.mark.slow  # a meshcat server
def test_html_is_self_contained_and_leaves_no_server(two_link, tmp_path):
    robot, result = two_link
    before = meshcat_servers()
    out = viz.write_html(robot, result, tmp_path / "anim.html", fps=10)
    assert out == tmp_path / "anim.html"
    assert meshcat_servers() == before
    html = out.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html and "npgmv_commands" in html
    assert "fetch(" not in html.split("npgmv_commands", 1)[1]  # replayed in order, no fetches
    assert "http://" not in html.split("npgmv_commands", 1)[1]


@pytest.mark.slow  # a meshcat server
def test_live_viewer_returns_at_once_and_cleans_up(two_link, capsys):
    robot, result = two_link
    before = meshcat_servers()
    try:
        url = viz.play_meshcat(robot, result, realtime=False)
        assert url.startswith("http://127.0.0.1:") and url.endswith("/static/")
        assert len(meshcat_servers() - before) == 1
        assert viz.wait_meshcat(timeout=30)
    finally:
        viz.close_meshcat()
    assert meshcat_servers() == before
    assert capsys.readouterr().out == ""  # meshcat's "You can open the visualizer" is kept off


def test_bad_results_are_refused(two_link, tmp_path):
    robot, result = two_link
    short = SimulationResult(
        result.controller,
        result.ts,
        result.t[:-1],
        result.q,
        result.v,
        result.q_ref,
        result.tau,
        result.tau_cmd,
        result.step_time_s,
        0.0,
    )
    with pytest.raises(ValueError, match="rows"):
        viz.write_html(robot, short, tmp_path / "x.html")
    with pytest.raises(ValueError, match="fps"):
        viz.write_html(robot, result, tmp_path / "x.html", fps=0)


# ----------------------------------------------------------------------------- in the browser


@pytest.mark.slow  # a headless browser
@needs_chromium
def test_two_link_animation_draws_the_arm_and_moves_it(two_link, tmp_path):
    robot, result = two_link
    fps = 30
    html = viz.write_html(robot, result, tmp_path / "anim.html", fps=fps)
    # 1.0 s: the arm is on its way out; 0.0 s: at the start. Both are frame times (k / fps).
    t_mid = 1.0
    i_mid = int(np.searchsorted(result.t, t_mid + 1e-12, side="right") - 1)
    still = viz.pose_html(robot, result, tmp_path / "still.html", index=i_mid)

    empty = screenshot(html, tmp_path / "empty.png", EMPTY_SCENE)
    start = screenshot(html, tmp_path / "start.png", seek(0.0))
    mid = screenshot(html, tmp_path / "mid.png", seek(t_mid))
    mid_still = screenshot(still, tmp_path / "mid_still.png")

    # (a) the arm (with its ghost and paths) is drawn: ~1 % of the window for this thin arm
    assert differing(start, empty) > 0.005, differing(start, empty)
    assert differing(mid, empty) > 0.005, differing(mid, empty)
    # (b) the pose changes between two times of the animation...
    assert differing(start, mid) > 0.004, differing(start, mid)
    # ... to the run's pose at that time: the still of that sample looks the same
    assert differing(mid, mid_still) < 0.1 * differing(start, mid), differing(mid, mid_still)


@pytest.mark.slow  # pages with the arms' meshes
@pytest.mark.parametrize("name", ["two_link", "ur5", "panda"])
def test_page_inlines_each_mesh_once_and_frames_the_arm_from_above(arm_pages, name):
    robot, result, page, alone = arm_pages(name)
    # the ghost reuses the arm's geometry: its page is at most 1.5x the arm alone's
    size, size_alone = page.stat().st_size, alone.stat().st_size
    assert size <= 1.5 * size_alone, (size, size_alone)
    # ... and the ghost's objects carry no mesh: a few hundred bytes each (its material and an
    # empty geometry), while the arm's carry the meshes
    cmds = page_commands(page)

    def objects(root: str) -> list[int]:
        return [
            len(umsgpack.packb(c["object"]))
            for c in cmds
            if c["type"] == "set_object" and c["path"].startswith(root)
        ]

    arm_objects, ghost_objects = objects("/meshcat/robot/"), objects("/meshcat/reference/")
    assert len(ghost_objects) == len(arm_objects) > 0
    if name != "two_link":  # (the paper's arm is drawn from primitives: nothing to share)
        assert max(ghost_objects) < 2000, ghost_objects
        assert sum(ghost_objects) < 0.05 * sum(arm_objects)
    # the camera (as the page sets it) looks down at the whole run from above and in front
    target, camera = page_camera(page)
    joints = joint_origins(robot, result)
    assert camera[2] > 0.0, camera  # above the base...
    assert camera[2] > joints[:, 2].max(), (camera, joints[:, 2].max())  # ... and every joint
    look = target - camera
    elevation = math.degrees(math.atan2(-look[2], math.hypot(look[0], look[1])))
    assert elevation >= 25.0, elevation
    # from the front: the side of the base the run lies on (the base's +x when it lies over it)
    reach = target[:2] if np.linalg.norm(target[:2]) > 0.05 else np.array([1.0, 0.0])
    assert np.dot(camera[:2] - target[:2], reach) > 0.0, (camera, target)
    forward = look / np.linalg.norm(look)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = joints - camera
    depth = rel @ forward
    tan_v = math.tan(math.radians(75.0 / 2))  # meshcat's camera, in a 4:3 window
    assert np.all(depth > 0)
    assert np.all(np.abs(rel @ up) / depth < tan_v)
    assert np.all(np.abs(rel @ right) / depth < tan_v * WINDOW[0] / WINDOW[1])


@pytest.mark.slow  # a headless browser
@needs_chromium
def test_ur5_ghost_colour_and_camera_in_the_browser(arm_pages, tmp_path):
    robot, result, page, _ = arm_pages("ur5")
    assert viz.uses_collision_meshes(robot)
    empty = screenshot(page, tmp_path / "empty.png", EMPTY_SCENE)
    both = screenshot(page, tmp_path / "both.png")
    arm = screenshot(
        page,
        tmp_path / "arm.png",
        "viewer.delete_path(['meshcat', 'reference']);viewer.delete_path(['meshcat', 'paths']);",
    )
    ghost = screenshot(
        page,
        tmp_path / "ghost.png",
        "viewer.delete_path(['meshcat', 'robot']);viewer.delete_path(['meshcat', 'paths']);",
    )
    # the UR5 is drawn whole from its collision meshes, and so is its ghost (the same geometry)
    arm_px, ghost_px = drawn(arm, empty), drawn(ghost, empty)
    assert arm_px.mean() > 0.03, arm_px.mean()
    assert ghost_px.mean() > 0.03, ghost_px.mean()
    # the ghost is green, the arm is not: their colours are told apart
    assert np.median(greenness(ghost[ghost_px])) > GREEN, np.median(greenness(ghost[ghost_px]))
    assert np.median(greenness(arm[arm_px])) < GREEN / 3, np.median(greenness(arm[arm_px]))
    mean_arm, mean_ghost = arm[arm_px].mean(axis=0), ghost[ghost_px].mean(axis=0)
    assert np.abs(mean_arm - mean_ghost).max() > 40, (mean_arm, mean_ghost)
    # ... and with both drawn, the ghost's green shows where it leaves the arm
    green_both = (greenness(both) > GREEN) & drawn(both, empty)
    assert green_both.mean() > 0.01, green_both.mean()
    # the whole arm is inside the frame, and fills a fair part of it
    rows, cols = np.nonzero(arm_px | ghost_px)
    h, w = arm_px.shape
    assert rows.min() > 2 and rows.max() < h - 3 and cols.min() > 2 and cols.max() < w - 3, (
        rows.min(),
        rows.max(),
        cols.min(),
        cols.max(),
    )
    assert max((rows.max() - rows.min()) / h, (cols.max() - cols.min()) / w) > 0.4
    # the camera is above the highest joint: a floor there facing up shows, one facing down not
    top = joint_origins(robot, result)[:, 2].max()
    floors = screenshot(page, tmp_path / "floors.png", floors_script(top, 6.0))
    red = (floors[..., 0] > 200) & (floors[..., 1] < 60) & (floors[..., 2] < 60)
    blue = (floors[..., 2] > 200) & (floors[..., 0] < 60) & (floors[..., 1] < 60)
    assert red.mean() > 0.1 and blue.mean() == 0.0, (red.mean(), blue.mean())
