"""ArduPilot's packed parameter file ``@PARAM/param.pck``, which MAVProxy fetches by MAVLink
FTP at connect instead of streaming PARAM_VALUEs (``firmware_model.fc.ftp_service``).

Layout (ArduPilot ``libraries/AP_Filesystem/README.md``; MAVProxy decodes it with
``MAVProxy.modules.lib.param_ftp.ftp_param_decode``), little-endian:

* header ``<HHH``: magic 0x671b (0x671c: defaults included), the number of parameters in
  the file, the number the vehicle has;
* per parameter: a type byte (low nibble 3 = int32, 4 = float; high nibble flags, bit 0 =
  "a default follows", only in 0x671c files and only when the default differs), a name
  byte (low nibble: how many leading characters are shared with the previous name, 0-15;
  high nibble: the length of the rest - 1, 0-15), the rest of the name, the value, then
  the default if flagged.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence

from firmware_model.params import ParamDef

MAGIC = 0x671B
MAGIC_WITH_DEFAULTS = 0x671C
TYPE_INT32 = 3
TYPE_FLOAT = 4
FLAG_DEFAULT = 0x10


def _shared_prefix(name: bytes, previous: bytes) -> int:
    """Leading bytes shared with the previous name: at most 15, and at least one byte of
    ``name`` left over (the suffix length is stored minus one)."""
    limit = min(15, len(name) - 1, len(previous))
    common = 0
    while common < limit and name[common] == previous[common]:
        common += 1
    return common


def pack_params(
    table: Sequence[ParamDef], values: Mapping[str, float], with_defaults: bool = False
) -> bytes:
    """The packed file of every parameter of ``table`` (in table order) at ``values``."""
    out = bytearray(
        struct.pack("<HHH", MAGIC_WITH_DEFAULTS if with_defaults else MAGIC, len(table), len(table))
    )
    previous = b""
    for definition in table:
        name = definition.name.encode("ascii")
        is_int = definition.kind == "int"
        fmt = "<i" if is_int else "<f"
        value, default = values[definition.name], definition.default
        flagged = with_defaults and value != default
        kind = (TYPE_INT32 if is_int else TYPE_FLOAT) | (FLAG_DEFAULT if flagged else 0)
        common = _shared_prefix(name, previous)
        suffix = name[common:]
        out += bytes([kind, common | (len(suffix) - 1) << 4]) + suffix
        out += struct.pack(fmt, int(value) if is_int else value)
        if flagged:
            out += struct.pack(fmt, int(default) if is_int else default)
        previous = name
    return bytes(out)
