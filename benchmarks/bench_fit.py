"""Time per ellipse fit, and (``--accuracy``) the lab-scale accuracy table of the docs.

Lab case: 3 m x 2 m semi-axes rotated 25 deg, leader at 0.5 m/s sampled at 120 Hz, raw
Vicon-like noise 2.5 mm per axis. A window of W seconds holds 120 W points and covers
0.5 W m of path (2 s: 1 m ~ 23 deg; 10 s: 5 m ~ 113 deg; 35 s: a full lap).

    python benchmarks/bench_fit.py              # timing table
    python benchmarks/bench_fit.py --accuracy   # Monte-Carlo accuracy table (20 seeds)
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from firmware_model.ellipse import Ellipse, wrap_half_pi
from gcs.ellipse_fit import (
    FitConfig,
    fit_ellipse,
    fit_ellipse_direct,
    refine_geometric,
)

TRUE = Ellipse(0.4, -0.3, 3.0, 2.0, math.radians(25.0), center_z_m=1.0)
RATE_HZ = 120.0
SPEED_MPS = 0.5


def lab_track(duration_s: float, rng: np.random.Generator, sigma_m: float = 0.0025) -> np.ndarray:
    """(N, 2) noisy samples of ``duration_s`` of flight from a random start."""
    t0 = rng.uniform(0.0, 2.0 * math.pi)
    dense = np.linspace(t0, t0 + 2.5 * math.pi, 100001)
    pts = TRUE.points(dense)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    t = np.arange(int(duration_s * RATE_HZ)) / RATE_HZ
    xy = TRUE.points(np.interp(t * SPEED_MPS, arc, dense))
    return xy + rng.normal(0.0, sigma_m, xy.shape)


def lab_arc(span_deg: float, rng: np.random.Generator, sigma_m: float = 0.0025) -> np.ndarray:
    """(N, 2) noisy samples of an arc of ``span_deg`` eccentric anomaly."""
    t0 = rng.uniform(0.0, 2.0 * math.pi)
    dense = np.linspace(t0, t0 + math.radians(span_deg), 100001)
    pts = TRUE.points(dense)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    t = np.arange(int(arc[-1] / SPEED_MPS * RATE_HZ) + 1) / RATE_HZ
    xy = TRUE.points(np.interp(t * SPEED_MPS, arc, dense))
    return xy + rng.normal(0.0, sigma_m, xy.shape)


def median_time_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def timing_table(repeats: int) -> None:
    prior = replace(TRUE, center_x_m=0.1, center_y_m=0.0)
    h = ((TRUE.semi_major_m - TRUE.semi_minor_m) / (TRUE.semi_major_m + TRUE.semi_minor_m)) ** 2
    perimeter_m = (
        math.pi
        * (TRUE.semi_major_m + TRUE.semi_minor_m)
        * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))
    )
    print("window  points  arc deg | direct HF  HF+geometric  centre-only  pipeline  (ms)")
    for window_s in (2.0, 5.0, 10.0, 35.0):
        for stride in (1, 4):
            p = lab_track(window_s, np.random.default_rng(1))[::stride]
            x, y = p[:, 0], p[:, 1]
            arc_deg = 360.0 * min(1.0, window_s * SPEED_MPS / perimeter_m)
            t_hf = median_time_ms(lambda x=x, y=y: fit_ellipse_direct(x, y), repeats)
            t_geo = median_time_ms(
                lambda x=x, y=y: refine_geometric(x, y, fit_ellipse_direct(x, y)), repeats
            )
            t_c = median_time_ms(
                lambda x=x, y=y: refine_geometric(x, y, prior, fit_shape=False), repeats
            )
            t_pipe = median_time_ms(lambda x=x, y=y: fit_ellipse(x, y, shape_prior=prior), repeats)
            label = f"{window_s:4.0f} s" + ("" if stride == 1 else " /4")
            print(
                f"{label:8s}{x.size:6d}  {arc_deg:7.0f} | {t_hf:9.3f}  {t_geo:12.3f}  "
                f"{t_c:11.3f}  {t_pipe:8.3f}"
            )


def accuracy_table(seeds: int, sigma_m: float) -> None:
    good_prior = replace(
        TRUE,
        center_x_m=0.1,
        center_y_m=0.0,
        semi_major_m=3.0003,
        semi_minor_m=1.9997,
        rotation_rad=TRUE.rotation_rad + math.radians(0.01),
    )
    mission_1cm = replace(
        TRUE,
        center_x_m=0.1,
        center_y_m=0.0,
        semi_major_m=3.01,
        semi_minor_m=1.99,
        rotation_rad=TRUE.rotation_rad + math.radians(0.3),
    )
    forced_rule = FitConfig(full_fit_coverage_rad=math.radians(361.0))
    methods = {
        "plain HF": (FitConfig(refine=False, short_arc_rule=False), None),
        "HF+geometric": (FitConfig(refine=True, short_arc_rule=False), None),
        "rule, prior=full fit": (forced_rule, good_prior),
        "rule, mission 1 cm off": (forced_rule, mission_1cm),
        "default pipeline*": (FitConfig(), mission_1cm),
    }
    print(f"mean (max) over {seeds} seeds; raw 120 Hz samples, {sigma_m * 1e3:.1f} mm noise")
    print(
        "arc   method                  centre mm        a mm             b mm"
        "          angle deg        a bias mm"
    )
    for span in (360, 270, 180, 120, 90):
        for name, (cfg, prior) in methods.items():
            errs = []
            for seed in range(seeds):
                p = lab_arc(span, np.random.default_rng(seed), sigma_m)
                f = fit_ellipse(
                    p[:, 0],
                    p[:, 1],
                    config=cfg,
                    shape_prior=prior,
                    prior_is_mission=name == "default pipeline*",
                )
                errs.append(
                    [
                        math.hypot(
                            f.ellipse.center_x_m - TRUE.center_x_m,
                            f.ellipse.center_y_m - TRUE.center_y_m,
                        )
                        * 1e3,
                        abs(f.ellipse.semi_major_m - TRUE.semi_major_m) * 1e3,
                        abs(f.ellipse.semi_minor_m - TRUE.semi_minor_m) * 1e3,
                        math.degrees(abs(wrap_half_pi(f.ellipse.rotation_rad - TRUE.rotation_rad))),
                        (f.ellipse.semi_major_m - TRUE.semi_major_m) * 1e3,
                    ]
                    if f.valid
                    else [math.nan] * 5
                )
            e = np.array(errs)
            cells = "  ".join(
                f"{np.nanmean(e[:, i]):6.2f} ({np.nanmax(e[:, i]):6.2f})" for i in range(3)
            )
            print(
                f"{span:3d}   {name:22s}  {cells}  {np.nanmean(e[:, 3]):.3f} "
                f"({np.nanmax(e[:, 3]):.3f})  {np.nanmean(e[:, 4]):+8.2f}"
            )
    print(
        "* default FitConfig with the mission (1 cm off) as prior: free fit >= 150 deg, rule below"
    )


def tracker_lap(seeds: int) -> None:
    """Full lap: emulator (2.5 mm, 1 % dropout bursts, 5-10 ms latency) -> datagrams ->
    receiver -> CV tracker (fused track at 120 Hz) -> sliding fitter."""
    from gcs.ellipse_fit import SlidingEllipseFitter
    from gcs.vicon_client import ViconReceiver
    from sitl.mocap.vicon import ViconConfig, ViconEmulator, encode_frame_datagrams

    errs = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        emu = ViconEmulator(ViconConfig(dropout_start_prob=0.01))
        rx = ViconReceiver({"leader": 1})
        fitter = SlidingEllipseFitter()
        xy = lab_track(33.0, rng, sigma_m=0.0)
        for k, (x, y) in enumerate(xy):
            frame = emu.frame(k / RATE_HZ, {"leader": ((x, y, 1.0), (0.0, 0.0, 0.0))}, rng)
            for d in encode_frame_datagrams(frame.frame_number, frame.items()):
                rx.feed(d, frame.publish_time_s)
            s = rx.trackers[1].state_at(frame.publish_time_s)
            if s.healthy:
                fitter.add(frame.publish_time_s, s.pos_m)
        f = fitter.fit(xy.shape[0] / RATE_HZ)
        errs.append(
            [
                math.hypot(
                    f.ellipse.center_x_m - TRUE.center_x_m, f.ellipse.center_y_m - TRUE.center_y_m
                )
                * 1e3,
                abs(f.ellipse.semi_major_m - TRUE.semi_major_m) * 1e3,
                abs(f.ellipse.semi_minor_m - TRUE.semi_minor_m) * 1e3,
                math.degrees(abs(wrap_half_pi(f.ellipse.rotation_rad - TRUE.rotation_rad))),
            ]
        )
    e = np.array(errs)
    print(f"full lap via emulator + tracker, {seeds} seeds: mean (max)")
    for i, label in enumerate(("centre mm", "a mm", "b mm", "angle deg")):
        print(f"  {label:10s} {e[:, i].mean():7.3f} ({e[:, i].max():7.3f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--accuracy", action="store_true", help="print the accuracy table")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--sigma-mm", type=float, default=2.5, help="noise per axis")
    parser.add_argument(
        "--tracker", action="store_true", help="full lap through the Vicon emulator and the tracker"
    )
    args = parser.parse_args()
    if args.tracker:
        tracker_lap(args.seeds)
    elif args.accuracy:
        accuracy_table(args.seeds, args.sigma_mm / 1e3)
    else:
        timing_table(args.repeats)


if __name__ == "__main__":
    main()
