"""Regenerate the measured tables of the control docs (seeded batch runs, not typed).

Run: ``python scripts/gen_control_figures.py [--check] [--sweeps]``. Every table lives
between ``<!-- BEGIN generated:NAME -->`` and ``<!-- END generated:NAME -->`` in
docs/control.md, docs/scenarios.md and docs/reproduction.md and is rewritten from the runs
below (seed 0 unless a table says otherwise; about 40 single runs, half a minute).
``--sweeps`` also reruns the 500 random starts of benchmarks/bench_random_starts.py for
both laws (minutes); without it that table is left as it is. ``--check`` writes nothing
and exits 1 if a table is stale.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from firmware_model.params import PAPER_LAW  # noqa: E402
from sitl.batch.metrics import follower_metrics  # noqa: E402
from sitl.batch.run import run_batch  # noqa: E402
from sitl.scenario import load_scenario  # noqa: E402

DOCS = ROOT / "docs"
PAPER = tuple(f"{name}={value:g}" for name, value in PAPER_LAW.items())
GOAL_PATH = "thresholds.path_error_m=0.15"
_CACHE: dict[tuple, list[dict]] = {}


def metrics(scenario: str, *overrides: str, seed: int = 0) -> list[dict]:
    """Per-follower metrics of one seeded run (cached)."""
    key = (scenario, overrides, seed)
    if key not in _CACHE:
        result = run_batch(load_scenario(scenario, list(overrides)), seed=seed, record=False)
        _CACHE[key] = follower_metrics(result)
    return _CACHE[key]


def each(rows: list[dict], key: str, fmt: str = "{:.3f}") -> str:
    """F1 / F2 / F3 / F4 of one metric."""
    return " / ".join("-" if r[key] is None else fmt.format(r[key]) for r in rows)


def span(rows: list[dict], key: str, fmt: str = "{:.3f}") -> str:
    """min-max of one metric over the followers."""
    values = [r[key] for r in rows if r[key] is not None]
    if not values:
        return "-"
    low, high = fmt.format(min(values)), fmt.format(max(values))
    text = low if low == high else f"{low}-{high}"
    return text if len(values) == len(rows) else f"{text} (+ never)"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


# ------------------------------------------------------------------ control.md


def laws_side_by_side() -> str:
    """The paper's law against this project's, the same runs (paper scenario)."""
    cases = [
        ("paper scenario", ()),
        ("2x wind", ("wind.scale=2",)),
        ("counter-clockwise", ("path.direction=1",)),
    ]
    rows = []
    for name, extra in cases:
        for law, law_set in (("paper", PAPER), ("this project", ())):
            m = metrics("paper", GOAL_PATH, *law_set, *extra)
            rows.append(
                [
                    name,
                    law,
                    each(m, "max_path_error_after_30s_m"),
                    each(m, "settle_time_s", "{:.1f}"),
                    each(m, "max_arc_error_after_30s_m"),
                    each(m, "neighbour_estimate_error_max_m"),
                    each(m, "rate_hz", "{:.2f}"),
                    span(m, "min_interval_s"),
                ]
            )
    header = [
        "run",
        "law",
        "path after 30 s [m]",
        "settled within 0.15 m [s]",
        "arc e_h after 30 s [m]",
        "neighbour error [m]",
        "broadcasts [Hz]",
        "min interval [s]",
    ]
    return table(header, rows) + "\n\nPer follower F1 / F2 / F3 / F4, seed 0."


def error_sources() -> str:
    """Which law removes which part of the paper law's residual errors."""
    cases = [
        ("the paper's law", ()),
        ("  no wind", ("wind.scale=0",)),
        ("  no wind, on a circle (a = b = 120 m)", ("wind.scale=0", "path.semi_minor_m=120")),
        ("  heading USDE 5x faster (USDE_VS_W = 0.01 s)", ("USDE_VS_W=0.01",)),
        ("  heading gain x4 (FORM_K2 = 2)", ("FORM_K2=2",)),
        ("  guidance at 500 Hz (2 ms steps)", ("control_dt_s=0.002",)),
        ("  + curvature feedforward (FORM_HDG_FF = 1)", ("FORM_HDG_FF=1",)),
        ("  + the wind triangle too (FORM_HDG_FF = 2)", ("FORM_HDG_FF=2",)),
        ("  + along-track wind from the wind vector (FORM_WIND_FF = 1)", ("FORM_WIND_FF=1",)),
        ("  + both feedforwards", ("FORM_HDG_FF=2", "FORM_WIND_FF=1")),
        ("this project's law", None),
    ]
    rows = []
    for name, extra in cases:
        m = metrics("paper") if extra is None else metrics("paper", *PAPER, *extra)
        rows.append(
            [
                name.replace("  ", "&nbsp;&nbsp;"),
                each(m, "max_path_error_after_30s_m"),
                each(m, "max_arc_error_after_30s_m"),
                each(m, "usde_speed_rms"),
            ]
        )
    header = ["run (paper scenario)", "path after 30 s [m]", "arc e_h after 30 s [m]",
              "along-track estimate RMS [m/s]"]  # fmt: skip
    return table(header, rows) + "\n\nPer follower F1 / F2 / F3 / F4, seed 0."


def trigger_rates() -> str:
    """Broadcast counts and rates of the trigger configurations."""
    cases = [
        ("paper", "paper law: straight line, mu = 2.8e-3", PAPER),
        ("paper", "paper law, constant turn, mu = 2e-3", (*PAPER, "ETM_PRED=1", "ETM_MU=2e-3")),
        ("paper", "this project: constant turn, mu = 1e-3", ()),
        ("paper", "this project, straight line, mu = 1e-3", ("ETM_PRED=0",)),
        ("lab", "lab: constant turn, mu = 4e-4, ETM_TMAX = 0.7 s, ETM_HORIZON = 0.8 s", ()),
        ("lab", "lab, ETM_TMAX = 0.5 s (lossy links)", ("ETM_TMAX=0.5", "ETM_HORIZON=1")),
        ("lab", "lab, no refresh (ETM_TMAX = 0)", ("ETM_TMAX=0",)),
    ]
    rows = []
    for scenario, name, extra in cases:
        m = metrics(scenario, *extra)
        rows.append(
            [
                name,
                span(m, "triggers", "{:d}"),
                span(m, "rate_hz", "{:.2f}"),
                span(m, "mean_interval_s"),
                span(m, "min_interval_s"),
                span(m, "zeno_bound_s"),
                span(m, "neighbour_estimate_error_max_m"),
            ]
        )
    header = ["trigger (120 s, seed 0)", "broadcasts", "rate [Hz]", "mean interval [s]",
              "min interval [s]", "Zeno bound [s]", "neighbour error [m]"]  # fmt: skip
    return table(header, rows) + "\n\nRanges over the four followers."


RANDOM_START_LADDER = (
    ("paper law", ()),
    ("+ feedforwards, constant-turn trigger", FEEDFORWARDS := (
        "FORM_HDG_FF=2", "FORM_WIND_FF=1", "ETM_PRED=1", "ETM_MU=1e-3")),
    ("+ sigma 0.6, k3 0.08 (linear gain x 2.6)", (*FEEDFORWARDS, "FORM_SIGMA=0.6", "FORM_K3=0.08")),
    ("+ saturation-aware speed law, no turn first", (
        *FEEDFORWARDS, "FORM_SIGMA=0.6", "FORM_K3=0.08", "FORM_SPD_LAW=1", "FORM_ALIGN=0")),
    ("+ k1 0.05, k2 2", (*FEEDFORWARDS, "FORM_SIGMA=0.6", "FORM_K3=0.08", "FORM_SPD_LAW=1",
                         "FORM_ALIGN=0", "FORM_K1=0.05", "FORM_K2=2")),
)  # fmt: skip


def random_starts() -> str:
    """benchmarks/bench_random_starts.py: the paper law, each step to this project's law."""
    from bench_random_starts import sweep
    from bench_random_starts import table as sweep_table

    results = []
    for name, extra in RANDOM_START_LADDER:
        result = sweep("paper", 250, 1, extra)
        result.law = name
        results.append(result)
    final = sweep("project", 250, 1)
    final.law = "+ turn first = this project's law"
    return (
        sweep_table([*results, final])
        + "\n\n`python benchmarks/bench_random_starts.py` (250 starts per direction, seed 1;"
        " the rows between the laws add `--set` values to the paper law)."
    )


# ------------------------------------------------------------------ scenarios.md, reproduction.md


def lab_table() -> str:
    m = metrics("lab")
    rows = [
        [
            str(r["id"]),
            f"{r['max_path_error_after_30s_m']:.3f} m",
            f"{r['settle_time_s']:.1f} s",
            f"{r['max_arc_error_after_30s_m']:.3f} m",
            f"{r['max_gap_error_after_30s_m']:.3f} m",
            str(r["triggers"]),
            f"{r['rate_hz']:.2f} Hz",
            f"{r['mean_interval_s']:.2f} s",
            f"{r['neighbour_estimate_error_max_m']:.3f} m",
        ]
        for r in m
    ]
    header = ["id", "path > 30 s", "settle", "e_h > 30 s", "gap > 30 s", "triggers", "rate",
              "mean interval", "nb error"]  # fmt: skip
    return table(header, rows) + "\n\n`formation sim lab`, seed 0, 120 s."


def paper_claims() -> str:
    ours, paper = metrics("paper"), metrics("paper", *PAPER)
    lines = [
        ("path error after 30 s", "+-0.3 m", "max_path_error_after_30s_m", "{:.3f} m"),
        ("time to stay within 0.3 m", "-", "settle_time_s", "{:.1f} s"),
        (
            "arc (coordination) error e_h after 30 s",
            "<= 0.5 m",
            "max_arc_error_after_30s_m",
            "{:.3f} m",
        ),  # fmt: skip
        ("pairwise gap error after 30 s", "-", "max_gap_error_after_30s_m", "{:.3f} m"),
        ("neighbour estimate error", "< 0.2 m", "neighbour_estimate_error_max_m", "{:.3f} m"),
        ("mean inter-event interval", "0.145-0.164 s (Table 3)", "mean_interval_s", "{:.3f} s"),
        ("broadcasts per follower", "-", "rate_hz", "{:.2f} Hz"),
    ]
    rows = []
    for name, claim, key, fmt in lines:
        rows.append([name, claim, "paper law", *(fmt.format(r[key]) for r in paper)])
        rows.append(["", "", "this project", *(fmt.format(r[key]) for r in ours)])
    header = ["claim", "paper", "law", "F1", "F2", "F3", "F4"]
    return table(header, rows)


BLOCKS: dict[str, tuple[Path, Callable[[], str]]] = {
    "laws": (DOCS / "control.md", laws_side_by_side),
    "sources": (DOCS / "control.md", error_sources),
    "triggers": (DOCS / "control.md", trigger_rates),
    "random-starts": (DOCS / "control.md", random_starts),
    "lab": (DOCS / "scenarios.md", lab_table),
    "reproduction-paper": (DOCS / "reproduction.md", paper_claims),
    "reproduction-lab": (DOCS / "reproduction.md", lab_table),
}
SLOW = {"random-starts"}


def replace_block(text: str, name: str, body: str, doc: Path) -> str:
    tag = re.escape(name)
    begin, end = f"<!-- BEGIN generated:{tag} -->", f"<!-- END generated:{tag} -->"
    pattern = re.compile(rf"({begin}\n).*?({end})", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{doc.name}: no generated:{name} markers")
    return pattern.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a table is stale")
    parser.add_argument("--sweeps", action="store_true", help="also the random-start sweeps")
    args = parser.parse_args()
    texts = {doc: doc.read_text() for doc, _ in BLOCKS.values()}
    for name, (doc, make) in BLOCKS.items():
        if name in SLOW and not args.sweeps:
            continue
        texts[doc] = replace_block(texts[doc], name, make(), doc)
    stale = [doc.name for doc, text in texts.items() if doc.read_text() != text]
    if args.check:
        print("stale: " + ", ".join(stale) if stale else "up to date")
        sys.exit(1 if stale else 0)
    for doc, text in texts.items():
        doc.write_text(text)
    print("rewrote " + (", ".join(stale) if stale else "nothing (up to date)"))


if __name__ == "__main__":
    main()
