"""Text reports fit 100 columns (issue 24: "Wrap them to fit 100 columns"): analyze's tables
and prose, tune's and design's trade-off, the robots table; nothing is lost in the wrapping."""

from __future__ import annotations

import pytest

from npgmv_robotics.app.cli import main
from npgmv_robotics.app.text_width import WIDTH, fit, fit_line


def _words(text: str) -> list[str]:
    return text.split()


def test_a_short_line_is_kept_as_it_is():
    line = "   npgmv  11      0.9755    2 samples"
    assert fit_line(line) == [line]


def test_a_table_row_continues_under_its_last_column():
    row = f"{'0':>12s}     0.003992  " + ", ".join(f"param{k}={k * 1.5:g}" for k in range(20))
    lines = fit_line(row)
    assert len(lines) > 1 and all(len(line) <= WIDTH for line in lines)
    column = row.index("param0")
    assert all(line[:column].strip() == "" and line[column] != " " for line in lines[1:])
    assert _words(" ".join(lines)) == _words(row)


def test_a_row_whose_last_column_starts_far_right_continues_under_its_own_text():
    row = f"{'npgmv':>16s} {'11':>3s} " + " " * 50 + "certified: " + "delay +0, " * 10
    lines = fit_line(row)
    assert all(len(line) <= WIDTH for line in lines)
    own = len(row) - len(row.lstrip())  # 11: "npgmv" right-aligned in 16
    assert all(line.startswith(" " * (own + 4)) and line[own + 4] != " " for line in lines[1:])


def test_prose_and_a_word_longer_than_the_width():
    long_word = "x" * 130
    assert fit_line(long_word) == [long_word]  # never cut inside a word (a path, a key)
    text = "why: " + "the corners test it far from the reference " * 5
    lines = fit(text).splitlines()
    assert len(lines) > 1 and all(len(line) <= WIDTH for line in lines)
    assert all(line.startswith("    ") for line in lines[1:])


def test_analyze_fits_100_columns(capsys):
    assert main(["analyze", "paper-two-link", "--set", "trajectory.settle_s=0.3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert max(map(len, out)) <= WIDTH, max(out, key=len)
    text = " ".join(out)
    assert "robust over the set" in text and "certified" in text and "corner 0" in text


def test_robots_fits_100_columns(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert max(map(len, out)) <= WIDTH, max(out, key=len)
    assert any(line.startswith("bravo7_no_ee") for line in out)
    assert "cannot hold its reference pose" in " ".join(out)  # wrapped, not cut


@pytest.mark.slow  # a local Dask cluster and six trials: a few seconds
def test_tune_fits_100_columns(capsys):
    pytest.importorskip("optuna")
    assert main(["tune", "paper-two-link", "--trials", "6", "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert max(map(len, out)) <= WIDTH, max(out, key=len)
    assert any(line.startswith("trade-off") for line in out)
    assert "derivative_filter_s=" in " ".join(out)
