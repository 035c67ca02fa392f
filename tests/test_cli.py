"""The npgmv-robotics command: JSON records, plots, and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from npgmv_robotics.app.cli import main

KEYS = {
    "controller",
    "horizon",
    "rms_error_rad",
    "max_error_rad",
    "peak_torque_Nm",
    "saturated_fraction",
    "step_time_us_median",
    "step_time_us_p99",
    "sim_wall_s",
}


def test_run_json_has_the_documented_record(capsys):
    assert main(["run", "paper-two-link", "--set", "controller.horizon=2", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert KEYS <= record.keys()
    assert record["controller"] == "npgmv" and record["horizon"] == 2
    assert len(record["rms_error_rad"]) == 2 and record["max_error_rad"] < 0.05


def test_compare_json_and_plot(capsys, tmp_path):
    png = tmp_path / "fig.png"
    assert (
        main(["compare", "paper-two-link", "--horizons", "0", "3", "--json", "--plot", str(png)])
        == 0
    )
    records = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in records] == ["pd", "npgmv", "npgmv"]
    assert [r["horizon"] for r in records] == [None, 0, 3]
    assert records[2]["rms_error_rad"][0] < records[0]["rms_error_rad"][0]
    assert png.stat().st_size > 20_000


@pytest.mark.slow  # a subprocess per case
@pytest.mark.parametrize(
    "args, key",
    [
        (["run", "paper-two-link", "--set", "controller.horizn=3"], "controller.horizn"),
        (["run", "paper-two-link", "--set", "controller.ts=0"], "controller.ts"),
        (["run", "paper-two-link", "--set", "controller.rho=nan"], "controller.rho"),
        (["run", "paper-two-link", "--set", "controller.kp=[1.0, 2.0, 3.0]"], "controller.kp"),
        (["run", "no/such/file.toml"], "config"),
        (["compare", "paper-two-link", "--horizons", "-1"], "--horizons"),
    ],
)
def test_bad_input_gets_one_line_and_exit_code_2(args, key):
    proc = subprocess.run(
        [sys.executable, "-m", "npgmv_robotics.app.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in proc.stderr


@pytest.mark.slow  # the figures and an HTML animation
def test_compare_writes_the_papers_figures_and_an_animation(tmp_path, capsys):
    import matplotlib.image

    png, html = tmp_path / "fig.png", tmp_path / "anim.html"
    assert (
        main(
            [
                "compare",
                "paper-two-link",
                "--horizons",
                "0",
                "1",
                "5",
                "10",
                "20",
                "--plot",
                str(png),
                "--html",
                str(html),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "NPGMV N=20" in err and "100%" in err  # progress on stderr
    assert png.stat().st_size > 50_000
    pixels = matplotlib.image.imread(str(png))[..., :3]
    assert pixels.std() > 0.05 and (pixels.min(axis=2) < 0.9).mean() > 0.02  # not blank
    text = html.read_text()
    assert html.stat().st_size > 100_000 and "<html" in text.lower()


def test_quiet_and_json_silence_progress(capsys):
    assert main(["run", "paper-two-link", "--set", "controller.horizon=1", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
