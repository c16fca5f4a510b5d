"""Figures of a sweep: error bands over seeds, box plots of the key metrics,
and, when the grid has a numeric key, how often each claim held against it."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..style import save_figure

if TYPE_CHECKING:
    from .sweep import Sweep

__all__ = ["plot_sweep", "plot_claims"]

#: The error bands' log axis stops here: a diverged filter's errors (1e180-1e260 m, see the README) are
#: drawn at this ceiling, since beyond it matplotlib's log ticks run past the largest float and fail.
ERROR_CEILING_M = 1e100


def _value_text(v: Any) -> Any:
    """A grid value as a label and a group key: a list as its text, a table as
    ``k=v`` pairs (``count=4 spacing_m=150``: a dict is no group key, and its
    repr made tick labels too long to draw); anything else as it is."""
    if isinstance(v, dict):
        return " ".join(f"{k}={_value_text(x)}" for k, x in v.items())
    if isinstance(v, list | tuple | np.ndarray):
        return str(list(v))
    return v


def _label(row, params) -> str:
    """Short grid-point label: its variant, then the last part of each key
    (``flocking, count=16``; ``consensus_gain=0.5``)."""
    variant = [str(row["variant"])] if str(row.get("variant", "") or "") else []
    return ", ".join(variant + [f"{p.rsplit('.', 1)[-1]}={_value_text(row[p])}" for p in params]) or "base"


def _legend(ax: Any, entries: int) -> None:
    """The legend beside the axes where it would cover them (a grid of many
    points: 30 curves of a team-size study), in columns of at most 16."""
    if entries <= 8:
        ax.legend(fontsize=8)
        return
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=-(-entries // 16), borderaxespad=0.0)


def plot_sweep(rows, curves: dict, sweep: Sweep, out: Path) -> None:
    """error_bands.png: mean error over time, median and 10-90 % band per grid
    point and plant; boxplots.png: key metrics per grid point and plant. Neither
    when no run finished (nothing to draw: the failures are in the tables)."""
    ok = rows[rows["status"] == "ok"]
    if ok.empty:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = [c for c in rows.columns if c.startswith("param.")]
    groups = list(ok.groupby(["point", "plant"], sort=True))
    T = sweep.scenario.timing.sensor_period_s
    from ..analysis.figures import coinciding

    fig, ax = plt.subplots(figsize=(8 + 3.5 * ((len(groups) > 8) + (len(groups) > 16)), 4.5), constrained_layout=True)
    bands = []
    for (_point, plant), g in groups:
        cs = [curves[r] for r in g["run_id"] if r in curves]
        if not cs:
            continue
        n = min(len(c) for c in cs)
        arr = np.stack([c[:n] for c in cs])
        arr = np.where(np.isnan(arr), arr, np.minimum(arr, ERROR_CEILING_M))  # (before the quantiles: inf ones are NaN)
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
    if any(b[5].max() >= ERROR_CEILING_M for b in bands):
        ax.set_ylim(top=ERROR_CEILING_M * 10)
        ax.axhline(ERROR_CEILING_M, color="r", ls=":", lw=1, label=f"diverged: drawn at {ERROR_CEILING_M:g} m")
    ax.grid(alpha=0.3)
    _legend(ax, len(ax.get_legend_handles_labels()[1]))
    save_figure(fig, out / "error_bands.png", sweep.about(), dpi=110)

    many = len(groups) > 8  # (then a panel a row, as wide as its boxes need)
    fig, axes = plt.subplots(
        3 if many else 1,
        1 if many else 3,
        figsize=(max(12.0, 0.45 * len(groups)), 13) if many else (12, 4),
        constrained_layout=True,
    )
    labels = [f"{_label(g.iloc[0], params)}\n[{plant}]" for (point, plant), g in groups]
    for ax, (m, unit) in zip(
        axes, (("mean_error_after_10s_m", "m"), ("min_pair_distance_m", "m"), ("max_initial_link_distance_m", "m"))
    ):
        data = [g[m].astype(float).to_numpy() for _, g in groups]
        ax.boxplot(data, tick_labels=labels)
        if not any(np.isfinite(d).any() for d in data):  # (an empty panel, said: e.g. runs shorter than 10 s)
            why = "no run lasted past 10 s" if m == "mean_error_after_10s_m" else "no run had a value"
            ax.text(0.5, 0.5, f"no data: {why}", transform=ax.transAxes, ha="center", va="center", color="0.4")
        ax.set_title(m.removesuffix("_m").replace("_", " "))
        ax.set_ylabel(unit)
        ax.tick_params(axis="x", labelsize=7, labelrotation=60 if many else 25)
        ax.grid(alpha=0.3)
    r, R = sweep.scenario.network.safety_distance_m, sweep.scenario.network.comm_range_m
    axes[1].axhline(r, color="r", ls="--", lw=1, label=f"r = {r:g} m")
    axes[2].axhline(R, color="k", ls="--", lw=1, label=f"R = {R:g} m")
    axes[1].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    save_figure(fig, out / "boxplots.png", sweep.about(), dpi=110)


def plot_claims(agg, sweep: Sweep, out: Path) -> Path | None:
    """claims.png: the fraction of runs in which each claim held against the
    grid's first numeric key (e.g. the team size), one line per variant and
    other grid values, solid for MuJoCo and dashed for the kinematic plant.
    Nothing (None) when no grid key is numeric."""
    from ..core.metrics import CLAIMS

    numeric = [k for k, vals in sweep.grid if all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)]
    if agg.empty or not numeric:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_key = numeric[0]
    x_col = f"param.{x_key}"
    others = [c for c in agg.columns if c.startswith("param.") and c != x_col]
    agg = agg.copy()
    for c in others:  # list and table values (control.accel_limits_mps2 = [-3, 3], uavs.grid = {...}) are no
        agg[c] = agg[c].map(_value_text)  # group keys: their text is
    fig, axes = plt.subplots(1, len(CLAIMS), figsize=(4.2 * len(CLAIMS), 4.2), sharey=True, constrained_layout=True)
    series = (
        agg.groupby(["variant", *others], sort=False, dropna=False) if others else agg.groupby("variant", sort=False)
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (key, g) in enumerate(series):
        key = key if isinstance(key, tuple) else (key,)
        label = ", ".join([str(key[0]) or "base"] + [f"{c.rsplit('.', 1)[-1]}={v}" for c, v in zip(others, key[1:])])
        for plant, gp in g.groupby("plant", sort=True):
            gp = gp.sort_values(x_col)
            for ax, claim in zip(axes, CLAIMS):
                ax.plot(
                    gp[x_col].astype(float),
                    gp[f"claim.{claim}.fraction"].astype(float),
                    marker="o",
                    ms=4,
                    lw=1.6,
                    color=colours[k % len(colours)],
                    ls="--" if plant == "kinematic" else "-",
                    label=f"{label} [{plant}]",
                )
    judged_counts = [agg[f"claim.{c}.judged"] for c in CLAIMS if f"claim.{c}.judged" in agg]
    counts = sorted({int(v) for col in judged_counts for v in col if v > 0})
    for ax, (claim, text) in zip(axes, CLAIMS.items()):
        ax.set_title(text, fontsize=9, wrap=True)
        ax.set_xlabel(x_key)
        xs = sorted({float(v) for v in agg[x_col]})
        judged = np.isfinite(agg[f"claim.{claim}.fraction"].astype(float)).any()
        if not judged:  # (its lines are all NaN: a log axis with no data has no ticks to draw)
            ax.text(
                0.5,
                0.5,
                "not judged by any run\n(none lasts beyond 10 s,\nor none finished)",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
        if judged and xs[0] > 0 and len(xs) > 1:  # (team sizes and the like: doubling steps; a loss of 0 is linear)
            ax.set_xscale("log", base=2)
        else:
            pad = 0.05 * (xs[-1] - xs[0]) or 0.5
            ax.set_xlim(xs[0] - pad, xs[-1] + pad)
        ax.set_xticks(xs, [f"{v:g}" for v in xs])
        ax.set_ylim(-0.04, 1.04)
        ax.grid(alpha=0.3)
    # (over the runs that judged it: a failed run, or one too short, is not counted either way)
    if not counts:
        each = "none judged"
    elif len(counts) == 1:
        each = f"{counts[0]} run{'s' * (counts[0] != 1)} a point"
    else:
        each = f"{counts[0]}-{counts[-1]} runs a point: see aggregate.csv"
    axes[0].set_ylabel(f"fraction of the runs judged in which it held\n({each})")
    _legend(axes[-1], len(axes[-1].get_legend_handles_labels()[1]))
    fig.suptitle(f"{sweep.scenario.run.name}: claims held against {x_key}")
    path = out / "claims.png"
    save_figure(fig, path, sweep.about(), dpi=110)
    return path
