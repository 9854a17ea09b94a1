"""Dialect-driven fuzz input (issue 12, part 4): valid-CRC messages with absurd field
values, structural mutations of genuine packets, random bytes, and Vicon datagrams.

The message generator works from the pymavlink classes of the project dialect: for a list
of message types (the ones a target handles), every field of every type gets values from
an *absurd pool* of its C type (float: NaN, +-inf, +-3.4e38, +-1e30, the smallest
subnormal, -0.0; double also +-1.8e308 and 5e-324; integers: the type's extremes, 0, -1,
max - 1, and 2^63 for uint64; char arrays: no NUL, a NUL inside, 0xFF bytes, invalid
UTF-8), the others keep a genuine baseline (zeros, the target's ids, a real parameter name
and command id), and the message is encoded with a valid CRC, so it passes the parser and
reaches the handler. :meth:`AbsurdMessages.sweep` gives each (type, field, value) once;
:meth:`AbsurdMessages.random` mixes several absurd fields. Used by
``benchmarks/fuzz_campaign.py`` and the suite's Hypothesis tests; seeded, pure.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Iterator, Sequence
from typing import Any

from firmware_model.mavlink import dialect, make_mav

FLT_MAX = 3.4028234663852886e38
DBL_MAX = 1.7976931348623157e308
FLOAT_POOL: tuple[float, ...] = (
    math.nan, math.inf, -math.inf, FLT_MAX, -FLT_MAX, 1e30, -1e30, 1.4e-45, -0.0, 3e38,
)  # fmt: skip
DOUBLE_POOL = FLOAT_POOL + (DBL_MAX, -DBL_MAX, 5e-324)
INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def int_pool(ctype: str) -> tuple[int, ...]:
    low, high = INT_RANGES[ctype]
    values = {low, high, 0, 1, high - 1}
    if low < 0:
        values.add(-1)
    if ctype == "uint64_t":
        values.add(2**63)
    return tuple(sorted(values))


def char_pool(length: int) -> tuple[bytes, ...]:
    n = max(length, 1)
    return (
        b"A" * n,  # no NUL terminator
        (b"A\x00B" * n)[:n],
        b"\xff" * n,
        (b"\xc3\x28" * n)[:n],  # invalid UTF-8
        b"",
    )


def message_class(name: str) -> type:
    return getattr(dialect, f"MAVLink_{name.lower()}_message")


class AbsurdMessages:
    """Absurd-valued, validly encoded messages of ``types`` addressed to ``target``."""

    def __init__(
        self,
        types: Sequence[str],
        target_system: int,
        target_component: int,
        *,
        source: tuple[int, int] = (255, 190),
        command_ids: Sequence[int] = (),
        param_names: Sequence[str] = ("FORM_K1",),
        seed: int = 0,
    ) -> None:
        self.types = sorted(set(types))
        self.target = (target_system, target_component)
        self.command_ids = tuple(command_ids) or (0,)
        self.param_names = tuple(param_names)
        self.rng = random.Random(seed)
        self.mav = make_mav(*source)
        self._fields: dict[str, list[tuple[str, str, int]]] = {}
        for name in self.types:
            cls = message_class(name)
            types_by_name = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
            self._fields[name] = [(f, types_by_name[f], lengths[f]) for f in cls.fieldnames]

    def pool(self, ctype: str, length: int) -> tuple[Any, ...]:
        """Absurd values of one field (an array field gets each value in every element)."""
        if ctype == "char":
            return char_pool(length)
        if ctype == "float":
            scalars: tuple[Any, ...] = FLOAT_POOL
        elif ctype == "double":
            scalars = DOUBLE_POOL
        else:
            scalars = int_pool(ctype)
        if length:
            return tuple([v] * length for v in scalars)
        return scalars

    def baseline(self, name: str) -> dict[str, Any]:
        """Genuine values: zeros, the target's ids, a real parameter name and command."""
        values: dict[str, Any] = {}
        for field, ctype, length in self._fields[name]:
            if ctype == "char":
                values[field] = b""
            elif length:
                values[field] = [0.0 if ctype in ("float", "double") else 0] * length
            else:
                values[field] = 0.0 if ctype in ("float", "double") else 0
        if "target_system" in values:
            values["target_system"], values["target_component"] = self.target
        if "param_id" in values:
            values["param_id"] = self.rng.choice(self.param_names).encode()
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            values["command"] = self.rng.choice(self.command_ids)
        if name in ("FORMATION_ELLIPSE", "FORMATION_NEIGHBOUR_STATE") and "target_system" in values:
            values["target_system"] = 0  # broadcast, as the GCS and neighbours send them
        return values

    def encode(self, name: str, values: dict[str, Any]) -> bytes:
        """The message with ``values``, packed with a valid CRC (a value the field's C type
        cannot hold raises struct.error: the pools never contain one)."""
        cls = message_class(name)
        msg = cls(*(values[f] for f in cls.fieldnames))
        return msg.pack(self.mav, force_mavlink1=False)

    def sweep(self, repeats: int = 1) -> Iterator[bytes]:
        """Every (type, field, absurd value) once per repeat, the rest of the message genuine."""
        for _ in range(repeats):
            for name in self.types:
                for field, ctype, length in self._fields[name]:
                    for value in self.pool(ctype, length):
                        values = self.baseline(name)
                        values[field] = value
                        yield self.encode(name, values)

    def random_message(self) -> tuple[str, dict[str, Any], bytes]:
        """(type, field values, encoded bytes) of a random type with 1-4 fields absurd."""
        name = self.rng.choice(self.types)
        fields = self._fields[name]
        values = self.baseline(name)
        for field, ctype, length in self.rng.sample(
            fields, min(len(fields), self.rng.randint(1, 4))
        ):
            values[field] = self.rng.choice(self.pool(ctype, length))
        return name, values, self.encode(name, values)

    def random(self) -> bytes:
        """One encoded message of :meth:`random_message`."""
        return self.random_message()[2]


def mutate(packet: bytes, rng: random.Random) -> bytes:
    """A structural mutation of a genuine packet: bit flips, inserted/deleted bytes,
    truncation, a lying length, unknown or signing incompat flags, a MAVLink 1 magic,
    splices and 0xFD runs."""
    data = bytearray(packet)
    kind = rng.randrange(9)
    if kind == 0 and data:
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    elif kind == 1:
        at = rng.randrange(len(data) + 1)
        data[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    elif kind == 2 and len(data) > 1:
        at = rng.randrange(len(data))
        del data[at : at + rng.randint(1, 8)]
    elif kind == 3:
        data = data[: rng.randrange(len(data) + 1)]
    elif kind == 4 and len(data) > 1:
        data[1] = rng.randrange(256)  # the length byte lies
    elif kind == 5 and len(data) > 2:
        data[2] = rng.choice((0x01, 0x02, 0x80, 0xFF))  # signed without a block / unknown
    elif kind == 6 and data:
        data[0] = 0xFE  # a MAVLink 1 start on a MAVLink 2 frame
    elif kind == 7:
        data = data + data[: rng.randrange(len(data) + 1)]  # spliced frames
    else:
        data = bytearray(b"\xfd" * rng.randint(1, 300))
    return bytes(data)


def random_bytes(rng: random.Random, max_len: int = 1500) -> bytes:
    n = rng.choice((0, 1, 2, 11, 12, rng.randrange(max_len + 1)))
    return rng.randbytes(n)


# ------------------------------------------------------------------------- Vicon


def vicon_datagram(
    rng: random.Random, frame: int, bodies: Sequence[str], absurd: bool = True
) -> bytes:
    """A Vicon Object Stream datagram (gcs/vicon_client.py's format) with structure-aware
    damage: absurd frame numbers, lying item counts and sizes, real body names with NaN,
    inf or 1e308 mm, out-of-hall poses, truncations."""
    frame_choice = frame
    if absurd and rng.random() < 0.3:
        frame_choice = rng.choice((0, 2**31 - 2, 2**32 - 1, frame + 12, frame - 12, frame + 13))
    objects = []
    for name in rng.sample(list(bodies), rng.randint(0, len(bodies))):
        pose = [rng.uniform(-2000, 2000), rng.uniform(-2000, 2000), rng.uniform(0, 2000)]
        angles = [rng.uniform(-3.2, 3.2) for _ in range(3)]
        if absurd and rng.random() < 0.5:
            values = pose + angles
            values[rng.randrange(6)] = rng.choice(DOUBLE_POOL[:9] + (1e308, 5e6))
            pose, angles = values[:3], values[3:]
        objects.append((name, pose, angles))
    data = bytearray(struct.pack("<IB", frame_choice % 2**32, len(objects)))
    for name, pose, angles in objects:
        raw = name.encode()[:23].ljust(24, b"\0")
        data += struct.pack("<BH24s6d", 0, 72, raw, *pose, *angles)
    if absurd and rng.random() < 0.3:
        cut = rng.randrange(9)
        if cut == 0 and len(data) > 4:
            data[4] = rng.randrange(256)  # the item count lies
        elif cut == 1 and len(data) > 7:
            data[6:8] = struct.pack("<H", rng.randrange(65536))  # an item size lies
        elif cut == 2:
            data = data[: rng.randrange(len(data) + 1)]
        elif cut == 3 and len(data) > 5:
            data[5] = rng.randrange(256)  # an item id
        else:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
    return bytes(data)
