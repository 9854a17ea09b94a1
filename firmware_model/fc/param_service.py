"""Vehicle side of the MAVLink parameter protocol (sans-IO).

* PARAM_REQUEST_LIST: streams every PARAM_VALUE with a stable ``param_count`` and
  ``param_index`` (table order). The stream is paced by a token bucket: ``stream_rate_hz``
  values per second of simulated time, at most ``stream_burst`` per call, the first one
  answered immediately. With the defaults (1000/s, 8 per tick) the whole list at a
  100 Hz tick is out in ~40 ms. A new request restarts the stream.
* PARAM_REQUEST_READ: by index when ``param_index >= 0``, by name when it is -1.
* PARAM_SET: the value is decoded by the *message's* ``param_type``, byte-wise
  (``firmware_model.mavlink.param_encoding``): the integer types INT8..UINT32 from the low
  bytes of the float field (an integer type for a REAL32 parameter is a type mismatch);
  REAL32 by value, which for an INT32 parameter must be a whole number (MAVProxy sends
  REAL32 for parameters it has not typed); 64-bit and unknown types are rejected. The
  number is then checked with ``ParamDef.validate`` (range; integer-valued for INT32
  parameters) plus the cross-parameter rules of ``validate_values``; accepted values are
  persisted first, then stored, reported through ``on_change(name, value)`` and echoed;
  rejected ones are echoed with the unchanged old value, and a STATUSTEXT (WARNING) gives
  the reason.
* Unknown names / indices: nothing changes and, like PX4 and ArduPilot, nothing is sent (the
  client times out). With ``send_param_error=True`` a PARAM_ERROR (work-in-progress message
  of common.xml, id 345) with MAV_PARAM_ERROR_DOES_NOT_EXIST is sent instead.

Encoding is byte-wise (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as PX4): a PARAM_VALUE
of an INT32 parameter carries the integer's four bytes in its float field, REAL32 ones the
value.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from firmware_model.fc.flash import ParamFlash
from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import Message, dialect, param_encoding
from firmware_model.params import CONTROL_PARAM_BY_NAME, ParamDef, validate_values

log = logging.getLogger(__name__)

OnChange = Callable[[str, float], None]


def mav_param_type(definition: ParamDef) -> int:
    """MAV_PARAM_TYPE of a parameter: INT32 for ``kind="int"``, else REAL32."""
    if definition.kind == "int":
        return dialect.MAV_PARAM_TYPE_INT32
    return dialect.MAV_PARAM_TYPE_REAL32


def _snap_to_bounds(definition: ParamDef, value: float) -> float:
    """A float32 value that rounds onto a bound is taken as the bound itself."""
    for bound in (definition.min, definition.max):
        if np.float32(bound) == np.float32(value):
            return float(bound)
    return value


class ParamService:
    """Parameter table, values, flash persistence and the PARAM_* message handling."""

    def __init__(
        self,
        table: Sequence[ParamDef],
        flash: ParamFlash,
        on_change: OnChange | None = None,
        *,
        stream_rate_hz: float = 1000.0,
        stream_burst: int = 8,
        send_param_error: bool = False,
    ) -> None:
        self._table = tuple(table)
        self._index = {p.name: i for i, p in enumerate(self._table)}
        self._flash = flash
        self._on_change = on_change or (lambda _name, _value: None)
        self._rate_hz = stream_rate_hz
        self._burst = max(1, stream_burst)
        self._send_error = send_param_error
        report = flash.load()
        self.load_report = report
        self._values: dict[str, float] = report.values
        self._queue: list[int] = []
        self._tokens = 0.0
        self._last_s = 0.0

    # ---- state

    @property
    def count(self) -> int:
        return len(self._table)

    @property
    def values(self) -> Mapping[str, float]:
        return dict(self._values)

    def get(self, name: str) -> float:
        return self._values[name]

    def index_of(self, name: str) -> int:
        """Stable ``param_index`` of ``name`` (KeyError if unknown)."""
        return self._index[name]

    @property
    def streaming(self) -> bool:
        return bool(self._queue)

    def value_message(self, index: int) -> dialect.MAVLink_param_value_message:
        """PARAM_VALUE for the parameter at ``index`` (byte-wise encoding)."""
        definition = self._table[index]
        param_type = mav_param_type(definition)
        return dialect.MAVLink_param_value_message(
            definition.name.encode("ascii"),
            param_encoding.encode(self._values[definition.name], param_type),
            param_type,
            self.count,
            index,
        )

    # ---- programmatic set (commands, tests)

    def set_value(self, name: str, value: float) -> str:
        """Validate, persist and store; returns "" on success or the rejection reason."""
        index = self._index.get(name)
        if index is None:
            return f"unknown parameter {name!r}"
        definition = self._table[index]
        try:
            new = definition.validate(_snap_to_bounds(definition, float(value)))
        except (ValueError, TypeError) as exc:
            return str(exc)
        if new == self._values[name]:
            return ""
        candidate = {**self._values, name: new}
        if name in CONTROL_PARAM_BY_NAME:
            try:
                validate_values({k: v for k, v in candidate.items() if k in CONTROL_PARAM_BY_NAME})
            except (KeyError, ValueError) as exc:
                return str(exc)
        try:
            self._flash.save(candidate)
        except (OSError, ValueError) as exc:
            log.error("parameter %s not persisted: %s", name, exc)
            return f"flash write failed: {exc}"
        self._values = candidate
        self._on_change(name, new)
        return ""

    # ---- protocol

    def handle(self, msg: Message, now_s: float) -> list[Message]:
        """Handle PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET addressed to this FC."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._queue = list(range(self.count))
            self._tokens = 1.0
            self._last_s = now_s
            return self._drain()
        if kind == "PARAM_REQUEST_READ":
            return self._handle_read(msg)
        if kind == "PARAM_SET":
            return self._handle_set(msg)
        return []

    def tick(self, now_s: float) -> list[Message]:
        """Continue a list stream."""
        if not self._queue:
            return []
        self._tokens = min(
            float(self._burst), self._tokens + max(0.0, now_s - self._last_s) * self._rate_hz
        )
        self._last_s = now_s
        return self._drain()

    def _drain(self) -> list[Message]:
        out = []
        while self._queue and self._tokens >= 1.0:
            out.append(self.value_message(self._queue.pop(0)))
            self._tokens -= 1.0
        return out

    def _error(self, msg: Message, name: str, index: int) -> list[Message]:
        if not self._send_error:
            return []
        return [
            dialect.MAVLink_param_error_message(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                name.encode("ascii", "replace")[:16],
                index,
                dialect.MAV_PARAM_ERROR_DOES_NOT_EXIST,
            )
        ]

    def _handle_read(self, msg: Message) -> list[Message]:
        index = int(msg.param_index)
        name = _param_name(msg.param_id)
        if index >= 0:
            if index < self.count:
                return [self.value_message(index)]
            log.info("PARAM_REQUEST_READ index %d out of range", index)
            return self._error(msg, name, index)
        found = self._index.get(name)
        if found is None:
            log.info("PARAM_REQUEST_READ unknown parameter %r", name)
            return self._error(msg, name, -1)
        return [self.value_message(found)]

    def _handle_set(self, msg: Message) -> list[Message]:
        name = _param_name(msg.param_id)
        index = self._index.get(name)
        if index is None:
            log.info("PARAM_SET unknown parameter %r ignored", name)
            return self._error(msg, name, -1)
        reason, value = self._decode_set(msg, self._table[index])
        if not reason:
            reason = self.set_value(name, value)
        if not reason:
            return [self.value_message(index)]
        log.warning("PARAM_SET %s rejected: %s", name, reason)
        kept = self._values[name]
        text = f"Param {name} not set: {reason}; kept {kept:g}"
        return [self.value_message(index), *statustext(text, dialect.MAV_SEVERITY_WARNING)]

    @staticmethod
    def _decode_set(msg: Message, definition: ParamDef) -> tuple[str, float]:
        """(reason, number) of a PARAM_SET: the number its ``param_type`` encodes, or why
        it cannot be taken for ``definition``."""
        wire_type = int(msg.param_type)
        own_type = mav_param_type(definition)
        if wire_type in param_encoding.INT_FORMATS and own_type == param_encoding.REAL32:
            return f"type {param_encoding.type_name(wire_type)}, but it is REAL32", math.nan
        try:
            value = param_encoding.decode(float(msg.param_value), wire_type)
        except param_encoding.ParamEncodingError as exc:
            return str(exc), math.nan
        if not math.isfinite(value):
            return f"value {value} is not finite", math.nan
        return "", value


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
