"""Byte-wise parameter encoding (MAVLink parameter protocol, "parameter encoding").

PARAM_VALUE and PARAM_SET carry every value in one float32 field, ``param_value``. Byte-wise
encoding (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``, PX4, QGroundControl, MAVSDK)
copies the little-endian bytes of the value's own type into that field: the float is only
a bit container, so INT32 1 travels as the bits 0x00000001 (the float 1.4e-45) and REAL32
1.5 as 1.5. Narrower integer types fill the low bytes, the others are zero; a reader takes
only the low bytes of the type. C-cast encoding (ArduPilot) would instead send the float of
the number (1.0), which byte-wise readers see as 1065353216.

pymavlink hands the field over as a Python float, so the bits go through a float32 ->
double -> float32 round trip. That keeps every pattern except signalling NaNs (bit 22
clear, exponent all ones), which the FPU quiets: INT32 values in -8388607..-4194305 and
2139095041..2143289343 would not survive. :func:`bytewise_exact` says whether a value
does; the FC's parameter table is checked against it by its tests.
"""

from __future__ import annotations

import struct

from . import formation_dialect as dialect

INT_FORMATS: dict[int, tuple[str, str, int, int]] = {
    dialect.MAV_PARAM_TYPE_UINT8: ("UINT8", "<B", 0, 2**8 - 1),
    dialect.MAV_PARAM_TYPE_INT8: ("INT8", "<b", -(2**7), 2**7 - 1),
    dialect.MAV_PARAM_TYPE_UINT16: ("UINT16", "<H", 0, 2**16 - 1),
    dialect.MAV_PARAM_TYPE_INT16: ("INT16", "<h", -(2**15), 2**15 - 1),
    dialect.MAV_PARAM_TYPE_UINT32: ("UINT32", "<I", 0, 2**32 - 1),
    dialect.MAV_PARAM_TYPE_INT32: ("INT32", "<i", -(2**31), 2**31 - 1),
}
"""The integer types a float32 field holds byte-wise: name, struct format, range."""
REAL32 = dialect.MAV_PARAM_TYPE_REAL32
WIDE_TYPES = frozenset(
    {
        dialect.MAV_PARAM_TYPE_UINT64,
        dialect.MAV_PARAM_TYPE_INT64,
        dialect.MAV_PARAM_TYPE_REAL64,
    }
)
"""8-byte types: PARAM_VALUE / PARAM_SET cannot carry them (PARAM_EXT_* can)."""


class ParamEncodingError(ValueError):
    """A value or param_type the byte-wise encoding cannot carry."""


def type_name(param_type: int) -> str:
    """``MAV_PARAM_TYPE_*`` name without the prefix ("INT32"), or the number."""
    entry = dialect.enums["MAV_PARAM_TYPE"].get(int(param_type))
    return entry.name.removeprefix("MAV_PARAM_TYPE_") if entry is not None else str(param_type)


def _float_bits(field: float) -> bytes:
    return struct.pack("<f", field)


def encode(value: float, param_type: int) -> float:
    """The ``param_value`` float that carries ``value`` of ``param_type`` byte-wise.

    An integer type needs a whole number within its range (ParamEncodingError otherwise);
    REAL32 is the value itself (as float32 holds it); other types raise."""
    if param_type == REAL32:
        try:
            return struct.unpack("<f", struct.pack("<f", float(value)))[0]
        except OverflowError:
            raise ParamEncodingError(f"{value!r} is beyond the float32 range") from None
    entry = INT_FORMATS.get(param_type)
    if entry is None:
        raise ParamEncodingError(f"param_type {type_name(param_type)} cannot be sent byte-wise")
    name, fmt, low, high = entry
    if value != value or not float(value).is_integer() or not low <= value <= high:
        raise ParamEncodingError(f"{value!r} is not a {name} value ({low}..{high})")
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]


def decode(field: float, param_type: int) -> float:
    """The number a byte-wise ``param_value`` of ``param_type`` carries (integers exactly,
    as a float). ParamEncodingError for 64-bit and unknown types."""
    if param_type == REAL32:
        return float(field)
    entry = INT_FORMATS.get(param_type)
    if entry is None:
        what = "a 64-bit type" if param_type in WIDE_TYPES else "not a MAV_PARAM_TYPE"
        raise ParamEncodingError(f"param_type {type_name(param_type)} is {what}")
    _, fmt, _, _ = entry
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, _float_bits(field)[:size])[0])


def bytewise_exact(value: float, param_type: int) -> bool:
    """Whether ``value`` survives encode -> Python float -> decode unchanged."""
    try:
        return decode(encode(value, param_type), param_type) == value
    except ParamEncodingError:
        return False
