"""The lab formation over the emulated links, in process and in simulated time only.

Run: ``python benchmarks/formation_links.py [--profile esp32] [--seeds 4] [--partition]``.

Each run builds the SITL (``sitl.runtime.loop.Sitl``) and steps it as fast as the CPU allows,
with a ground station that injects HEARTBEAT and FORMATION_ELLIPSE (the scenario's
ellipse) into every FC's downlink at 20 Hz of simulated time, the way the GCS link does;
``--start-at 3``, 75 s (95 s with the partition of follower F2 from 45 to 50 s and
metrics from 60 s). Nothing depends on the wall clock, so the figures are reproducible on
a busy machine; they equal the subprocess runs of tests/test_sitl_links_e2e.py up to the
timing of their GCS datagrams. Prints one table per case (docs/links.md, "Measured").
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from firmware_model.mavlink import dialect, make_mav
from formation_sitl.testing import reserve_ports
from sitl.runtime.flash_files import store_params
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig
from sitl.scenario import load_scenario

ELLIPSE = (0.0, 0.0, 3.0, 2.0, 0.0)
GCS_PERIOD_S = 0.05
PARTITION = (3, 45.0, 50.0)


def fly(profile: str, seed_offset: int, partition: bool, overrides: list[str]) -> dict:
    """One run; returns the SITL's report."""
    duration_s = 95.0 if partition else 75.0
    sets = [f'links.profile="{profile}"', f"links.seed_offset={seed_offset}", *overrides]
    if partition:
        sets.append(f"links.partitions=[[{PARTITION[0]}, {PARTITION[1]}, {PARTITION[2]}]]")
    scenario = load_scenario("lab", sets)
    base = reserve_ports(11).base  # (held until this script exits)
    with tempfile.TemporaryDirectory() as tmp:
        flash = Path(tmp)
        for sysid in range(1, 6):  # fly on through the partition (failsafe CONTINUE)
            store_params(flash, sysid, {"FS_ACTION": 0.0})
        config = SitlConfig(
            scenario=scenario,
            flash_dir=flash,
            ports=PortConfig(api_base=base, local_base=base + 5, gcs_port=base + 10),
            duration_s=duration_s,
            start_at_s=3.0,
            metrics_from_s=60.0 if partition else None,
        )
        sitl = Sitl(config)
        mav = make_mav(255, 190)
        seq, next_gcs_s = 0, 0.0
        try:
            while sitl.clock.now_s < duration_s:
                now = sitl.clock.now_s
                if now + 1e-9 >= next_gcs_s:
                    seq += 1
                    next_gcs_s += GCS_PERIOD_S
                    for index in range(5):
                        for msg in _gcs_messages(seq, index + 1):
                            sitl.medium.to_fc(index, now, msg.pack(mav))
                            mav.seq = (mav.seq + 1) % 256
                sitl.step()
            return sitl.report()
        finally:
            sitl.close()


def _gcs_messages(seq: int, sysid: int) -> list[dialect.MAVLink_message]:
    return [
        dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
        ),
        dialect.MAVLink_formation_ellipse_message(
            seq, seq, sysid, 1, *ELLIPSE[:2], 1.5, *ELLIPSE[2:], 0.0, 6.28, 0,
            dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID,
        ),
    ]  # fmt: skip


def _table(rows: list[dict]) -> str:
    lines = [
        "| follower | max path | max e_h | RMS e_h | held nb arc err | trigger rate | "
        "delivered rate | delivered / trigger |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| F{r['id'] - 1} | {r['max_path_error_m']:.3f} m | {r['max_arc_error_m']:.3f} m | "
            f"{r['rms_arc_error_m']:.3f} m | {r['neighbour_held_arc_error_max_m']:.3f} m | "
            f"{r['trigger_rate_hz']:.2f} Hz | {r['delivered_rate_hz']:.2f} Hz | "
            f"{r['delivery_ratio']:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", action="append", help="link profile(s) (all four)")
    parser.add_argument("--seeds", type=int, default=1, help="link seed offsets 0..N-1")
    parser.add_argument("--partition", action="store_true", help="F2 off the air 45-50 s")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    profiles = args.profile or ["ideal", "esp32", "esp32-powersave", "degraded"]
    for profile in profiles:
        worst = []
        for seed in range(args.seeds):
            report = fly(profile, seed, args.partition, args.overrides)
            rows = report["followers"]
            if seed == 0:
                print(f"\n{profile}, seed 0" + (", partition" if args.partition else ""))
                print(_table(rows))
                if args.partition:
                    print(f"\nfrom 60 s:\n{_table(report['followers_from']['followers'])}")
            window = report["followers_from"]["followers"] if args.partition else rows
            worst.append(max(r["max_arc_error_m"] for r in window))
        if args.seeds > 1:
            worst.sort()
            print(
                f"{profile}: worst max e_h over {args.seeds} link seeds: median "
                f"{worst[len(worst) // 2]:.3f} m, range {worst[0]:.3f}-{worst[-1]:.3f} m, "
                f"> 0.15 m in {sum(w > 0.15 for w in worst)}, > 0.5 m in "
                f"{sum(w > 0.5 for w in worst)}"
            )


if __name__ == "__main__":
    main()
