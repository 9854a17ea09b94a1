"""The default ports of the ``formation`` commands, and their environment overrides.

A port option left out on the command line takes the environment variable's value if it is
set, else the built-in default, so two set-ups can run side by side (and the docs test runs
the documented commands on its own ports) without spelling every port:

===================== ======= =====================================================
variable              default used by
===================== ======= =====================================================
FORMATION_API_BASE    14540   ``sitl --api-base``, ``gcs --api-base``, every operator
                              command's ``--api-base``
FORMATION_LOCAL_BASE  18570   ``sitl --local-base``
FORMATION_GCS_PORT    14550   ``sitl --gcs-port``, ``gcs --port``
FORMATION_VICON_PORT  51001   ``sitl --vicon-port``, ``gcs --vicon-port``
FORMATION_VIEW_PORT   8080    ``demo --view-port``
===================== ======= =====================================================

A variable that is not a port number is bad input naming the variable (exit 2).
"""

from __future__ import annotations

import os

DEFAULTS = {
    "FORMATION_API_BASE": 14540,
    "FORMATION_LOCAL_BASE": 18570,
    "FORMATION_GCS_PORT": 14550,
    "FORMATION_VICON_PORT": 51001,
    "FORMATION_VIEW_PORT": 8080,
}
ALLOW_ZERO = {"FORMATION_VICON_PORT", "FORMATION_VIEW_PORT"}
"""Where 0 means something (the Vicon stream off, any free view port)."""


def default_port(variable: str) -> int:
    """The port of ``variable`` from the environment, else its built-in default."""
    text = os.environ.get(variable, "").strip()
    if not text:
        return DEFAULTS[variable]
    low = 0 if variable in ALLOW_ZERO else 1
    if not text.isdigit() or not low <= int(text) <= 65535:
        raise ValueError(f"{variable}={text!r} is not a port number {low}-65535")
    return int(text)


def port_help(variable: str, what: str) -> str:
    """Help text naming the default and its environment variable."""
    return f"{what} ({DEFAULTS[variable]}, or ${variable})"


def resolve(value: int | None, variable: str) -> int:
    """A port option's value: as given, else from the environment or the default."""
    return value if value is not None else default_port(variable)
