"""``report.html``: one page per analysis, with the paper's claims, the
metrics side by side for several runs (each with a sentence saying how to
read it), links to the run's recordings, the figures and the scenario.

The page is self-contained apart from the images and links beside it
(relative paths): no scripts, no external resources.
"""

from __future__ import annotations

import html
import math
import os
from pathlib import Path
from typing import Any

from ..files import atomic_write
from ..sim.results import RunData
from .figures import label

__all__ = ["write_report", "RECORDINGS", "metric_notes"]

#: Files beside a log that the report links to, with what each is.
RECORDINGS = (
    ("run.mp4", "video"),
    ("run.png", "last video frame"),
    ("run.mcap", "log (Foxglove)"),
    ("run.rrd", "recording (Rerun)"),
    ("summary.json", "summary"),
    ("scenario.toml", "scenario"),
)

_SHOWN = [
    ("mean_error_after_10s_m", "mean error after 10 s (m)"),
    ("final_mean_error_m", "final mean error (m)"),
    ("convergence_time_s", "convergence time (s)"),
    ("rms_mean_error_after_convergence_m", "RMS mean error after convergence (m)"),
    ("nees_mean", "mean NEES (4 if consistent)"),
    ("min_pair_distance_m", "min pair distance (m)"),
    ("min_pair_distance_time_s", "... at time (s)"),
    ("min_pair", "... pair"),
    ("max_initial_link_distance_m", "max initial-link distance (m)"),
    ("min_lambda2", "min lambda_2"),
    ("min_links", "min links"),
    ("mean_centre_target_distance_m", "mean centre-target distance (m)"),
    ("saturated_fraction", "saturated input fraction"),
    ("sim_time_s", "simulated (s)"),
    ("wall_time_s", "wall time of the loop (s)"),
    ("completed", "log complete"),
]


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return "n/a" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "-".join(str(x) for x in v)
    return html.escape(str(v))


def _nees_verdict(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if v < 3.5:
        return (
            f"{v:.2g}, below 4: pessimistic (the covariance overstates the error; each UAV's M is its "
            "local posterior, which the consensus step does not shrink although it makes the estimate better)"
        )
    if v > 4.5:
        return f"{v:.2g}, above 4: overconfident (the errors are larger than the covariance says)"
    return f"{v:.2g}, close to 4: consistent"


def metric_notes(metrics: list[dict], runs: list[RunData]) -> dict[str, str]:
    """A sentence for each metric of the table that needs reading (HTML-safe text)."""
    m, h = metrics[0], runs[0].header
    sigma0 = m.get("convergence_threshold_m")
    s0 = f"{sigma0:g} m" if isinstance(sigma0, (int, float)) else "sigma_0"
    three = f"{3 * sigma0:g} m" if isinstance(sigma0, (int, float)) else "3 sigma_0"
    nees = "; ".join(_nees_verdict(x.get("nees_mean")) for x in metrics)
    return {
        "mean_error_after_10s_m": "Distance between each UAV's estimate and the true target, averaged over UAVs and "
        f"over t >= 10 s; the bounded-error claim asks for less than 3 sigma_0 = {three}.",
        "final_mean_error_m": "The same at the last tick.",
        "convergence_time_s": f"First time after which the mean error stays below sigma_0 = {s0}.",
        "rms_mean_error_after_convergence_m": "Root mean square of the mean error from the convergence time on.",
        "nees_mean": "Normalised estimation error squared of the 4-state estimate, (x - x_hat)' M^-1 (x - x_hat), "
        f"averaged over UAVs and ticks: 4 for a filter whose covariance matches its errors. Here {nees}.",
        "min_pair_distance_m": f"How close two UAVs came; the collision claim needs more than r = {h.r:g} m.",
        "max_initial_link_distance_m": f"Longest distance between two UAVs linked at t = 0; below R = {h.R:g} m "
        "every initial link is kept.",
        "min_lambda2": "Smallest algebraic connectivity of the communication graph: above 0 the team stayed "
        "connected, and larger means better connected.",
        "min_links": f"Fewest links of the communication graph at any tick (G_0 has {h.initial_i.size}).",
        "mean_centre_target_distance_m": "Mean distance of the team's centre from the target; the group-follows "
        f"claim asks for less than R = {h.R:g} m after 10 s.",
        "saturated_fraction": "Fraction of UAV-ticks at which an acceleration or turn-rate limit clipped the command.",
        "wall_time_s": "Wall-clock time of the loop that wrote the log (its recorders included).",
    }


def _recordings(run: RunData, rel) -> tuple[str, Path | None]:
    """Links to the recordings beside the run's log, and its still (if any)."""
    if run.path is None:
        return "", None
    d = Path(run.path).parent
    links = [
        f"<a href='{rel(d / name)}'>{html.escape(name)}</a> ({what})"
        for name, what in RECORDINGS
        if (d / name).is_file()
    ]
    still = d / "run.png"
    return ", ".join(links), still if still.is_file() else None


def write_report(
    runs: list[RunData], metrics: list[dict], figures: list[dict[str, Path]], comparison: dict, out: Path
) -> Path:
    """``report.html``: scenario, seed, versions, the paper's claims, the
    metrics (side by side for several runs, with how to read them), links to
    the recordings, the figures and the scenario."""
    rel = lambda p: html.escape(os.path.relpath(p, out), quote=True)  # noqa: E731
    head = (
        "<tr><th>metric</th>"
        + "".join(f"<th>{html.escape(label(r))}</th>" for r in runs)
        + "<th>how to read it</th></tr>"
    )
    notes = metric_notes(metrics, runs)
    rows = [
        f"<tr><td>{name}</td>"
        + "".join(f"<td class=num>{_fmt(m.get(key))}</td>" for m in metrics)
        + f"<td class=note>{html.escape(notes.get(key, ''))}</td></tr>"
        for key, name in _SHOWN
    ]
    claim_rows = []
    for k, c in metrics[0]["claims"].items():
        marks = []
        for m in metrics:
            holds = m["claims"].get(k, {}).get("holds")
            marks.append(f"<td class={'pass' if holds else 'fail'}>{'PASS' if holds else 'FAIL'}</td>")
        claim_rows.append(f"<tr><td>{html.escape(c['claim'])}</td>{''.join(marks)}</tr>")
    claims_head = "<tr><th>claim</th>" + "".join(f"<th>{html.escape(label(r))}</th>" for r in runs) + "</tr>"
    prov, stills = [], []
    for r in runs:
        h = r.header
        links, still = _recordings(r, rel)
        prov.append(
            f"<li><b>{html.escape(label(r))}</b>: log <code>{html.escape(str(r.path))}</code>, scenario file "
            f"<code>{html.escape(h.scenario_file)}</code>, {r.n} UAVs, T = {h.T:g} s, "
            f"versions: {html.escape(', '.join(f'{k} {v}' for k, v in h.versions.items()))}"
            + (f"<br>recordings: {links}" if links else "")
            + "</li>"
        )
        if still is not None:
            stills.append(
                f"<figure><img src='{rel(still)}' alt='last video frame'>"
                f"<figcaption>{html.escape(label(r))}: last frame of "
                f"<a href='{rel(still.with_suffix('.mp4'))}'>run.mp4</a></figcaption></figure>"
            )
    sections = []
    if comparison:
        sections.append(("Comparison", list(comparison.items())))
    for r, figs in zip(runs, figures):
        sections.append((f"Figures: {label(r)}", list(figs.items())))
    fig_html = []
    for title, items in sections:
        cells = "".join(
            f"<figure><img src='{rel(p)}' alt='{html.escape(name)}'>"
            f"<figcaption>{html.escape(name)}</figcaption></figure>"
            for name, p in items
        )
        fig_html.append(f"<h2>{html.escape(title)}</h2><div class=grid>{cells}</div>")
    if stills:
        fig_html.insert(0, f"<h2>Video</h2><div class=grid>{''.join(stills)}</div>")
    scen = html.escape(runs[0].header.scenario_toml)
    page = f"""<!doctype html><html lang="en"><head><meta charset="utf-8"><title>mjtrack report</title>
<link rel="icon" href="data:,">
<style>body{{font-family:sans-serif;max-width:1200px;margin:1em auto;padding:0 1em}}
table{{border-collapse:collapse;margin:0.5em 0}}
td,th{{border:1px solid #ccc;padding:3px 8px;font-size:13px;vertical-align:top;text-align:left}}
td.num{{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}}td.note{{color:#444;max-width:34em}}
.pass{{background:#d8f5d8}}.fail{{background:#f8d0d0}}
.grid{{display:grid;grid-template-columns:repeat(2,minmax(0,1fr));gap:14px;align-items:start}}
figure{{margin:0}}figure img{{display:block;width:100%;height:360px;object-fit:contain;border:1px solid #ddd}}
figcaption{{font-size:13px;text-align:center;padding:2px}}pre{{background:#f4f4f4;padding:8px;font-size:12px}}
</style></head><body><h1>mjtrack run report</h1><ul>{"".join(prov)}</ul>
<h2>The paper's claims</h2><table>{claims_head}{"".join(claim_rows)}</table>
<h2>Metrics</h2><table>{head}{"".join(rows)}</table>
<p>All metrics: <a href="metrics.json">metrics.json</a>.</p>
{"".join(fig_html)}
<h2>Scenario ({html.escape(label(runs[0]))})</h2><pre>{scen}</pre></body></html>"""
    return atomic_write(out / "report.html", page)
