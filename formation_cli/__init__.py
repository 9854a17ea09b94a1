"""The ``formation`` command line (README.md, docs/sitl.md).

Its public API is the command: ``formation_cli.main.main`` (the ``formation`` script) and
``formation_cli.main.build_parser``. Nothing is imported here, so ``formation --help`` and
the argument checks stay quick (each command imports what it runs when it runs).
"""

__all__ = ["main"]
