"""The documentation's code runs as printed: the bring-your-own-plant example of docs/plants.md."""

import re
from pathlib import Path

import numpy as np

DOCS = Path(__file__).resolve().parents[1] / "docs"


def python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)


def test_plants_example_drives_npgmv_against_a_user_plant(capsys):
    (code,) = python_blocks("plants.md")
    assert 20 <= len(code.strip().splitlines()) <= 45
    namespace: dict = {}
    exec(compile(code, "docs/plants.md", "exec"), namespace)
    rms, result = namespace["rms"], namespace["result"]
    assert rms.shape == (6,) and np.all(rms < 0.01)
    assert result.tau.shape == (namespace["setup"].reference.n_samples, 6)
    assert "RMS tracking error per joint [rad]" in capsys.readouterr().out
