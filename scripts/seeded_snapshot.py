"""A fingerprint of the seeded runs, to prove a refactor changed no behaviour.

Run: ``python scripts/seeded_snapshot.py [--seconds 40] [--json out.json]``. It prints one
SHA-256 per item; two checkouts that print the same lines fly the same, to the last bit:

- ``sim paper`` / ``sim lab``: ``formation sim``'s JSON report, seed 0;
- ``sitl report``: the in-process SITL's report (lab, esp32 links, seed 0, autostart at 3 s,
  a 20 Hz GCS injected into the medium), without the loop's wall-clock timing;
- ``sitl telemetry``: every datagram the SITL sends to the GCS port, in order;
- ``sitl physics``: the fleet's physics arrays every 200 ticks;
- ``sitl rng``: the final state of every random generator the fleet and medium hold.

Nothing depends on the wall clock: the SITL is stepped as fast as the CPU allows.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from formation_links import _gcs_messages  # noqa: E402

from firmware_model.mavlink import make_mav  # noqa: E402
from formation_sitl.testing import reserve_ports  # noqa: E402
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402

GCS_PERIOD_S = 0.05
TIMING_KEYS = ("deadlines", "speed")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_sha(obj: object) -> str:
    return _sha(json.dumps(obj, sort_keys=True, default=repr).encode())


def sim_digest(scenario: str) -> str:
    """``formation sim SCENARIO --json``'s report, hashed (a subprocess, like a user)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sim.json"
        subprocess.run(
            [sys.executable, "-m", "formation_cli.main", "sim", scenario, "--json", str(out)],
            check=True,
            capture_output=True,
        )
        report = json.loads(out.read_text())
    report.pop("wall_time_s", None)
    return _json_sha(report)


def _generators(sitl: Sitl) -> list[np.random.Generator]:
    """Every random generator reachable from the fleet and the medium, in a fixed order."""
    found: list[np.random.Generator] = []
    seen: set[int] = set()

    def walk(obj: object, depth: int) -> None:
        if id(obj) in seen or depth > 6:
            return
        seen.add(id(obj))
        if isinstance(obj, np.random.Generator):
            found.append(obj)
            return
        if isinstance(obj, dict):
            for value in obj.values():
                walk(value, depth + 1)
        elif isinstance(obj, (list, tuple)):
            for value in obj:
                walk(value, depth + 1)
        elif hasattr(obj, "__dict__") and type(obj).__module__.split(".")[0] in (
            "sitl",
            "firmware_model",
        ):
            for value in vars(obj).values():
                walk(value, depth + 1)

    walk(sitl.fleet, 0)
    walk(sitl.medium, 0)
    return found


def sitl_digests(seconds: float) -> dict[str, str]:
    """The in-process SITL run's report, telemetry, physics and random streams, hashed."""
    base = reserve_ports(11).base  # (held until this script exits)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sink.bind(("127.0.0.1", base + 10))
    sink.setblocking(False)
    telemetry = hashlib.sha256()
    physics = hashlib.sha256()
    with tempfile.TemporaryDirectory() as tmp:
        config = SitlConfig(
            scenario=load_scenario("lab", ['links.profile="esp32"']),
            flash_dir=Path(tmp),
            ports=PortConfig(api_base=base, local_base=base + 5, gcs_port=base + 10),
            duration_s=seconds,
            start_at_s=3.0,
        )
        sitl = Sitl(config)
        mav = make_mav(255, 190)
        seq, next_gcs_s, ticks = 0, 0.0, 0
        try:
            while sitl.clock.now_s < seconds:
                now = sitl.clock.now_s
                if now + 1e-9 >= next_gcs_s:
                    seq += 1
                    next_gcs_s += GCS_PERIOD_S
                    for index in range(5):
                        for msg in _gcs_messages(seq, index + 1):
                            sitl.medium.to_fc(index, now, msg.pack(mav))
                            mav.seq = (mav.seq + 1) % 256
                sitl.step()
                ticks += 1
                while True:
                    try:
                        telemetry.update(sink.recv(65536))
                    except BlockingIOError:
                        break
                if ticks % 200 == 0:
                    p = sitl.fleet.physics
                    for array in (p.bodies, p.z_m, p.vz_mps, p.commands, p.sensor_state):
                        physics.update(np.ascontiguousarray(array).tobytes())
            report = sitl.report()
            rng = hashlib.sha256()
            for generator in _generators(sitl):
                rng.update(json.dumps(generator.bit_generator.state, default=int).encode())
        finally:
            sitl.close()
            sink.close()
    for key in TIMING_KEYS:
        report.pop(key, None)
    return {
        "sitl report": _json_sha(report),
        "sitl telemetry": telemetry.hexdigest(),
        "sitl physics": physics.hexdigest(),
        "sitl rng": rng.hexdigest(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="SITL simulated seconds")
    parser.add_argument("--json", type=Path, help="also write the digests here")
    args = parser.parse_args()
    digests = {"sim paper": sim_digest("paper"), "sim lab": sim_digest("lab")}
    digests.update(sitl_digests(args.seconds))
    for name, digest in digests.items():
        print(f"{name:16s} {digest}")
    if args.json:
        args.json.write_text(json.dumps(digests, indent=2))


if __name__ == "__main__":
    main()
