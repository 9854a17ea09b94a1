"""The batch simulator: many formations in parallel, compiled, with a perfect network; and
sweeps of it (a design of scenarios, in this process or on Dask, rows to Parquet)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.batch.design import Design as Design
    from sitl.batch.design import build_design as build_design
    from sitl.batch.metrics import check_thresholds as check_thresholds
    from sitl.batch.metrics import follower_metrics as follower_metrics
    from sitl.batch.plots import write_figures as write_figures
    from sitl.batch.run import BatchResult as BatchResult
    from sitl.batch.run import KernelInputs as KernelInputs
    from sitl.batch.run import prepare as prepare
    from sitl.batch.run import run_batch as run_batch
    from sitl.batch.sweep import run_sweep as run_sweep
    from sitl.batch.sweep_store import SweepStore as SweepStore
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "BatchResult": "sitl.batch.run",
            "KernelInputs": "sitl.batch.run",
            "prepare": "sitl.batch.run",
            "run_batch": "sitl.batch.run",
            "check_thresholds": "sitl.batch.metrics",
            "follower_metrics": "sitl.batch.metrics",
            "write_figures": "sitl.batch.plots",
            "Design": "sitl.batch.design",
            "build_design": "sitl.batch.design",
            "run_sweep": "sitl.batch.sweep",
            "SweepStore": "sitl.batch.sweep_store",
        },
    )
