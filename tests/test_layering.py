"""The dependency rules, checked on every module's imports (``ast``, nothing is imported).

Between packages: gcs never imports sitl, sitl never gcs, firmware_model neither (nor the
CLI). Inside sitl (docs/architecture.md): the batch simulator imports neither the links,
the mocap nor the runtime; the links and the mocap emulation import nothing else of sitl.
The FC software (firmware_model/fc) does no I/O: no socket, file system, process, thread
or clock module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"gcs": {"sitl"}, "sitl": {"gcs"}, "firmware_model": {"sitl", "gcs", "formation_cli"}}
SITL_FORBIDDEN = {
    "batch": {"links", "mocap", "runtime"},
    "links": {"batch", "world", "mocap", "runtime", "scenario"},
    "mocap": {"batch", "world", "links", "runtime", "scenario"},
}
"""sitl subpackage -> the sitl modules and subpackages it must not import."""
IO_MODULES = {
    "asyncio",
    "io",
    "multiprocessing",
    "os",
    "pathlib",
    "selectors",
    "shutil",
    "signal",
    "socket",
    "subprocess",
    "tempfile",
    "threading",
    "time",
}
"""What firmware_model/fc must not import: it runs on the FC, I/O and clocks are injected."""


def _imports(path: Path) -> set[str]:
    """Every absolute module name ``path`` imports (``from a.b import c``: a.b and a.b.c)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def _modules(package: str) -> list[Path]:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no modules found in {package}"
    return files


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_respects_the_dependency_rule(package: str) -> None:
    for path in _modules(package):
        bad = {name.split(".")[0] for name in _imports(path)} & FORBIDDEN[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("sub", sorted(SITL_FORBIDDEN))
def test_sitl_subpackages_respect_the_layers(sub: str) -> None:
    for path in _modules(f"sitl/{sub}"):
        used = {n.split(".")[1] for n in _imports(path) if n.startswith("sitl.")}
        bad = used & SITL_FORBIDDEN[sub]
        assert not bad, f"{path.relative_to(ROOT)} imports sitl.{sorted(bad)}"


def test_the_fc_software_does_no_io() -> None:
    for path in _modules("firmware_model/fc"):
        bad = {name.split(".")[0] for name in _imports(path)} & IO_MODULES
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_the_rules_see_a_violation(tmp_path: Path) -> None:
    """The checks above read the imports they should (a planted violation is found)."""
    planted = tmp_path / "planted.py"
    planted.write_text("import socket\nfrom sitl.links import medium\nfrom time import monotonic\n")
    names = _imports(planted)
    assert {n.split(".")[0] for n in names} & IO_MODULES == {"socket", "time"}
    assert {n.split(".")[1] for n in names if n.startswith("sitl.")} == {"links"}
