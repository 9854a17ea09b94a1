"""The pytest plugin of formation-sitl (registered through the ``pytest11`` entry point).

Fixtures (function scope: a fleet per test, stopped and its ports checked afterwards):

* ``sitl_fleet`` -> :class:`~formation_sitl.testing.SitlFleet`, its flash folder in the
  test's ``tmp_path``;
* ``sitl_vehicle`` -> :class:`~formation_sitl.testing.FleetVehicle`: vehicle 1 (a
  leader) of the test's ``sitl_fleet`` (five vehicles unless the marker says otherwise:
  the SITL flies whole formations and has no single-vehicle mode); a test that also asks
  for ``sitl_fleet`` gets the same fleet (for its control channel and helpers);
* ``sitl_fleet_factory`` -> ``make(**options)``: more fleets in one test.

Options come from, lowest first: the command line (``--sitl-speed``, ``--sitl-links``,
``--sitl-in-process``, ``--sitl-seed``), then the test's marker
``@pytest.mark.sitl(vehicles=10, links="esp32", gcs=True, ...)`` (any
:class:`~formation_sitl.testing.FleetOptions` field). Under pytest-xdist every worker
reserves its own ports (``formation_sitl.testing.ports``) and flash folders live under
each test's ``tmp_path``, so ``pytest -n auto`` never collides.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # (imported when a fixture is used: a pytest run without one pays nothing)
    from formation_sitl.testing.fleet import FleetOptions, FleetVehicle, SitlFleet


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("formation-sitl", "formation-sitl fixtures (sitl_fleet)")
    group.addoption("--sitl-speed", type=float, default=None, help="SITL speed factor (1)")
    group.addoption(
        "--sitl-links", default=None, help="link profile of every vehicle (the scenario's)"
    )
    group.addoption("--sitl-seed", type=int, default=None, help="SITL seed (0)")
    group.addoption(
        "--sitl-in-process",
        action="store_true",
        default=None,
        help="run the SITL in a thread of the test process (default: a subprocess)",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "sitl(**options): options of the sitl_fleet / sitl_vehicle fixtures "
        "(formation_sitl.testing.FleetOptions fields: vehicles, links, speed, seed, gcs, "
        "vicon, in_process, scenario, start_at_s, api_bypass, overrides)",
    )


def fleet_options(request: pytest.FixtureRequest, tmp_path: Path, **extra: Any) -> FleetOptions:
    """The options of a fixture's fleet: command line, then the ``sitl`` marker, then
    ``extra``; the flash folder in ``tmp_path``."""
    values: dict[str, Any] = {"flash_dir": tmp_path / "sitl-flash"}
    cli = request.config
    for name, option in (
        ("speed", "--sitl-speed"),
        ("links", "--sitl-links"),
        ("seed", "--sitl-seed"),
        ("in_process", "--sitl-in-process"),
    ):
        value = cli.getoption(option)
        if value is not None:
            values[name] = value
    marker = request.node.get_closest_marker("sitl")
    if marker is not None:
        if marker.args:
            raise pytest.UsageError("@pytest.mark.sitl takes keyword arguments only")
        values.update(marker.kwargs)
    values.update(extra)
    from formation_sitl.testing.fleet import FleetOptions

    try:
        return FleetOptions(**values)
    except TypeError as exc:
        raise pytest.UsageError(f"@pytest.mark.sitl: {exc}") from None


def _start(options: FleetOptions) -> AbstractContextManager[SitlFleet]:
    from formation_sitl.testing.fleet import sitl_fleet

    return sitl_fleet(options)


@pytest.fixture
def sitl_fleet_factory(
    request: pytest.FixtureRequest, tmp_path: Path
) -> Iterator[Callable[..., SitlFleet]]:
    """``make(**options)``: a running fleet (options over the marker's), stopped at the end."""
    with ExitStack() as stack:
        count = 0

        def make(**options: Any) -> SitlFleet:
            nonlocal count
            count += 1
            folder = tmp_path / f"sitl-flash-{count}"
            opts = fleet_options(request, tmp_path, **{"flash_dir": folder, **options})
            return stack.enter_context(_start(opts))

        yield make


@pytest.fixture
def sitl_fleet(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[SitlFleet]:
    """A running fleet for this test (options: ``--sitl-*``, then ``@pytest.mark.sitl``)."""
    with _start(fleet_options(request, tmp_path)) as fleet:
        yield fleet


@pytest.fixture
def sitl_vehicle(sitl_fleet: SitlFleet) -> FleetVehicle:
    """Vehicle 1 of the test's ``sitl_fleet``."""
    return sitl_fleet.vehicle(1)
