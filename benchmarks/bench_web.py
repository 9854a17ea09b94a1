"""Benchmark of the web view: update rate and CPU with many vehicles, latency to the browser.

    python benchmarks/bench_web.py scale [--vehicles 100] [--seconds 30] [--rate 30]
    python benchmarks/bench_web.py latency [--seconds 40]

Both connect a real headless Chromium (the system's, via Playwright) to the view and
observe, in the page, every update of the status line (it is pushed in the same
``server.atomic()`` batch as the scene): its arrival rate, and ``Date.now()`` minus the
time stamps it carries.

``scale``: synthetic snapshots (gcs.web.synthetic, a feeder thread at 60 Hz) of N vehicles.
CPU is per thread from /proc/self/task/<tid>/stat: the view's update loop and viser's
websocket server thread (serialisation and sending) are the server side of the view; the
feeder (the stand-in for the GCS) is reported apart.

``latency``: a real SITL subprocess (lab, esp32 links, Vicon, --vision mavlink), the ground
station in a thread with its web view, the fleet flying (operator API). Latency = browser
DOM update - the wall time at which the GCS received the newest datagram in that frame
(``Snapshot.source_wall_s``); and - the snapshot's build time (the view's own share).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

CLK_TCK = os.sysconf("SC_CLK_TCK")

PROBE_JS = """
() => {
  window.__probe = {built: [], source: [], t: [], last: null};
  const seen = () => {
    const el = document.querySelector('.gcs-status[data-built]');
    if (!el) return;
    const built = Number(el.dataset.built);
    if (built === window.__probe.last) return;
    window.__probe.last = built;
    const now = Date.now();
    window.__probe.t.push(now);
    window.__probe.built.push(now - built);
    window.__probe.source.push(now - Number(el.dataset.source));
  };
  new MutationObserver(seen).observe(document.body, {subtree: true, childList: true,
                                                     attributes: true});
  return true;
}
"""


def thread_cpu_s(native_id: int) -> float:
    """utime + stime of one thread of this process."""
    fields = Path(f"/proc/self/task/{native_id}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if len(a) == 0:
        return {"n": 0}
    return {
        "n": int(len(a)),
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def browser_probe(page, seconds: float) -> dict:
    """Install the probe, wait ``seconds``, return what it saw."""
    page.evaluate(PROBE_JS)
    page.wait_for_timeout(int(seconds * 1000))
    data = page.evaluate("() => window.__probe")
    t = np.asarray(data["t"], dtype=float)
    rate = (len(t) - 1) / ((t[-1] - t[0]) / 1000.0) if len(t) > 2 else 0.0
    return {
        "updates_seen": len(t),
        "browser_update_rate_hz": rate,
        "latency_from_build_ms": percentiles(data["built"]),
        "latency_from_gcs_input_ms": percentiles(data["source"]),
    }


def bench_scale(args) -> dict:
    from browser_harness import chromium_page

    from gcs.web.scene import SceneConfig
    from gcs.web.state import SnapshotSlot
    from gcs.web.synthetic import lab_slots, synthetic_snapshot
    from gcs.web.view import ViewConfig, WebView

    slot = SnapshotSlot()
    view = WebView(
        slot, ViewConfig(port=0, rate_hz=args.rate, scene=SceneConfig(slots=lab_slots()))
    ).start()
    stop = threading.Event()
    feeder_tid: list[int] = []

    def feed() -> None:
        feeder_tid.append(threading.get_native_id())
        t0 = time.monotonic()
        while not stop.is_set():
            slot.put(synthetic_snapshot(time.monotonic() - t0, args.vehicles))
            stop.wait(1.0 / 60.0)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    server_thread = view.server._websock_server._server_thread
    try:
        with chromium_page() as (page, _console):
            page.goto(view.url)
            page.locator(".vehicle-row").nth(args.vehicles - 1).wait_for(timeout=60_000)
            page.wait_for_timeout(3000)  # warm-up: the first plots and trails
            view_tid = view._thread.native_id
            c0 = {k: thread_cpu_s(t) for k, t in
                  (("view", view_tid), ("viser", server_thread.native_id),
                   ("feeder", feeder_tid[0]))}  # fmt: skip
            f0, w0 = view.stats.frames, time.monotonic()
            ru0 = resource.getrusage(resource.RUSAGE_SELF)
            probe = browser_probe(page, args.seconds)
            wall = time.monotonic() - w0
            frames = view.stats.frames - f0
            c1 = {k: thread_cpu_s(t) for k, t in
                  (("view", view_tid), ("viser", server_thread.native_id),
                   ("feeder", feeder_tid[0]))}  # fmt: skip
            ru1 = resource.getrusage(resource.RUSAGE_SELF)
            instances = page.evaluate(
                "() => { let n = 0; window.__viserMutable.nodeRefFromName['/vehicles']"
                ".traverse(o => { if (o.isInstancedMesh) n += o.count; }); return n; }"
            )
    finally:
        stop.set()
        feeder.join(2.0)
        view.stop()
    share = {k: (c1[k] - c0[k]) / wall for k in c0}
    proc = (ru1.ru_utime + ru1.ru_stime - ru0.ru_utime - ru0.ru_stime) / wall
    return {
        "vehicles": args.vehicles,
        "instances_in_browser": instances,
        "target_rate_hz": args.rate,
        "seconds": wall,
        "server_frames_per_s": frames / wall,
        "cpu_share_view_thread": share["view"],
        "cpu_share_viser_thread": share["viser"],
        "cpu_share_view_server_side": share["view"] + share["viser"],
        "cpu_share_synthetic_feeder": share["feeder"],
        "cpu_share_whole_process": proc,
        "late_frames": view.stats.late_frames,
        "push_ms_mean": 1e3 * view.stats.push_s_sum / max(view.stats.frames, 1),
        "push_ms_max": 1e3 * view.stats.push_s_max,
        **probe,
    }


def bench_latency(args) -> dict:
    from browser_harness import chromium_page
    from sitl_harness import free_port_block, running_sitl

    from firmware_model.ellipse import Ellipse
    from gcs.app import GcsConfig, GroundStation
    from gcs.operator import FormationMission
    from gcs.web.scene import SceneConfig, lab_cameras
    from gcs.web.session import GcsViewSession
    from gcs.web.synthetic import lab_slots

    tmp = Path(tempfile.mkdtemp(prefix="bench-web-"))
    vicon = free_port_block(1)
    args_sitl = ["--scenario", "lab", "--links", "esp32", "--vision", "mavlink"]
    with running_sitl(tmp, *args_sitl, "--vicon-port", str(vicon)) as sitl:
        gcs = GroundStation(GcsConfig(port=sitl.gcs_port, vicon_port=vicon))
        stop = threading.Event()
        thread = threading.Thread(target=gcs.run, args=(stop,), daemon=True)
        thread.start()
        session = GcsViewSession.start(
            gcs,
            port=0,
            scene=SceneConfig(cameras=lab_cameras(), slots=lab_slots()),
            api_base=sitl.api_base,
        )
        try:
            op = session.operator
            op.call(lambda o: o.wait_heartbeats("all", 15.0), 30)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                states = [op.op.vehicle_state(k) for k in range(1, 6)]
                if all(s is not None and s.system_status != 1 for s in states):  # not BOOT
                    break
                time.sleep(0.1)
            op.call(lambda o: o.upload_mission(FormationMission(Ellipse(0, 0, 3, 2), 1.5, 0.5)), 60)
            op.call(lambda o: o.arm("all"), 30)
            op.call(lambda o: o.start_formation("all"), 30)
            with chromium_page() as (page, _console):
                page.goto(session.view.url)
                page.locator(".vehicle-row").nth(4).wait_for(timeout=60_000)
                page.wait_for_timeout(2000)
                probe = browser_probe(page, args.seconds)
            stats = session.view.stats
            publisher = gcs.after_poll
            out = {
                "vehicles": 5,
                "seconds": args.seconds,
                "server_frames_per_s": stats.rate_hz,
                "view_cpu_share": stats.cpu_share,
                "snapshot_cpu_ms_mean_in_gcs_thread": 1e3 * publisher.cpu_s / publisher.built,
                **probe,
            }
        finally:
            session.close()
            stop.set()
            thread.join(10.0)
            gcs.close()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    s = sub.add_parser("scale")
    s.add_argument("--vehicles", type=int, default=100)
    s.add_argument("--seconds", type=float, default=30.0)
    s.add_argument("--rate", type=float, default=30.0)
    lat = sub.add_parser("latency")
    lat.add_argument("--seconds", type=float, default=40.0)
    args = parser.parse_args()
    result = bench_scale(args) if args.what == "scale" else bench_latency(args)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
