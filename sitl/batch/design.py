"""The design of a parameter sweep: which scenarios a sweep flies, how many runs each, in
which chunks and with which seeds (docs/metrics.md, "Sweeps").

A design is a grid (every combination of each ``--grid`` key's values) and/or a random
design (``--samples`` points, each ``--random`` key drawn uniformly from its range or its
list), over any scenario key ``--set`` takes. Every point is built into a validated
``Scenario`` before anything runs, so an unknown key, a value out of its range or a NaN is
an error naming the key and the value, not a failure half-way through a sweep.

Each point flies ``runs`` runs (1: the scenario as written; N > 1: N randomised runs, as
``formation sim --runs N``), split into chunks of about ``chunk_runs``: one chunk is one
vectorised ``run_batch`` call (the kernel shares the parameters across its runs, so a chunk
never mixes points). A chunk's seed is drawn from the sweep's seed, the point and the
chunk's place (``numpy.random.SeedSequence``), so a row is reproduced by
``formation sim SCENARIO --set ... --runs K --seed SEED`` and a resumed sweep flies exactly
the chunks it did not finish.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl.scenario import Scenario, ScenarioError, load_scenario, parse_override

MAX_POINTS = 100_000
"""Design points a sweep may have (each is a validated scenario held in memory)."""
MAX_AXIS_VALUES = 10_000
BATCH_IGNORED = {
    "links": "the batch kernel flies a perfect network; link profiles shape `formation sitl`",
    "vicon": "the batch kernel has no motion capture; vicon shapes `formation sitl`",
    "signed": "the batch kernel sends no MAVLink",
}
"""Top-level keys a batch sweep refuses as a design axis: they change nothing it flies."""


class DesignError(ValueError):
    """A design axis or point is invalid; the message names the flag, the key and the value."""


class MissingExtraError(ValueError):
    """A sweep needs a package of the ``sweep`` extra that is not installed."""

    def __init__(self, package: str, needed_for: str) -> None:
        super().__init__(f"{needed_for} needs {package}: pip install 'formation-sitl[sweep]'")


@dataclass(frozen=True)
class Axis:
    """One design key: its values (a grid) or its range or choices (random)."""

    flag: str  # "--grid" or "--random"
    key: str  # as the user spelled it: the column name
    values: tuple[Any, ...] = ()  # grid values, or random choices
    low: float | None = None  # random range [low, high]
    high: float | None = None

    def draw(self, rng: np.random.Generator, count: int) -> list[Any]:
        """``count`` random values (uniform in the range, or uniform over the choices)."""
        if self.low is not None and self.high is not None:
            return [float(v) for v in rng.uniform(self.low, self.high, count)]
        picks = rng.integers(0, len(self.values), count)
        return [self.values[int(k)] for k in picks]


@dataclass(frozen=True)
class Chunk:
    """One vectorised batch call: ``runs`` runs of design point ``point``."""

    index: int
    point: int
    runs: int
    seed: int


@dataclass(frozen=True)
class Design:
    """A validated sweep: its points' values and scenarios, runs per point and chunks."""

    keys: tuple[str, ...]
    values: tuple[dict[str, Any], ...]  # per point, key -> value
    scenarios: tuple[Scenario, ...]
    runs: int
    chunks: tuple[Chunk, ...]
    seed: int
    spec: dict[str, Any]  # the command's design, for the file's metadata

    @property
    def total_runs(self) -> int:
        return sum(c.runs for c in self.chunks)

    @functools.cached_property
    def identity(self) -> str:
        """A digest of everything that decides the rows (the spec, every point's scenario,
        the chunks and seeds): a resume continues only the same sweep."""
        digest = hashlib.sha256(json.dumps(self.spec, sort_keys=True, default=repr).encode())
        for scenario in self.scenarios:
            digest.update(repr(scenario).encode())
        for c in self.chunks:
            digest.update(f"{c.index},{c.point},{c.runs},{c.seed};".encode())
        return digest.hexdigest()


def parse_value(text: str, where: str) -> Any:
    """A TOML-typed value (``1.5``, ``"chain"``, ``[1, 2]``); bare words are strings."""
    _, value = parse_override(f"v={text}")
    if isinstance(value, float) and not math.isfinite(value):
        raise DesignError(f"{where}: {text!r} is not a finite number")
    return value


def _key_and_rest(flag: str, text: str) -> tuple[str, str]:
    if "=" not in text:
        raise DesignError(f"{flag} {text!r}: expected KEY=VALUES")
    key, rest = (s.strip() for s in text.split("=", 1))
    if not key or not rest:
        raise DesignError(f"{flag} {text!r}: expected KEY=VALUES")
    top = parse_override(f"{key}=0")[0][0]
    if top in BATCH_IGNORED:
        raise DesignError(f"{flag} {key}: not a batch sweep key ({BATCH_IGNORED[top]})")
    return key, rest


def _finite_number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DesignError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise DesignError(f"{where}: {text!r} is not a finite number")
    return value


def _list(flag: str, key: str, rest: str) -> tuple[Any, ...]:
    where = f"{flag} {key}"
    values = parse_value(rest, where)
    if not isinstance(values, list) or not values:
        raise DesignError(f"{where}: expected [v1, v2, ...] or LOW:HIGH, got {rest!r}")
    if len(values) > MAX_AXIS_VALUES:
        raise DesignError(f"{where}: at most {MAX_AXIS_VALUES} values, got {len(values)}")
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise DesignError(f"{where}: {v!r} is not a finite number")
    kinds = {type(v) for v in values}
    if len(kinds) > 1 and not kinds <= {int, float}:
        names = ", ".join(sorted(k.__name__ for k in kinds))
        raise DesignError(f"{where}: the values mix types ({names}): one column holds them")
    return tuple(values)


def parse_grid(text: str) -> Axis:
    """``KEY=[v1, v2, ...]`` or ``KEY=LOW:HIGH:COUNT`` (COUNT evenly spaced, both ends)."""
    key, rest = _key_and_rest("--grid", text)
    where = f"--grid {key}"
    if rest.startswith("["):
        return Axis("--grid", key, _list("--grid", key, rest))
    parts = rest.split(":")
    if len(parts) != 3:
        raise DesignError(f"{where}: expected [v1, v2, ...] or LOW:HIGH:COUNT, got {rest!r}")
    low, high = (_finite_number(p, where) for p in parts[:2])
    count = parts[2].strip()
    if not (count.isdecimal() and 2 <= int(count) <= MAX_AXIS_VALUES):
        raise DesignError(f"{where}: COUNT must be an integer in 2..{MAX_AXIS_VALUES}")
    values = tuple(float(v) for v in np.linspace(low, high, int(count)))
    return Axis("--grid", key, values)


def parse_random(text: str) -> Axis:
    """``KEY=LOW:HIGH`` (uniform) or ``KEY=[v1, v2, ...]`` (uniform choice)."""
    key, rest = _key_and_rest("--random", text)
    where = f"--random {key}"
    if rest.startswith("["):
        return Axis("--random", key, _list("--random", key, rest))
    parts = rest.split(":")
    if len(parts) != 2:
        raise DesignError(f"{where}: expected LOW:HIGH or [v1, v2, ...], got {rest!r}")
    low, high = (_finite_number(p, where) for p in parts)
    if not low < high:
        raise DesignError(f"{where}: LOW must be below HIGH, got {rest!r}")
    return Axis("--random", key, low=low, high=high)


def toml_literal(value: Any) -> str:
    """``value`` as a TOML value for a ``--set`` override."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    raise DesignError(f"no TOML literal for {value!r}")  # (parse_value gives none other)


def _points(grid: list[Axis], random: list[Axis], samples: int, seed: int) -> list[dict]:
    combos = [dict(zip([a.key for a in grid], c, strict=True)) for c in _product(grid)]
    if not random:
        return combos
    rng = np.random.default_rng([seed, 2])
    draws = {a.key: a.draw(rng, samples) for a in random}
    return [{**c, **{k: draws[k][s] for k in draws}} for s in range(samples) for c in combos]


def _product(grid: list[Axis]) -> list[tuple]:
    return list(itertools.product(*(a.values for a in grid)))


def _label(p: int, point: dict) -> str:
    if not point:
        return "scenario"
    return f"design point {p} (" + ", ".join(f"{k}={v!r}" for k, v in point.items()) + ")"


def _canonical(key: str) -> tuple[str, ...]:
    return tuple(parse_override(f"{key}=0")[0])


def _scenario(source: str | Path, overrides: list[str], point: dict, label: str) -> Scenario:
    sets = [f"{k}={toml_literal(v)}" for k, v in point.items()]
    try:
        return load_scenario(source, [*overrides, *sets])
    except ScenarioError as exc:
        raise DesignError(f"{label}: {exc}") from None


def chunk_sizes(runs: int, chunk_runs: int) -> list[int]:
    """``runs`` split into balanced chunks of at most about ``chunk_runs`` (a chunk of a
    randomised sweep has at least 2 runs: ``run_batch(runs=1)`` is the nominal run)."""
    if runs == 1:
        return [1]
    count = max(1, min(math.ceil(runs / chunk_runs), runs // 2))
    base, extra = divmod(runs, count)
    return [base + 1] * extra + [base] * (count - extra)


def chunk_seed(seed: int, point: int, chunk: int) -> int:
    """The seed of a point's ``chunk``-th chunk (0 .. 2^63-1), independent streams."""
    state = np.random.SeedSequence(seed, spawn_key=(point, chunk)).generate_state(1, np.uint64)
    return int(state[0]) >> 1


def build_design(
    source: str | Path,
    overrides: list[str],
    grid: list[Axis],
    random: list[Axis],
    samples: int,
    runs: int,
    chunk_runs: int,
    seed: int,
) -> Design:
    """Every point validated as a scenario (DesignError naming the flag, key and value)."""
    if random and samples < 1:
        raise DesignError("--random needs --samples N (N >= 1)")
    if samples and not random:
        raise DesignError("--samples needs a --random axis")
    axes = [*grid, *random]
    seen = {_canonical(o.split("=", 1)[0].strip()): "--set" for o in overrides if "=" in o}
    for axis in axes:
        canonical = _canonical(axis.key)
        if canonical in seen:
            raise DesignError(f"{axis.flag} {axis.key}: the key is also given by {seen[canonical]}")
        seen[canonical] = axis.flag
    size = math.prod(len(a.values) for a in grid) * (samples if random else 1)
    if size > MAX_POINTS:
        raise DesignError(f"the design has {size} points, more than a sweep may ({MAX_POINTS})")
    for axis in random:  # both ends of a range, so a bad bound is named before any draw
        if axis.low is not None:
            for end in (axis.low, axis.high):
                _scenario(source, overrides, {axis.key: end}, f"--random {axis.key}={end!r}")
    points = _points(grid, random, samples, seed)
    scenarios = [
        _scenario(source, overrides, point, _label(p, point)) for p, point in enumerate(points)
    ]
    chunks: list[Chunk] = []
    for p in range(len(points)):
        for c, size in enumerate(chunk_sizes(runs, chunk_runs)):
            chunks.append(Chunk(len(chunks), p, size, chunk_seed(seed, p, c)))
    spec = {
        "scenario": str(source),
        "set": list(overrides),
        "grid": {a.key: list(a.values) for a in grid},
        "random": {
            a.key: [a.low, a.high] if a.low is not None else {"choices": list(a.values)}
            for a in random
        },
        "samples": samples,
        "runs": runs,
        "chunk_runs": chunk_runs,
        "seed": seed,
    }
    return Design(
        keys=tuple(a.key for a in axes),
        values=tuple(points),
        scenarios=tuple(scenarios),
        runs=runs,
        chunks=tuple(chunks),
        seed=seed,
        spec=spec,
    )
