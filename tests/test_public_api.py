"""Every package names its public API in its ``__init__`` (``firmware_model.exports``), and
ships a ``py.typed`` marker.

For each package: the names the type checker sees (the ``TYPE_CHECKING`` imports) are the
names the lazy hook serves, each from the module it names, and ``__all__`` is that list;
importing the package imports none of the modules (so ``import gcs`` compiles nothing).
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_model.config import parse_toml

ROOT = Path(__file__).resolve().parents[1]
LAZY_PACKAGES = [
    "firmware_model",
    "firmware_model.fc",
    "sitl",
    "sitl.batch",
    "sitl.world",
    "sitl.links",
    "sitl.mocap",
    "sitl.runtime",
    "gcs",
    "gcs.web",
    "formation_sitl.testing",
]
TYPED_PACKAGES = ["firmware_model", "sitl", "gcs", "formation_cli", "formation_sitl"]


def _declared(package: str) -> tuple[dict[str, str], dict[str, str]]:
    """(names imported under TYPE_CHECKING -> module, names the hook serves -> module)."""
    tree = ast.parse((ROOT / package.replace(".", "/") / "__init__.py").read_text())
    checked: dict[str, str] = {}
    served: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.module
                for alias in imp.names:
                    assert alias.asname == alias.name, "re-export as `import X as X`"
                    checked[alias.name] = imp.module
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_exports":
            mapping = node.args[1]
            assert isinstance(mapping, ast.Dict)
            pairs = zip(mapping.keys, mapping.values, strict=True)
            served = {ast.literal_eval(k): ast.literal_eval(v) for k, v in pairs if k}
    return checked, served


@pytest.mark.parametrize("package", LAZY_PACKAGES)
def test_the_public_names_agree_and_resolve(package: str) -> None:
    checked, served = _declared(package)
    assert checked, f"{package}: no public names"
    assert checked == served, f"{package}: TYPE_CHECKING imports and lazy exports differ"
    module = importlib.import_module(package)
    assert module.__all__ == sorted(served)
    for name, source in served.items():
        value = getattr(module, name)
        assert value is getattr(importlib.import_module(source), name)
        home = getattr(value, "__module__", source)
        assert home == source or not isinstance(value, type), f"{package}.{name} is {home}'s"
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        _ = module.not_a_name


def test_importing_a_package_imports_none_of_its_modules() -> None:
    code = (
        "import sys, firmware_model, firmware_model.fc, sitl, sitl.runtime, gcs, gcs.web\n"
        "heavy = [m for m in ('firmware_model.formation', 'firmware_model.fc.endpoint', "
        "'sitl.runtime.loop', 'gcs.app', 'gcs.web.view') if m in sys.modules]\n"
        "print(heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_cli_package_imports_nothing() -> None:
    """``formation --help`` must not pay numba's import (firmware_model loads it)."""
    code = "import sys, formation_cli.main\nprint('firmware_model' in sys.modules)\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("package", TYPED_PACKAGES)
def test_typed_marker_shipped(package: str) -> None:
    assert (ROOT / package / "py.typed").is_file()
    data = parse_toml((ROOT / "pyproject.toml").read_text(), "pyproject.toml")
    assert "py.typed" in data["tool"]["setuptools"]["package-data"][package]
