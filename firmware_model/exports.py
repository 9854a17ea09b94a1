"""A package's public names, imported when first used (PEP 562).

Every package's ``__init__`` names its public API: the names in ``__all__``, each the one
defined in the module the mapping gives. Importing the package imports none of them, so
``import gcs`` does not compile the formation kernels and ``sitl`` keeps its start-up order
(the CLI prints "loading kernels" before the modules that compile them); the first
``package.Name`` imports its module. The same names are imported under ``TYPE_CHECKING``
for the type checker; tests/test_public_api.py checks that the two lists agree and that
every name resolves.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[list[str], Callable[[str], object], Callable[[], list[str]]]:
    """``(__all__, __getattr__, __dir__)`` of ``package`` for ``exports`` (public name ->
    the module, relative to ``package`` when it starts with a dot, defining it)."""
    modules = {
        name: importlib.util.resolve_name(module, package) if module.startswith(".") else module
        for name, module in exports.items()
    }

    def __getattr__(name: str) -> object:  # noqa: N807 (the module hook)
        module = modules.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(importlib.import_module(package), name, value)  # (next time: no hook)
        return value

    def __dir__() -> list[str]:  # noqa: N807
        return sorted(set(modules) | set(vars(importlib.import_module(package))))

    return sorted(modules), __getattr__, __dir__
