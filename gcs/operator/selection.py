"""Which vehicles a request goes to: ``"all"``, one system id, or several."""

from __future__ import annotations

from collections.abc import Collection, Iterable

VehicleSelection = str | int | Iterable[int]
MAX_SYSID = 254


def resolve_vehicles(selection: VehicleSelection, known: Collection[int]) -> list[int]:
    """Sorted system ids of ``selection`` ("all" = every known vehicle); ValueError for
    ids outside ``known`` or an empty selection."""
    if isinstance(selection, str):
        if selection.strip().lower() == "all":
            return sorted(known)
        return resolve_vehicles(parse_vehicle_list(selection), known)
    if isinstance(selection, bool):
        raise ValueError(f"vehicles: {selection!r} is not a system id")
    ids = [selection] if isinstance(selection, int) else list(selection)
    for k in ids:
        if isinstance(k, bool) or not isinstance(k, int):
            raise ValueError(f"vehicles: {k!r} is not a system id")
    unknown = sorted(set(ids) - set(known))
    if unknown:
        raise ValueError(f"vehicles {unknown} are not in the address map (known: {sorted(known)})")
    if not ids:
        raise ValueError("no vehicle selected")
    return sorted(set(ids))


def parse_vehicle_list(text: str) -> list[int]:
    """``"2"``, ``"2,3"``, ``"1-3,5"`` -> system ids (ValueError naming the bad part)."""
    ids: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        bounds = (lo, hi) if sep else (part,)
        numbers = [int(b) for b in bounds if b.strip().isdecimal() and len(b.strip()) <= 3]
        if len(numbers) != len(bounds) or numbers[0] > numbers[-1] or numbers[-1] > MAX_SYSID:
            raise ValueError(
                f"vehicles: {part[:20]!r} is not a system id 1-{MAX_SYSID} or a range of them "
                "(use all, 2, 2,3 or 1-3)"
            )
        ids.extend(range(numbers[0], numbers[-1] + 1))
    return ids
