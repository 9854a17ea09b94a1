"""Named slots of flat arrays: the compiled kernels' state, parameter and output vectors.

The compiled code takes plain float arrays whose elements have names (``S_U``: the last
airspeed command in a controller state). A :class:`Layout` numbers the names of one array
in order (a name may span a block of several elements), so the slot constants are made
from the tuple of names and never numbered by hand::

    _S = Layout("INIT", "MF", "OMEGAF")
    S_INIT, S_MF, S_OMEGAF = _S["INIT"], _S["MF"], _S["OMEGAF"]
    S_SIZE = _S.size

The constants stay plain module-level ints, which numba folds at compile time.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping


class Layout(Mapping[str, int]):
    """The slots of one flat array: each name's first index, in the order given."""

    def __init__(self, *slots: str | tuple[str, int], start: int = 0) -> None:
        index = start
        self._slots: dict[str, int] = {}
        for slot in slots:
            name, width = (slot, 1) if isinstance(slot, str) else slot
            if name in self._slots:
                raise ValueError(f"slot {name!r} named twice")
            if width < 1:
                raise ValueError(f"slot {name!r}: width {width} < 1")
            self._slots[name] = index
            index += width
        self.start = start
        self.size = index
        """One past the last slot (the array's length when ``start`` is 0)."""

    def __getitem__(self, name: str) -> int:
        return self._slots[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._slots)

    def __len__(self) -> int:
        return len(self._slots)
