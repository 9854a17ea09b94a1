"""PNG figures of a run, laid out like the paper's Figs. 5, 8, 9, 10 and 11."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from firmware_model.geometry import point_at_anomaly  # noqa: E402
from sitl.batch import kernel as k  # noqa: E402
from sitl.batch.run import BatchResult  # noqa: E402

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _label(i: int) -> str:
    return f"F{i + 1} (sysid {i + 2})"


def _series(result: BatchResult, field: int, title: str, ylabel: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4))
    t = result.record_times_s
    for i in range(result.record.shape[1]):
        ax.plot(t, result.record[:, i, field], color=COLOURS[i % 6], lw=1.0, label=_label(i))
    ax.axvline(result.scenario.metrics_after_s, color="grey", ls=":", lw=0.8)
    ax.set(title=title, xlabel="time [s]", ylabel=ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _paths(result: BatchResult, path: Path) -> Path:
    s = result.scenario
    ellipse = s.path.to_path()
    anomalies = np.linspace(0, 2 * np.pi, 361)
    fig, ax = plt.subplots(figsize=(7, 6))
    lanes = sorted({f.lane_m for f in s.followers} | {0.0})
    r0 = float(np.sqrt(s.path.ellipse.semi_major_m * s.path.ellipse.semi_minor_m))
    for lane in lanes:
        pts = np.array([point_at_anomaly(ellipse, e, 1.0 + lane / r0) for e in anomalies])
        ax.plot(pts[:, 0], pts[:, 1], color="grey", ls="--", lw=0.8)
    ax.plot(result.leader_xy[:, 0], result.leader_xy[:, 1], color="black", lw=1.2, label="leader")
    ax.plot(result.leader_xy[-1, 0], result.leader_xy[-1, 1], "*", color="black", ms=12)
    for i in range(result.record.shape[1]):
        ax.plot(
            result.record[:, i, k.R_X],
            result.record[:, i, k.R_Y],
            color=COLOURS[i % 6],
            lw=1.0,
            label=_label(i),
        )
        ax.plot(result.record[-1, i, k.R_X], result.record[-1, i, k.R_Y], "o", color=COLOURS[i % 6])
    ax.set(title="Paths (Fig. 9)", xlabel="x east [m]", ylabel="y north [m]", aspect="equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _triggers(result: BatchResult, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, times in enumerate(result.trigger_times_s):
        ax.plot(times, np.full(len(times), i + 1), "|", color=COLOURS[i % 6], ms=10)
        if len(times) > 1:
            ax.text(result.sim_time_s * 1.01, i + 1, f"{len(times)}", va="center", fontsize=8)
    ax.set_yticks(range(1, len(result.trigger_times_s) + 1))
    ax.set_yticklabels([_label(i) for i in range(len(result.trigger_times_s))])
    ax.set(title="Event-trigger instants (Fig. 8)", xlabel="time [s]")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _speed_turn(result: BatchResult, path: Path) -> Path:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = result.record_times_s
    for i in range(result.record.shape[1]):
        a1.plot(t, result.record[:, i, k.R_U], color=COLOURS[i % 6], lw=1.0, label=_label(i))
        a2.plot(t, result.record[:, i, k.R_OMEGA], color=COLOURS[i % 6], lw=1.0)
    a1.set(title="Speed and turn-rate commands (Fig. 11)", ylabel="airspeed u [m/s]")
    a2.set(xlabel="time [s]", ylabel="turn rate omega [rad/s]")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    a1.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(result: BatchResult, folder: str | Path) -> list[Path]:
    """Write the figures of run 0 into ``folder``; returns the files written."""
    if result.record.shape[0] == 0:
        raise ValueError("the run was not recorded; run with record=True")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    return [
        _series(result, k.R_EH, "Arc-length errors e_h (Fig. 5)", "e_h [m]", out / "fig05_arc.png"),
        _triggers(result, out / "fig08_triggers.png"),
        _paths(result, out / "fig09_paths.png"),
        _series(
            result, k.R_PATH, "Path errors (Fig. 10)", "lateral error [m]", out / "fig10_path.png"
        ),
        _speed_turn(result, out / "fig11_speed_turn.png"),
        _series(
            result,
            k.R_DHAT,
            "Along-track disturbance estimate d_hat (USDE)",
            "d_hat [m/s]",
            out / "usde_speed.png",
        ),
        _series(
            result,
            k.R_NB_ERR,
            "Neighbour estimate error |x_hat - x|",
            "error [m]",
            out / "neighbour_error.png",
        ),
    ]
