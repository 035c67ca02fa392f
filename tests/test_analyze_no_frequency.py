"""`analyze --no-frequency`: the time-domain margins alone, for a quick look (the frequency-domain
margins are most of analyze's time on a 7-joint arm); a frequency picture asked for beside it is
one error line before any work."""

from __future__ import annotations

import json

import pytest

from npgmv_robotics.app.cli import main

SHORT = ["--set", "trajectory.settle_s=0.3"]


def test_no_frequency_gives_the_same_time_domain_margins_without_the_frequency_ones(capsys):
    pytest.importorskip("control")
    assert main(["analyze", "paper-two-link", *SHORT, "--json", "--quiet"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert main(["analyze", "paper-two-link", *SHORT, "--json", "--quiet", "--no-frequency"]) == 0
    quick = json.loads(capsys.readouterr().out)
    assert all("frequency" in row for row in full["controllers"])
    assert not any("frequency" in row for row in quick["controllers"])
    for a, b in zip(full["controllers"], quick["controllers"]):
        assert a["controller"] == b["controller"]
        assert a["worst_radius"] == b["worst_radius"] and a["robust"] == b["robust"]
    assert main(["analyze", "paper-two-link", *SHORT, "--no-frequency"]) == 0
    table = capsys.readouterr().out
    assert "robust over the set" in table and "frequency domain" not in table


def test_a_frequency_picture_with_no_frequency_is_one_line(capsys, tmp_path):
    code = main(["analyze", "paper-two-link", "--no-frequency", "--bode", str(tmp_path / "b.png")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "npgmv-robotics: error: --bode: draws the frequency domain, which --no-frequency skips"
    ]
    assert not (tmp_path / "b.png").exists()
