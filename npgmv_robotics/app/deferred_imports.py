"""Start-up of the command line: NumPy's submodules that a command imports without using them,
loaded on first use instead.

Importing `scipy.linalg` (the design and the step call its BLAS and LAPACK wrappers) runs SciPy
1.17's array-API shim, `scipy._lib.array_api_compat.numpy`, which clones the `numpy` namespace
name by name and so imports `numpy.f2py` (with charset_normalizer), `numpy.testing` (unittest,
difflib) and `numpy.ma`: 0.06-0.08 s of a 0.3-0.4 s start-up here, for modules no command uses
(issue 22, target 5; docs/benchmarks.md). `defer_unused_numpy_modules` puts them in
`sys.modules` behind `importlib.util.LazyLoader`: the shim gets the module objects, and the
first attribute anyone reads (matplotlib's `numpy.ma` for a plot, a test's `np.testing`) loads
the real module in place, the same object from then on.

Only the command line's process does this (`cli.main`), before its heavy imports; a module
already imported is left as it is, and the library itself never does it.
"""

from __future__ import annotations

import importlib.util
import sys

#: what SciPy's shim imports and a command never uses
DEFERRED = ("numpy.f2py", "numpy.testing", "numpy.ma")


def defer_unused_numpy_modules() -> list[str]:
    """Put each module of DEFERRED not yet imported behind a LazyLoader (module docstring),
    and bind it on `numpy` as its own import would; the names deferred. Nothing is deferred
    where NumPy is not installed or has not such a module."""
    deferred = []
    for name in DEFERRED:
        if name in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(name)  # imports numpy itself, which a run needs
        except (ImportError, ValueError):
            continue
        if spec is None or spec.loader is None:
            continue
        loader = importlib.util.LazyLoader(spec.loader)
        spec.loader = loader
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        loader.exec_module(module)  # lazy: runs the module on its first attribute access
        parent, _, child = name.rpartition(".")
        setattr(sys.modules[parent], child, module)  # numpy.__getattr__ would import it
        deferred.append(name)
    return deferred
