"""Figures of a sweep: error bands over seeds and box plots of the key metrics."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..files import atomic_output

if TYPE_CHECKING:
    from .sweep import Sweep

__all__ = ["plot_sweep"]


def _label(row, params) -> str:
    """Short grid-point label: the last part of each key (``consensus_gain=0.5``)."""
    return ", ".join(f"{p.rsplit('.', 1)[-1]}={row[p]}" for p in params) or "base"


def plot_sweep(rows, curves: dict, sweep: Sweep, out: Path) -> None:
    """error_bands.png: mean error over time, median and 10-90 % band per grid
    point and plant; boxplots.png: key metrics per grid point and plant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = [c for c in rows.columns if c.startswith("param.")]
    ok = rows[rows["status"] == "ok"]
    groups = list(ok.groupby(["point", "plant"], sort=True))
    T = sweep.scenario.timing.sensor_period_s
    from ..analysis.figures import coinciding

    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    bands = []
    for (_point, plant), g in groups:
        cs = [curves[r] for r in g["run_id"] if r in curves]
        if not cs:
            continue
        n = min(len(c) for c in cs)
        arr = np.stack([c[:n] for c in cs])
        lo, med, hi = np.quantile(arr, [0.1, 0.5, 0.9], axis=0)
        bands.append((f"{_label(g.iloc[0], params)} [{plant}]", len(cs), plant, lo, med, hi))
    same = coinciding([b[4] for b in bands])
    for (name, count, plant, lo, med, hi), c in zip(bands, same):
        t = np.arange(med.size) * T
        note = f", on top of {bands[c[0]][0]}" if c is not None else ""  # drawn dashed over it
        (line,) = ax.plot(
            t,
            med,
            lw=1.6 if c is None else 1.2,
            ls="--" if plant == "kinematic" or c is not None else "-",
            label=f"{name} (n={count}{note})",
        )
        ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean estimation error (m)")
    ax.set_title(f"{sweep.scenario.run.name}: median and 10-90 % band over seeds")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, out / "error_bands.png")

    fig, axes = plt.subplots(1, 3, figsize=(12, 4), constrained_layout=True)
    labels = [f"{_label(g.iloc[0], params)}\n[{plant}]" for (point, plant), g in groups]
    for ax, (m, unit) in zip(
        axes, (("mean_error_after_10s_m", "m"), ("min_pair_distance_m", "m"), ("max_initial_link_distance_m", "m"))
    ):
        ax.boxplot([g[m].astype(float).to_numpy() for _, g in groups], tick_labels=labels)
        ax.set_title(m.removesuffix("_m").replace("_", " "))
        ax.set_ylabel(unit)
        ax.tick_params(axis="x", labelsize=7, labelrotation=25)
        ax.grid(alpha=0.3)
    r, R = sweep.scenario.network.safety_distance_m, sweep.scenario.network.comm_range_m
    axes[1].axhline(r, color="r", ls="--", lw=1, label=f"r = {r:g} m")
    axes[2].axhline(R, color="k", ls="--", lw=1, label=f"R = {R:g} m")
    axes[1].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    _save(fig, out / "boxplots.png")


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
