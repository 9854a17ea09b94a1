"""A SITL subprocess for the project's tests: a thin shim over the public fixture API
(``formation_sitl.testing``), so the suite exercises what other projects use.

``running_sitl(tmp, *args)`` is ``sitl_fleet(extra_args=args)`` (any ``formation sitl``
option, a later one winning over the fleet's) with the old handle's names; leaving it
stops the SITL, requires exit code 0 and proves every port of the fleet's block free.
``free_port_block(count)`` reserves a block the same way (no fixture on the machine takes
it); the last ``HELD_BLOCKS`` blocks stay reserved, older ones are given back.
"""

from __future__ import annotations

import collections
import contextlib
import json
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from formation_sitl.testing import PortBlock, SitlExitError, SitlFleet, reserve_ports, sitl_fleet

HELD_BLOCKS = 64
_held: collections.deque[PortBlock] = collections.deque()


def free_port_block(count: int) -> int:
    """A base port such that base..base+count-1 are free and reserved for this process."""
    block = reserve_ports(count)
    _held.append(block)
    if len(_held) > HELD_BLOCKS:
        _held.popleft().release()
    return block.base


@dataclass
class SitlHandle:
    """A running SITL subprocess and its ports (the fleet's, under their old names)."""

    fleet: SitlFleet
    metrics_path: Path

    @property
    def process(self) -> subprocess.Popen:
        child = self.fleet._sitl
        assert child is not None and hasattr(child, "process"), "the SITL is stopped"
        return child.process

    @property
    def lines(self) -> list[str]:
        return self.fleet.output.splitlines()

    @property
    def api_base(self) -> int:
        return self.fleet.ports.api_base

    @property
    def local_base(self) -> int:
        return self.fleet.ports.local_base

    @property
    def gcs_port(self) -> int:
        return self.fleet.gcs_port

    @property
    def vehicles(self) -> int:
        return self.fleet.options.vehicles

    @property
    def flash_dir(self) -> Path:
        return self.fleet.flash_dir

    def api_port(self, sysid: int) -> int:
        return self.fleet.vehicle(sysid).api_port

    def stop(self, timeout_s: float = 30.0) -> int:
        """Stop the SITL (ports checked free); its exit code."""
        with contextlib.suppress(SitlExitError):  # (the code says it; running_sitl asserts 0)
            self.fleet.close()
        return self.fleet.exit_codes.get("SITL", 0)

    def metrics(self) -> dict:
        return json.loads(self.metrics_path.read_text())


@contextmanager
def running_sitl(
    tmp: Path, *args: str, vehicles: int = 5, flash_dir: Path | None = None
) -> Iterator[SitlHandle]:
    """A SITL subprocess for the duration of the block; it must exit cleanly (code 0)."""
    tmp.mkdir(parents=True, exist_ok=True)
    workers = "--workers" in args and args[args.index("--workers") + 1] != "1"
    metrics = tmp / f"sitl-metrics-{len(list(tmp.glob('sitl-metrics-*.json')))}.json"
    with sitl_fleet(
        vehicles=vehicles,
        flash_dir=flash_dir or tmp / "flash",
        control=not workers,
        extra_args=("--metrics-json", str(metrics), *args),
    ) as fleet:
        handle = SitlHandle(fleet, metrics)
        output = ""
        try:
            yield handle
        finally:
            output = fleet.output
            code = handle.stop()
    assert code == 0, f"SITL exited with {code}:\n{output}"
