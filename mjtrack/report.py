"""Figures, the one-page report and table export for logged runs.

The paper's four figures for any run (Zhou et al. 2020, Figs. 5-8 for
Example 2): trajectories of the target, the UAVs and the group centre;
inter-UAV distances over time with the initially linked pairs dashed and
R and r marked; the target's true and estimated trajectories; the mean
estimation error. Plus lambda_2 and the link count over time, and, for
several runs, overlaid error curves and (same scenario, two plants) a
fidelity figure. Every figure is written as PNG and SVG.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

import numpy as np

from .analysis import RunLog
from .scene import uav_colours

__all__ = ["run_figures", "comparison_figures", "write_report", "export_tables", "FIGURES"]

FIGURES = ("trajectories", "distances", "estimates", "error", "connectivity")
_MAX_PAIRS = 120  # beyond this many pairs, distances shows initial links' envelope and the closest pair


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: Path, name: str) -> list[Path]:
    plt = _plt()
    paths = []
    for ext in ("png", "svg"):
        p = out / f"{name}.{ext}"
        tmp = out / f"{name}.partial.{ext}"
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, p)
        paths.append(p)
    plt.close(fig)
    return paths


def _title(run: RunLog) -> str:
    md = run.header.metadata
    return f"{md['scenario']} (seed {md['seed']}, {md['plant']})"


def run_figures(run: RunLog, out: Path) -> dict[str, Path]:
    """The five per-run figures into ``out``; returns name -> PNG path."""
    plt = _plt()
    out.mkdir(parents=True, exist_ok=True)
    cols = uav_colours(run.n)
    h = run.header
    t, q, tg = run.t, run.q, run.target
    made = {}

    # Fig. 5: trajectories.
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    ax.plot(tg[:, 0], tg[:, 1], color="red", lw=2.2, label="target")
    for i in range(run.n):
        ax.plot(q[:, i, 0], q[:, i, 1], color=cols[i], lw=1.0, label=f"UAV {i}" if run.n <= 12 else None)
        ax.plot(*q[0, i], "o", color=cols[i], ms=4)
    c = q.mean(axis=1)
    ax.plot(c[:, 0], c[:, 1], "k--", lw=1.4, label="group centre")
    ax.plot(*tg[0, :2], "s", color="red", ms=6)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Trajectories: {_title(run)}  (markers: t = 0)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    made["trajectories"] = _save(fig, out, "trajectories")[0]

    # Fig. 6: inter-UAV distances.
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    a, b = np.triu_indices(run.n, 1)
    init = set(zip(h.initial_i.tolist(), h.initial_j.tolist()))
    is_init = np.array([(x, y) in init for x, y in zip(a, b)], bool)
    if a.size <= _MAX_PAIRS:
        d = np.linalg.norm(q[:, a] - q[:, b], axis=2)          # (K, P)
        for p in range(a.size):
            ax.plot(t, d[:, p], ls="--" if is_init[p] else "-", lw=1.0 if is_init[p] else 0.6,
                    alpha=1.0 if is_init[p] else 0.5, color=cols[a[p]])
        ax.plot([], [], "k--", lw=1, label="initially linked pairs")
        ax.plot([], [], "k-", lw=0.6, alpha=0.5, label="other pairs")
    else:
        d = np.linalg.norm(q[:, h.initial_i] - q[:, h.initial_j], axis=2)
        ax.fill_between(t, d.min(axis=1), d.max(axis=1), color="tab:blue", alpha=0.3,
                        label="initially linked pairs (min-max)")
    ax.plot(t, run.min_pair_distance, color="k", lw=1.5, label="closest pair")
    ax.axhline(h.R, color="tab:blue", lw=1.2, label=f"R = {h.R:g} m")
    ax.axhline(h.r, color="red", lw=1.2, label=f"r = {h.r:g} m")
    ax.set(xlabel="time (s)", ylabel="distance (m)", title=f"Inter-UAV distances: {_title(run)}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    made["distances"] = _save(fig, out, "distances")[0]

    # Fig. 7: target and estimated trajectories.
    fig, ax = plt.subplots(figsize=(7, 6), constrained_layout=True)
    for i in range(run.n):
        ax.plot(run.x_hat[:, i, 0], run.x_hat[:, i, 1], color=cols[i], lw=0.8, alpha=0.8,
                label=f"estimate of UAV {i}" if run.n <= 12 else None)
    ax.plot(tg[:, 0], tg[:, 1], color="red", lw=2.0, label="target (true)")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=f"Target and estimated trajectories: {_title(run)}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    made["estimates"] = _save(fig, out, "estimates")[0]

    # Fig. 8: estimation error.
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    if "error" in run.arrays and run.n <= 64:
        for i in range(run.n):
            ax.plot(t, run.error[:, i], color=cols[i], lw=0.6, alpha=0.5)
        ax.plot([], [], color="grey", lw=0.6, label="per UAV")
    ax.plot(t, run.mean_error, color="k", lw=1.6, label="mean over UAVs")
    ax.set(xlabel="time (s)", ylabel="estimation error ||q_xi - q_hat_i|| (m)",
           title=f"Estimation error: {_title(run)}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    made["error"] = _save(fig, out, "error")[0]

    # lambda_2 and link count.
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    ok = ~np.isnan(run.lambda2)
    ax.plot(t[ok], run.lambda2[ok], color="tab:purple", lw=1.4, label="lambda_2")
    ax.set(xlabel="time (s)", ylabel="algebraic connectivity lambda_2", title=f"Connectivity: {_title(run)}")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.step(t, run.n_links, where="post", color="tab:green", lw=1.2, label="links")
    ax2.set_ylabel("number of links")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="lower right")
    made["connectivity"] = _save(fig, out, "connectivity")[0]
    return made


def _label(run: RunLog) -> str:
    md = run.header.metadata
    return f"{md['scenario']} / {md['plant']} / seed {md['seed']}"


def comparison_figures(runs: list[RunLog], out: Path) -> dict[str, Path]:
    """Overlaid mean-error curves; with the same scenario and seed on different
    plants, a fidelity figure (UAV position divergence between the runs)."""
    plt = _plt()
    made = {}
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    for r in runs:
        ax.plot(r.t, r.mean_error, lw=1.3, label=_label(r))
    ax.set(xlabel="time (s)", ylabel="mean estimation error (m)", title="Mean estimation error, all runs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    made["comparison_error"] = _save(fig, out, "comparison_error")[0]
    same = [r for r in runs if r.header.scenario_toml == runs[0].header.scenario_toml
            and r.header.metadata["seed"] == runs[0].header.metadata["seed"]]
    plants = {r.header.metadata["plant"] for r in same}
    if len(same) >= 2 and len(plants) >= 2 and "q" in same[0].arrays:
        a, b = same[0], next(r for r in same if r.header.metadata["plant"] != same[0].header.metadata["plant"])
        K = min(a.t.size, b.t.size)
        div = np.linalg.norm(a.q[:K] - b.q[:K], axis=2)
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
        ax1.plot(a.t[:K], div.max(axis=1), color="k", lw=1.3, label="max over UAVs")
        ax1.plot(a.t[:K], div.mean(axis=1), color="tab:blue", lw=1.0, label="mean over UAVs")
        ax1.set(ylabel="position divergence (m)",
                title=f"Fidelity: {a.header.metadata['plant']} vs {b.header.metadata['plant']}, same seed")
        ax1.grid(alpha=0.3)
        ax1.legend(fontsize=8)
        ax2.plot(a.t[:K], a.speed[:K].mean(axis=1), label=f"{a.header.metadata['plant']}")
        ax2.plot(b.t[:K], b.speed[:K].mean(axis=1), "--", label=f"{b.header.metadata['plant']}")
        ax2.set(xlabel="time (s)", ylabel="mean UAV speed (m/s)")
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
        made["fidelity"] = _save(fig, out, "fidelity")[0]
    return made


_SHOWN = [("mean_error_after_10s_m", "mean error after 10 s (m)"), ("final_mean_error_m", "final mean error (m)"),
          ("convergence_time_s", "convergence time (s)"),
          ("rms_mean_error_after_convergence_m", "RMS mean error after convergence (m)"),
          ("nees_mean", "mean NEES (4 if consistent)"), ("min_pair_distance_m", "min pair distance (m)"),
          ("min_pair_distance_time_s", "... at time (s)"), ("min_pair", "... pair"),
          ("max_initial_link_distance_m", "max initial-link distance (m)"), ("min_lambda2", "min lambda_2"),
          ("min_links", "min links"), ("mean_center_target_distance_m", "mean centre-target distance (m)"),
          ("saturated_fraction", "saturated input fraction"), ("sim_time_s", "simulated (s)"),
          ("wall_time_s", "wall time (s)"), ("completed", "log complete")]


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return html.escape(str(v))


def write_report(runs: list[RunLog], metrics: list[dict], figures: list[dict[str, Path]], comparison: dict,
                 out: Path) -> Path:
    """``report.html``: scenario, seed, versions, the paper's claims, the
    metrics (side by side for several runs) and the figures."""
    rel = lambda p: html.escape(os.path.relpath(p, out))  # noqa: E731
    head = ["<th></th>"] + [f"<th>{html.escape(_label(r))}</th>" for r in runs]
    rows = []
    for key, name in _SHOWN:
        rows.append(f"<tr><td>{name}</td>" + "".join(f"<td>{_fmt(m.get(key))}</td>" for m in metrics) + "</tr>")
    claim_rows = []
    for k, c in metrics[0]["claims"].items():
        claim_rows.append(f"<tr><td>{html.escape(c['claim'])}</td>" + "".join(
            f"<td class={'pass' if m['claims'][k]['holds'] else 'fail'}>"
            f"{'PASS' if m['claims'][k]['holds'] else 'FAIL'}</td>" for m in metrics) + "</tr>")
    prov = []
    for r, m in zip(runs, metrics):
        md = r.header.metadata
        vers = json.loads(md["versions"])
        prov.append(f"<li><b>{html.escape(_label(r))}</b>: log <code>{html.escape(str(r.path))}</code>, scenario file "
                    f"<code>{html.escape(md['scenario_file'])}</code>, {r.n} UAVs, T = {r.header.T:g} s, "
                    f"versions: {html.escape(', '.join(f'{k} {v}' for k, v in vers.items()))}</li>")
    imgs = []
    for name, p in comparison.items():
        imgs.append(f"<figure><img src='{rel(p)}'><figcaption>{name}</figcaption></figure>")
    for r, figs in zip(runs, figures):
        for name, p in figs.items():
            imgs.append(f"<figure><img src='{rel(p)}'><figcaption>{html.escape(_label(r))}: {name}"
                        f"</figcaption></figure>")
    scen = html.escape(runs[0].header.scenario_toml)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>mjtrack report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:1em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 8px;font-size:13px}}.pass{{background:#d8f5d8}}.fail{{background:#f8d0d0}}
figure{{display:inline-block;margin:6px;width:48%}}img{{width:100%}}pre{{background:#f4f4f4;padding:8px;font-size:12px}}
</style></head><body><h1>mjtrack run report</h1><ul>{''.join(prov)}</ul>
<h2>The paper's claims</h2><table><tr>{''.join(head)}</tr>{''.join(claim_rows)}</table>
<h2>Metrics</h2><table><tr>{''.join(head)}</tr>{''.join(rows)}</table>
<p>All metrics: <code>metrics.json</code>. Convergence: first time after which the mean error stays below
{_fmt(metrics[0].get('convergence_threshold_m'))} m (sigma_0).</p>
<h2>Figures</h2>{''.join(imgs)}
<h2>Scenario ({html.escape(_label(runs[0]))})</h2><pre>{scen}</pre></body></html>"""
    p = out / "report.html"
    tmp = out / "report.html.partial"
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, p)
    return p


def export_tables(run: RunLog, out: Path, fmt: str) -> list[Path]:
    """uavs, target, team and links tables as CSV or Parquet."""
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"--format: {fmt!r}: choose csv or parquet")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for table in ("uavs", "target", "team", "links"):
        df = run.frame(table)
        p = out / f"{table}.{fmt}"
        tmp = out / f"{table}.partial.{fmt}"
        df.to_csv(tmp, index=False) if fmt == "csv" else df.to_parquet(tmp, index=False)
        os.replace(tmp, p)
        paths.append(p)
    return paths
