"""Figures of runs: the paper's four for any run, and comparisons.

The paper's four figures for any run (Zhou et al. 2020, Figs. 5-8 for
Example 2): trajectories of the target, the UAVs and the group centre;
inter-UAV distances over time with the initially linked pairs dashed and
R and r marked; the target's true and estimated trajectories; the mean
estimation error, with any shadow estimators beside it. Plus the paper's
own metric (Figs. 4 and 8: the mean norm of the full-state error eta_i),
the team's NEES against a consistent filter's chi-square band, lambda_2 and the link count over time, and, for
several runs, overlaid error curves and (same scenario, two plants) a
fidelity figure. Every figure is written as PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.metrics import STATE_DIM, nees_bands
from ..sim.results import RunData
from ..style import save_figure, uav_colours

__all__ = ["run_figures", "comparison_figures", "coinciding", "FIGURES"]

#: The per-run figures; state_error and nees need the full-state fields (every log since mjtrack 0.2).
FIGURES = ("trajectories", "distances", "estimates", "error", "state_error", "nees", "connectivity")
#: The figures of several runs side by side (:func:`comparison_figures`).
COMPARISON_FIGURES = ("comparison_error", "fidelity")
#: Line colours of the estimators drawn beside the one that flew the team (shadows).
_METHOD_COLOURS = {"kcf": "tab:blue", "centralized": "tab:green", "local": "tab:orange", "icf": "tab:purple"}
_MAX_PAIRS = 120  # beyond this many pairs, distances shows initial links' envelope and the closest pair
_NAMED_UAVS = 12  # up to this many UAVs, trajectories and estimates name each in the legend
_VECTOR_UAVS = 64  # beyond this many, their estimates are drawn as an image inside the SVG (the PNG is alike)
_NAMED_PAIRS = 10  # up to this many pairs, each is named in the legend


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, name: str, about: str) -> list[Path]:
    """``out/name.png`` and ``.svg``, ``about`` (what produced them) in their metadata."""
    paths = [out / f"{name}.{ext}" for ext in ("png", "svg")]
    save_figure(fig, paths[0], about, close=False)
    # The layout (constrained: a third of a save's time) is placed once: the SVG keeps the PNG's positions
    # (fractions of the figure, the same in any format) instead of placing them again.
    fig.set_layout_engine("none")
    save_figure(fig, paths[1], about)
    return paths


def _title(run: RunData) -> str:
    h = run.header
    return f"{h.scenario_name} (seed {h.seed}, {h.plant})"


def run_figures(run: RunData, out: Path) -> dict[str, Path]:
    """The per-run figures (:data:`FIGURES`) into ``out``; returns name -> PNG path."""
    plt = _plt()
    from matplotlib.collections import LineCollection  # (after _plt: the Agg backend first)

    out.mkdir(parents=True, exist_ok=True)
    cols = uav_colours(run.n)
    h = run.header
    t, q, tg = run.t, run.q, run.target
    made = {}
    about = h.about()

    # Fig. 5: trajectories.
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    ax.plot(tg[:, 0], tg[:, 1], color="red", lw=2.2, label="target")
    if run.n <= _NAMED_UAVS:
        for i in range(run.n):
            ax.plot(q[:, i, 0], q[:, i, 1], color=cols[i], lw=1.0, label=f"UAV {i}")
            ax.plot(*q[0, i], "o", color=cols[i], ms=4)
    else:  # one artist each for the paths and the starts: a plot call a UAV took seconds at 4096, and
        # full-size start markers hid the paths under a wall of dots
        ax.add_collection(LineCollection(np.swapaxes(q, 0, 1), colors=cols, linewidths=1.0 if run.n <= 256 else 0.5))
        ax.scatter(q[0, :, 0], q[0, :, 1], c=cols, s=16.0 if run.n <= 64 else 4.0 if run.n <= 1024 else 1.0, lw=0)
        ax.autoscale_view()
    c = q.mean(axis=1)
    ax.plot(c[:, 0], c[:, 1], "k--", lw=1.4, label="group centre")
    ax.plot(*tg[0, :2], "s", color="red", ms=6)
    if run.n > _NAMED_UAVS:
        ax.plot([], [], color="grey", lw=1.0, label="UAVs (colour: UAV)")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Trajectories: {_title(run)}  (markers: t = 0)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    made["trajectories"] = _save(fig, out, "trajectories", about)[0]

    # Fig. 6: inter-UAV distances.
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    a, b = np.triu_indices(run.n, 1)
    init = set(zip(h.initial_i.tolist(), h.initial_j.tolist()))
    is_init = np.array([(x, y) in init for x, y in zip(a, b)], bool)
    if a.size <= _MAX_PAIRS:
        d = np.linalg.norm(q[:, a] - q[:, b], axis=2)  # (K, P)
        named = a.size <= _NAMED_PAIRS  # few pairs: each its own colour and legend entry
        pair_cols = plt.get_cmap("tab10")(np.arange(a.size) % 10) if named else cols[a]
        for p in range(a.size):
            ax.plot(
                t,
                d[:, p],
                ls="--" if is_init[p] else "-",
                lw=1.1 if is_init[p] else 0.7,
                alpha=1.0 if is_init[p] else 0.6,
                color=pair_cols[p],
                label=f"UAVs {a[p]}-{b[p]}" + (" (G_0)" if is_init[p] else "") if named else None,
            )
        if not named:  # the line styles, and what the colours mean
            ax.plot([], [], "k--", lw=1.1, label="initially linked pairs")
            if not is_init.all():
                ax.plot([], [], "k-", lw=0.7, alpha=0.6, label="other pairs")
            ax.plot([], [], " ", label="colour: the pair's lower-numbered UAV")
    else:
        d = np.linalg.norm(q[:, h.initial_i] - q[:, h.initial_j], axis=2)
        ax.fill_between(
            t, d.min(axis=1), d.max(axis=1), color="tab:blue", alpha=0.3, label="initially linked pairs (min-max)"
        )
    # (under the pairs' lines: drawn over them, it hid the pairs that run at the closest distance, as
    # Example 1's four sides do from 30 s, 119.0-119.7 m, whose dashed G_0 lines seemed to stop there)
    ax.plot(t, run.min_pair_distance, color="k", lw=2.4, alpha=0.55, zorder=1.9, label="closest pair")
    if "min_failed_distance" in run.fields and np.isfinite(run.min_failed_distance).any():
        # (a failed UAV flies on outside G(q): the closest pair above does not see it)
        ax.plot(t, run.min_failed_distance, color="k", lw=1.8, ls="-.", zorder=2.0, label="closest to a failed UAV")
    ax.axhline(h.R, color="tab:blue", lw=1.2, ls=":", label=f"R = {h.R:g} m (range)")
    ax.axhline(h.r, color="red", lw=1.2, ls=":", label=f"r = {h.r:g} m (safety)")
    ax.set(xlabel="time (s)", ylabel="distance (m)", title=f"Inter-UAV distances: {_title(run)}")
    ax.set_ylim(0, max(float(np.nanmax(d)) if d.size else 0.0, h.R) * 1.08)  # (one UAV: no pairs)
    if h.n < 2:  # (an empty panel would look like a plotting failure)
        ax.text(0.5, 0.5, "one UAV: no pair distances", ha="center", va="center", transform=ax.transAxes)
        if t.size > 1:  # (the run's time, not matplotlib's default around 0 for a plot of nothing)
            ax.set_xlim(float(t[0]), float(t[-1]))
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    made["distances"] = _save(fig, out, "distances", about)[0]

    # Fig. 7: target and estimated trajectories.
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    if run.n <= _NAMED_UAVS:
        for i in range(run.n):
            ax.plot(
                run.x_hat[:, i, 0], run.x_hat[:, i, 1], color=cols[i], lw=0.8, alpha=0.8, label=f"estimate of UAV {i}"
            )
    else:  # (one artist; an image inside the SVG for large teams: 1024 UAVs' noisy estimates were 7.8 MB of
        # vectors, 0.3 MB so; the smooth trajectories above stay vectors, which matplotlib simplifies)
        paths = np.swapaxes(run.x_hat[..., :2], 0, 1)
        ax.add_collection(
            LineCollection(paths, colors=cols, linewidths=0.8, alpha=0.8, rasterized=run.n > _VECTOR_UAVS)
        )
        ax.autoscale_view()
    ax.plot(tg[:, 0], tg[:, 1], color="red", lw=2.0, label="target (true)")
    if run.n > _NAMED_UAVS:
        ax.plot([], [], color="grey", lw=0.8, label="estimates (colour: UAV)")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Target and estimated trajectories: {_title(run)}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    made["estimates"] = _save(fig, out, "estimates", about)[0]

    # Fig. 8: estimation error.
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    if "error" in run.fields and run.n <= 64:
        for i in range(run.n):
            ax.plot(t, run.error[:, i], color=cols[i], lw=0.7, alpha=0.6, label=f"UAV {i}" if run.n <= 12 else None)
        if run.n > 12:
            ax.plot([], [], color="grey", lw=0.7, label="per UAV (colour: UAV)")
    ax.plot(t, run.mean_error, color="k", lw=1.8, label=f"mean over UAVs ({h.estimator})")
    shadows = {m: run.ticks.estimator(m) for m in run.ticks.methods}
    _shadow_curves(ax, t, shadows, "mean_error", lw=1.4)
    ax.set(
        xlabel="time (s)",
        ylabel=r"estimation error $\|q_\xi - \hat{q}_i\|$ (m)",
        title=f"Estimation error: {_title(run)}",
    )
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    made["error"] = _save(fig, out, "error", about)[0]

    # Figs. 4 and 8 of the paper: the mean norm of the whole state error eta_i (position and velocity).
    if "mean_state_error" in run.fields:
        fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
        ax.plot(t, run.mean_state_error, color="k", lw=1.8, label=f"{h.estimator}")
        _shadow_curves(ax, t, shadows, "mean_state_error", lw=1.4)
        ax.set(
            xlabel="time (s)",
            ylabel=r"$\frac{1}{N}\sum_i \|\eta_i\|$ (m, m/s)",
            title=f"Full-state error, the paper's metric (Figs. 4, 8): {_title(run)}",
        )
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        _legend_outside(ax)
        made["state_error"] = _save(fig, out, "state_error", about)[0]

    # Consistency: the team-average NEES against the chi-square band of a consistent filter.
    if "mean_nees" in run.fields and np.isfinite(run.mean_nees).any():
        # (the band of the team alive at each tick: the team mean averages the live UAVs' NEES)
        live = np.asarray(run.uavs_alive, int) if "uavs_alive" in run.fields else np.full(t.size, run.n)
        lo_t, hi_t = nees_bands(live)
        lo, hi = float(lo_t[-1]), float(hi_t[-1])
        smallest = int(max(live.min(), 1))
        fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
        ax.fill_between(
            t,
            lo_t,
            hi_t,
            step="post",
            color="tab:green",
            alpha=0.15,
            lw=0,
            label=f"95 % band of a consistent filter ({lo:.2g}-{hi:.2g}"
            + ("" if smallest == run.n else f", {smallest} UAVs left")
            + ");\nbelow: pessimistic, above: optimistic",
        )
        ax.axhline(STATE_DIM, color="tab:green", lw=1.0, ls=":", label=f"{STATE_DIM}: consistent on average")
        ax.plot(t, run.mean_nees, color="k", lw=1.2, label=f"{h.estimator}")
        _shadow_curves(ax, t, shadows, "mean_nees", lw=1.0)
        # the scale from the finite values (a diverged filter's NEES overflows to inf)
        curves = [c[np.isfinite(c)] for c in [run.mean_nees, *(v.mean_nees for v in shadows.values())]]
        top = max((float(np.percentile(c, 99)) for c in curves if c.size), default=0.0)
        ax.set_ylim(0, max(float(hi_t.max()), top) * 1.3)
        ax.set(
            xlabel="time (s)",
            ylabel="mean NEES over UAVs",
            title=f"Consistency, NEES: {_title(run)}",
        )
        ax.grid(alpha=0.3)
        _legend_outside(ax)
        made["nees"] = _save(fig, out, "nees", about)[0]

    # lambda_2 and link count: two panels, one axis each.
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, constrained_layout=True)
    ok = ~np.isnan(run.lambda2)
    lam = run.lambda2[ok]
    # each sample holds until the next, the last one to the end of the run (a step ends at its last point)
    t_lam = np.append(t[ok], t[-1]) if lam.size else t[ok]
    every = h.lambda2_every
    label = r"$\lambda_2$" if every == 1 else rf"$\lambda_2$, sampled every {every} ticks (dots; held between)"
    ax.step(t_lam, np.append(lam, lam[-1:]), where="post", color="tab:purple", lw=1.6, label=label)
    if every > 1:  # (a held sample is not a measured constant: the samples are marked)
        ax.plot(t[ok], lam, "o", color="tab:purple", ms=3.5)
    ax.axhline(0, color="red", lw=1.0, ls=":", label=r"$\lambda_2 = 0$: the team splits")
    top = float(lam.max()) if lam.size else 1.0
    ax.set_ylim(-0.05 * top, top * 1.15 + 1e-9)
    ax.set(ylabel=r"$\lambda_2$", title=f"Connectivity: {_title(run)}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax2.step(t, run.n_links, where="post", color="tab:green", lw=1.4, label="links of G(q)")
    ax2.axhline(h.initial_i.size, color="k", lw=1.0, ls="--", label=f"initial links (G_0): {h.initial_i.size}")
    ax2.set_ylim(0, max(int(np.max(run.n_links)), h.initial_i.size) * 1.2 + 1)
    ax2.set(xlabel="time (s)", ylabel="number of links")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="lower right")
    made["connectivity"] = _save(fig, out, "connectivity", about)[0]
    return made


def _shadow_curves(ax, t: np.ndarray, shadows: dict, what: str, lw: float) -> None:
    """Each shadow estimator's team curve ``what`` (e.g. ``mean_error``), dashed in its method's colour."""
    for m, view in shadows.items():
        ax.plot(t, getattr(view, what), color=_METHOD_COLOURS.get(m, "tab:grey"), lw=lw, ls="--", label=f"{m} (shadow)")


def _legend_outside(ax) -> None:
    """The legend to the right of the axes, where it covers no line."""
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def coinciding(curves: list[np.ndarray], rtol: float = 0.005) -> list[tuple[int, float] | None]:
    """For each curve, (index of an earlier curve it cannot be told apart from
    in a figure, their largest difference), else None: everywhere the two
    run (the shorter's length: a log cut short over its whole run, say)
    within ``rtol`` of the earlier curve's scale (0.5 %: two pixels or less
    on a figure's axis)."""
    out: list[tuple[int, float] | None] = []
    for k, c in enumerate(curves):
        same = None
        for j in range(k):
            o = curves[j]
            m = min(len(o), len(c))
            if not m or o.shape[1:] != c.shape[1:]:
                continue
            o, c_ = o[:m], c[:m]
            if not np.isfinite(o).any():  # (nothing drawn: a team failed throughout, say; nanmax would warn)
                continue
            scale = max(float(np.nanmax(o) - np.nanmin(o)), float(np.nanmax(np.abs(o))), 1e-12)
            diff = float(np.nanmax(np.abs(o - c_))) if np.isfinite(o - c_).any() else 0.0
            if diff <= rtol * scale:
                same = (j, diff)
                break
        out.append(same)
    return out


#: The methods that name a run apart from others of its scenario, plant and seed.
_METHODS = ("controller", "safety", "estimator")


def label(run: RunData, runs: Sequence[RunData] = ()) -> str:
    """``scenario / plant / seed N``: how a run is named in figures and the report;
    among ``runs`` that share that name (two variants of one scenario, say), with
    the methods that tell them apart (``... [safety cbf]``), or else the shortest
    part of its log's folder that does: ``... [A]``."""
    h = run.header
    base = f"{h.scenario_name} / {h.plant} / seed {h.seed}"
    same = [r for r in runs if label(r) == base]
    differ = [k for k in _METHODS if len({getattr(r.header, k) for r in same}) > 1]
    if differ:
        tags = [", ".join(f"{k} {getattr(r.header, k)}" for k in differ) for r in same]
        if len(set(tags)) == len(same):
            return f"{base} [{', '.join(f'{k} {getattr(h, k)}' for k in differ)}]"
    paths = sorted({Path(r.path).resolve() for r in same if r.path is not None})
    if len(paths) < 2 or run.path is None:  # (alone, or the same log given twice)
        return base
    mine = Path(run.path).resolve()
    for depth in range(1, len(mine.parts)):
        tags = ["/".join(p.parts[-depth - 1 : -1]) or p.name for p in paths]
        if len(set(tags)) == len(tags):
            return f"{base} [{'/'.join(mine.parts[-depth - 1 : -1]) or mine.name}]"
    return f"{base} [{mine}]"


def comparison_figures(runs: list[RunData], out: Path) -> dict[str, Path]:
    """Overlaid mean-error curves; with the same scenario and seed on different
    plants, a fidelity figure (UAV position divergence between the runs)."""
    plt = _plt()
    made = {}
    about = "; ".join(r.header.about() for r in runs)
    fig, ax = plt.subplots(figsize=(9, 5), constrained_layout=True)
    on_top = coinciding([np.asarray(r.mean_error, float) for r in runs])
    styles = ["-", "--", ":", "-."]
    for k, (r, c) in enumerate(zip(runs, on_top)):
        name = label(r, runs)
        if c is not None:  # drawn dashed over the one it cannot be told from
            name += f"  (on top of {label(runs[c[0]], runs)}: at most {c[1]:.2g} m apart)"
        ax.plot(r.t, r.mean_error, lw=2.4 if c is None else 1.3, ls=styles[k % len(styles)], label=name)
    ax.set(xlabel="time (s)", ylabel="mean estimation error (m)", title="Mean estimation error, all runs")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=1, frameon=False)
    made["comparison_error"] = _save(fig, out, "comparison_error", about)[0]
    # the first two runs, in the order given, of one scenario and seed on two plants (any of the runs)
    pair = next(
        (
            (a, b)
            for i, a in enumerate(runs)
            for b in runs[i + 1 :]
            if (a.header.scenario_toml, a.header.seed) == (b.header.scenario_toml, b.header.seed)
            and a.header.plant != b.header.plant
            and "q" in a.fields
            and "q" in b.fields
        ),
        None,
    )
    if pair is not None:
        a, b = pair
        K = min(a.t.size, b.t.size)
        div = np.linalg.norm(a.q[:K] - b.q[:K], axis=2)
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
        ax1.plot(a.t[:K], div.max(axis=1), color="k", lw=1.3, label="max over UAVs")
        ax1.plot(a.t[:K], div.mean(axis=1), color="tab:blue", lw=1.0, label="mean over UAVs")
        ax1.set(ylabel="position divergence (m)", title=f"Fidelity: {a.header.plant} vs {b.header.plant}, same seed")
        ax1.grid(alpha=0.3)
        ax1.legend(fontsize=8)
        sa, sb = a.speed[:K].mean(axis=1), b.speed[:K].mean(axis=1)
        ax2.plot(a.t[:K], sa, lw=2.2, label=a.header.plant)
        over = coinciding([sa, sb])[1]
        note = f" (on top of {a.header.plant}: max difference {over[1]:.2g} m/s)" if over is not None else ""
        ax2.plot(b.t[:K], sb, "--", lw=1.4, label=b.header.plant + note)
        ax2.set(xlabel="time (s)", ylabel="mean UAV speed (m/s)")
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
        made["fidelity"] = _save(fig, out, "fidelity", about)[0]
    return made
