"""The layers (issue 19 item 1; docs/contributing.md "Layers"): import-linter's contracts in
pyproject.toml ([tool.importlinter]) hold, they cover every module of the package, and they bite.

(i) every module (found on disk, every subpackage, nothing imported) lies in a layer of the
layers contract, so a new top-level package cannot escape it; (ii) `lint-imports` keeps every
contract; (iii) on a copy of the package, an import from law/ up into app/ breaks the layers
contract, and lint-imports says which import."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = REPO / "pyproject.toml"
ROOT = "npgmv_robotics"
LINT_IMPORTS = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
TIMEOUT_S = 300


def importlinter_config() -> dict:
    return tomllib.loads(PYPROJECT.read_text(encoding="utf-8"))["tool"]["importlinter"]


def layers_contract() -> dict:
    (contract,) = [c for c in importlinter_config()["contracts"] if c["type"] == "layers"]
    return contract


def layer_modules(contract: dict) -> list[str]:
    """The modules the layers contract names: each layer may hold siblings ("a | b"
    independent, "a : b" not), an optional layer is in parentheses, and with `containers` the
    names are relative to each container."""
    names = [
        part.strip().strip("()").strip()
        for layer in contract["layers"]
        for part in re.split(r"[|:]", layer)
    ]
    containers = contract.get("containers", [])
    return [f"{c}.{n}" for c in containers for n in names] if containers else names


def package_modules() -> Iterator[str]:
    """Every module and package under npgmv_robotics, from the files on disk (no import),
    without the root package itself and without C extensions."""
    spec = importlib.util.find_spec(ROOT)
    assert spec is not None and spec.submodule_search_locations
    extensions = tuple(importlib.machinery.EXTENSION_SUFFIXES)

    def walk(path: Path, prefix: str) -> Iterator[str]:
        for info in pkgutil.iter_modules([str(path)]):
            name = prefix + info.name
            if info.ispkg:
                yield name
                yield from walk(path / info.name, name + ".")
                continue
            if not (path / f"{info.name}.py").exists() and any(
                (path / f"{info.name}{suffix}").exists() for suffix in extensions
            ):
                continue  # the compiled kernel (_armstep): no Python imports to check
            yield name

    for location in spec.submodule_search_locations:
        yield from walk(Path(location), ROOT + ".")


def run_lint_imports(config: Path, cwd: Path, env: dict | None = None):
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache", str(config)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )


def test_every_module_lies_in_a_layer_of_the_contract():
    layers = layer_modules(layers_contract())
    modules = sorted(package_modules())
    # the walk finds the package: its layers, and modules deep inside them
    assert {"npgmv_robotics.law.npgmv", "npgmv_robotics.app.cli", "npgmv_robotics.errors"} <= set(
        modules
    )
    assert not any(m.startswith("npgmv_robotics._armstep") for m in modules)
    outside = [m for m in modules if not any(m == k or m.startswith(k + ".") for k in layers)]
    assert outside == [], f"modules in no layer of the layers contract (pyproject.toml): {outside}"
    # and every layer the contract names exists (a renamed folder is not silently unchecked)
    assert [k for k in layers if k not in modules] == []


def test_lint_imports_keeps_every_contract():
    contracts = importlinter_config()["contracts"]
    proc = run_lint_imports(PYPROJECT, REPO)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert f"Contracts: {len(contracts)} kept, 0 broken." in out, out
    for contract in contracts:
        assert f"{contract['name']} KEPT" in out, (contract["name"], out)


def test_an_import_from_the_law_up_into_the_app_breaks_the_layers_contract(tmp_path):
    spec = importlib.util.find_spec(ROOT)
    assert spec is not None and spec.submodule_search_locations
    (source,) = spec.submodule_search_locations
    copy = tmp_path / "src" / ROOT
    shutil.copytree(
        source, copy, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.c", "data")
    )
    law = copy / "law" / "linear.py"
    law.write_text(law.read_text(encoding="utf-8") + "\nimport npgmv_robotics.app.cli  # noqa\n")
    config = tmp_path / "pyproject.toml"
    shutil.copyfile(PYPROJECT, config)
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "src")}

    # the copy is what is analysed: it imports from there
    where = subprocess.run(
        [sys.executable, "-c", f"import importlib.util as u; print(u.find_spec('{ROOT}').origin)"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    ).stdout.strip()
    assert where == str(copy / "__init__.py"), where

    proc = run_lint_imports(config, tmp_path, env)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert f"{layers_contract()['name']} BROKEN" in out, out
    assert "npgmv_robotics.law.linear -> npgmv_robotics.app.cli" in out, out
