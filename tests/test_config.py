"""The one configuration loader (firmware_model/config.py) on a small schema of its own."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from firmware_model.config import (
    ConfigError,
    bounded,
    check_fields,
    check_ranges,
    choice,
    converted,
    from_table,
    internal,
    parse_toml,
    to_toml,
)


@dataclass(frozen=True)
class Camera:
    name: str
    fov_deg: float = bounded(0.0, 180.0, 90.0, low_open=True, unit="deg")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Hall:
    size_m: float = bounded(0.0, 100.0, low_open=True, unit="m")
    frames: int = bounded(1, 10, 3, integer=True)
    mode: str = choice("fast", "slow", default="fast")
    cameras: tuple[Camera, ...] = ()
    gains: dict[str, float] = field(default_factory=dict)
    quiet: bool = False
    label: str = converted(lambda value, key: str(value).upper(), default="")
    secret: int = internal(default=7)

    def __post_init__(self) -> None:
        check_fields(self)
        if len(self.cameras) > 2:
            raise ConfigError("cameras", "at most 2")


def load(text: str) -> Hall:
    return from_table(Hall, parse_toml(text, "hall.toml"))


def test_a_table_becomes_typed_values() -> None:
    hall = load(
        'size_m = 10\nframes = 4\nmode = "slow"\nlabel = "a"\n'
        '[gains]\nk1 = 1\n[[cameras]]\nname = "n"\n[[cameras]]\nname = "s"\nfov_deg = 70\n'
    )
    assert hall == Hall(10.0, 4, "slow", (Camera("n"), Camera("s", 70.0)), {"k1": 1.0}, label="A")
    assert isinstance(hall.size_m, float) and isinstance(hall.gains["k1"], float)
    assert hall.secret == 7


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("size_m = 1\nframs = 2", "frams: unknown key (did you mean 'frames'?)"),
        ("size_m = 1\nzzz = 2", "zzz: unknown key (known: size_m, frames, mode"),
        ("size_m = 1\nsecret = 2", "secret: unknown key"),  # an internal field
        ("frames = 2", "size_m: missing"),
        ("size_m = 'x'", "size_m: expected a number, got 'x'"),
        ("size_m = true", "size_m: expected a number, got True"),
        ("size_m = nan", "size_m: must be finite, got nan"),
        ("size_m = 0", "size_m: must be positive, got 0 (range (0, 100] m)"),
        ("size_m = 1e300", "size_m: must be <= 100, got 1e+300"),
        ("size_m = 0x" + "f" * 80, "size_m: 2.13599e+96 is out of range"),
        ("size_m = 1\nframes = 2.0", "frames: expected an integer, got 2"),
        ("size_m = 1\nframes = 11", "frames: must be <= 10, got 11"),
        ("size_m = 1\nmode = 'medium'", "mode: must be one of 'fast', 'slow', got 'medium'"),
        ("size_m = 1\nquiet = 1", "quiet: expected true or false, got 1"),
        ("size_m = 1\ncameras = {}", "cameras: expected an array, got {}"),
        (
            "size_m = 1\n[[cameras]]\nname = 'a'\n[[cameras]]\nfov_deg = 9",
            "cameras.2.name: missing",
        ),
        ("size_m = 1\n[[cameras]]\nname = 'a'\nfov_deg = 0", "cameras.1.fov_deg: must be positive"),
        ("size_m = 1\ncameras = [{name='a'}, {name='b'}, {name='c'}]", "cameras: at most 2"),
        ("size_m = 1\n[gains]\nk1 = 'x'", "gains.k1: expected a number"),
    ],
)
def test_every_error_names_its_dotted_key(text: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        load(text)
    assert message in str(err.value), str(err.value)
    assert str(err.value).startswith(err.value.key + ": ") or not err.value.key


def test_the_same_checks_run_for_objects_built_in_code() -> None:
    with pytest.raises(ConfigError, match=r"fov_deg: must be <= 180, got 200 \(range \(0, 180\]"):
        Camera("a", 200.0)
    with pytest.raises(ConfigError, match="name: expected a string, got 3"):
        Camera(3)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="size_m: must be finite"):
        Hall(math.inf)
    hall = Hall(5.0, cameras=(Camera("n"),))
    check_ranges(hall)  # (recursive: nested dataclasses and tuples of them)


def test_toml_syntax_errors_name_the_source_and_line() -> None:
    with pytest.raises(ConfigError, match=r"hall\.toml: .*line 2"):
        parse_toml("size_m = 1\n[broken\n", "hall.toml")
    with pytest.raises(ConfigError, match="nested too deeply"):
        parse_toml("x = " + "[" * 100_000, "deep.toml")


def test_a_flat_table_round_trips_through_toml() -> None:
    camera = Camera("north", 70.5)
    assert from_table(Camera, parse_toml(to_toml(camera), "c.toml")) == camera
