"""Per-vehicle outcomes of operator requests, and the operator's errors."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CommandResult:
    """A command's outcome on one vehicle."""

    ok: bool
    result: int | None
    """The final MAV_RESULT (None: no COMMAND_ACK at all)."""
    detail: str


@dataclass(frozen=True)
class TransferResult:
    """A mission upload or clear on one vehicle."""

    ok: bool
    detail: str
    items: int
    """Items transferred (the mission's size when ok)."""


@dataclass(frozen=True)
class ParamSetResult:
    """A parameter set on one vehicle, verified from the vehicle's PARAM_VALUE echo."""

    ok: bool
    value: float | None
    """The value the vehicle reports now (the old one if it rejected the set; None: no echo)."""
    detail: str
    refused: bool = False
    """The client refused the value before sending it (wrong for the parameter's type or
    beyond float32); ``value`` is then the vehicle's current one, if known."""


class OperatorError(Exception):
    """A request to a vehicle failed (no answer after the retries, or refused)."""


class VehicleTimeoutError(OperatorError, TimeoutError):
    """No answer from a vehicle after every retry."""
