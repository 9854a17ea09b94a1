"""Which vehicles a request goes to: ``"all"``, one system id, or several."""

from __future__ import annotations

from collections.abc import Collection, Iterable

VehicleSelection = str | int | Iterable[int]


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
        try:
            if sep:
                a, b = int(lo), int(hi)
                if a > b:
                    raise ValueError
                ids.extend(range(a, b + 1))
            else:
                ids.append(int(part))
        except ValueError:
            raise ValueError(
                f"vehicles: {part!r} is not a system id or range (use all, 2, 2,3 or 1-3)"
            ) from None
    return ids
