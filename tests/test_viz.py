"""meshcat views of a run, checked in a real browser: the HTML animation is rendered by headless
Chromium (Debian package ``chromium``, installed by .ci/run) and the screenshots are compared.

- the arm is drawn: a clear share of the pixels differ from the same page with the scene's content
  (/meshcat: arm, ghost, paths) deleted;
- the animation moves it: the page seeked to two times of the animation gives two different
  pictures, and each is the picture of the still written for the sample at that time (so the
  animation's tracks carry the run's poses, not only some motion);
- the UR5, whose visual meshes draw only in part, is drawn from its collision meshes.

The browser tests skip only when /usr/bin/chromium is absent.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from npgmv_robotics.app import viz
from npgmv_robotics.app.config import PROJECT_ROOT, load_config
from npgmv_robotics.arm.robot import Robot
from npgmv_robotics.app.scenario import Setup
from npgmv_robotics.loop.simulate import SimulationResult

CHROMIUM = "/usr/bin/chromium"
needs_chromium = pytest.mark.skipif(
    not os.path.exists(CHROMIUM),
    reason=f"headless Chromium not installed ({CHROMIUM} absent; `apt-get install chromium`, "
           "as .ci/run does)")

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
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
             "--virtual-time-budget=5000",
             f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--screenshot={png}",
             page.resolve().as_uri()],
            capture_output=True, text=True, timeout=120)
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


def still_result(robot: Robot, n: int = 5) -> SimulationResult:
    """A run that holds the robot's reference pose (for drawing tests that need no simulation)."""
    theta = np.tile(robot.coordinates(robot.reference_pose()), (n, 1))
    zeros = np.zeros((n, robot.nv))
    return SimulationResult("still", 0.1, np.arange(n) * 0.1, theta, zeros, theta.copy(), zeros,
                            zeros, np.zeros(n), 0.0)


# ----------------------------------------------------------------------------- without a browser


def test_end_effector_frames():
    two = Robot.load(str(PROJECT_ROOT / "urdf" / "two_link_planar.urdf"))
    assert two.model.frames[viz.end_effector_frame(two.model)].name == "tip"
    ur5 = Robot.load("ur5").model
    assert ur5.frames[viz.end_effector_frame(ur5)].name == "tool0"
    panda = Robot.load("panda").model
    assert panda.frames[viz.end_effector_frame(panda)].name == "panda_hand_tcp"


@pytest.mark.parametrize("name", ["ur5", "ur10", "ur3", "panda"])
def test_fallback_table_agrees_with_the_detection_rule(name):
    robot = Robot.load(name)
    broken = [g.meshPath for g in robot.visual_model.geometryObjects
              if g.meshPath.lower().endswith(".dae") and viz.dae_draws_in_part(g.meshPath)]
    assert bool(broken) == viz.COLLISION_FALLBACK[name]
    assert viz.uses_collision_meshes(robot) == viz.COLLISION_FALLBACK[name]
    assert viz.uses_collision_meshes(robot, use_collision=not viz.COLLISION_FALLBACK[name]) \
        != viz.COLLISION_FALLBACK[name]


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
    short = SimulationResult(result.controller, result.ts, result.t[:-1], result.q, result.v,
                             result.q_ref, result.tau, result.tau_cmd, result.step_time_s, 0.0)
    with pytest.raises(ValueError, match="rows"):
        viz.write_html(robot, short, tmp_path / "x.html")
    with pytest.raises(ValueError, match="fps"):
        viz.write_html(robot, result, tmp_path / "x.html", fps=0)


# ----------------------------------------------------------------------------- in the browser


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


@needs_chromium
def test_ur5_is_drawn_whole_from_its_collision_meshes(tmp_path):
    robot = Robot.load("ur5")
    assert viz.uses_collision_meshes(robot)
    html = viz.pose_html(robot, still_result(robot), tmp_path / "ur5.html")
    empty = screenshot(html, tmp_path / "ur5_empty.png", EMPTY_SCENE)
    arm_only = screenshot(html, tmp_path / "ur5.png",
                          "viewer.delete_path(['meshcat', 'reference']);")
    assert differing(arm_only, empty) > 0.03, differing(arm_only, empty)
