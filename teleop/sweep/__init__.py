"""``teleop sweep``: design-space exploration of a run configuration, on Dask.

One job per module: ``spec`` (the sweep file, its designs, every point validated before anything
runs), ``engine`` (the Dask cluster or scheduler, and the pool the study shares), ``point`` (one
point run in a worker, as ``teleop run`` runs it), ``table`` (``results.parquet``, appended as
points finish), ``maps`` (the heatmaps, line plots and ``sweep.md``) and ``runner`` (the whole
sweep: plan, resume, submit, record, map).
"""

from teleop.sweep.runner import SweepSummary, run_sweep
from teleop.sweep.spec import Point, Sweep, load_sweep, plan_points

__all__ = ["Point", "Sweep", "SweepSummary", "load_sweep", "plan_points", "run_sweep"]
