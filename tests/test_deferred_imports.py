"""The command line's start-up (issue 22, target 5): NumPy's submodules that SciPy's array-API
shim imports and no command uses are loaded on first use instead (app/deferred_imports.py), and
load whole, the same module, when something does use them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import contextlib, io, json, sys
from npgmv_robotics.app.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main(['run', 'paper-two-link', '--quiet', '--set', 'trajectory.settle_s=0.0'])
executed = {m: type(sys.modules[m]).__name__ == 'module' for m in ('numpy.f2py', 'numpy.testing')}
after = {'charset_normalizer': 'charset_normalizer' in sys.modules,
         'unittest': 'unittest' in sys.modules}
import numpy as np
np.testing.assert_allclose(np.ma.masked_array([1.0, 2.0], mask=[0, 1]).sum(), 1.0)
import numpy.testing
loaded = type(sys.modules['numpy.testing']).__name__ == 'module'
print(json.dumps({'code': code, 'executed': executed, 'imported': after, 'loaded': loaded,
                  'same': np.testing is numpy.testing is sys.modules['numpy.testing']}))
"""


@pytest.mark.slow  # a fresh interpreter runs the paper's example (about 1 s)
def test_a_run_leaves_f2py_and_testing_unexecuted_and_they_load_on_first_use():
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=120
    ).stdout
    answer = json.loads(out.strip().splitlines()[-1])
    assert answer["code"] == 0
    assert answer["executed"] == {"numpy.f2py": False, "numpy.testing": False}
    assert answer["imported"] == {"charset_normalizer": False, "unittest": False}
    assert answer["loaded"] and answer["same"]  # np.testing then works, one module object


def test_a_module_already_imported_is_left_as_it_is():
    import numpy.testing

    from npgmv_robotics.app.deferred_imports import DEFERRED, defer_unused_numpy_modules

    before = sys.modules["numpy.testing"]
    deferred = defer_unused_numpy_modules()
    assert "numpy.testing" not in deferred and sys.modules["numpy.testing"] is before
    assert before is numpy.testing and type(before).__name__ == "module"
    assert set(deferred) <= set(DEFERRED)
