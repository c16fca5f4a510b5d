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
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple
from urllib.parse import quote

from ..core.metrics import claim_word
from ..files import atomic_write
from ..sim.results import RunData
from ..sim.summary import percent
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
    ("mean_state_error_after_10s_m", "mean full-state error after 10 s (m, m/s)"),
    ("nees_mean", "mean NEES (4 if consistent)"),
    ("nees_verdict", "covariance verdict"),
    ("min_pair_distance_m", "min pair distance (m)"),
    ("min_pair_distance_time_s", "... at time (s)"),
    ("min_pair", "... pair"),
    ("max_pairs_within_r", "most pairs within r at once"),
    ("max_initial_link_distance_m", "max initial-link distance (m)"),
    ("max_initial_links_beyond_R", "most initial links beyond R at once"),
    ("min_lambda2", "min lambda_2"),
    ("min_links", "min links"),
    ("mean_centre_target_distance_m", "mean centre-target distance (m)"),
    ("saturated_fraction", "saturated input fraction"),
    ("safety_active_fraction", "safety filter active fraction"),
    ("safety_unresolved_fraction", "... no command kept every barrier"),
    ("message_delivery_ratio", "messages delivered"),
    ("mean_message_age_ticks", "mean message age (ticks)"),
    ("uavs_failed", "UAVs failed"),
    ("min_distance_to_failed_m", "closest approach to a failed UAV (m)"),
    ("detection_ratio", "target detections"),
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


def _nees_verdict(m: dict) -> str:
    """The run's NEES and its verdict (from the summary's nees_* keys) as a sentence."""
    v, se, band, verdict = (m.get(k) for k in ("nees_mean", "nees_stderr", "nees_band", "nees_verdict"))
    if not isinstance(v, float) or not math.isfinite(v):
        return "n/a"
    kcf = m.get("estimator", "kcf") == "kcf"
    why = {
        "pessimistic": "the covariance overstates the error, and its 2-sigma ellipses are wider than the errors"
        + (
            " (the KCF's M_i is each UAV's local posterior, which the consensus step does not shrink although it "
            "makes the estimate better)"
            if kcf
            else " (with process noise Q above the target's true acceleration noise every filter is)"
        ),
        "optimistic": "the errors are larger than the covariance says, and its 2-sigma ellipses too narrow",
        "consistent": "the covariance matches the errors",
        "unknown": "the NEES varies too much over the run for the test to tell",
    }.get(str(verdict), "")
    band_s = f"; a consistent filter's team average lies in {band[0]:.2g}-{band[1]:.2g} at 95 %" if band else ""
    se_s = f" +- {se:.2g}" if isinstance(se, float) and math.isfinite(se) else ""
    return f"{v:.2g}{se_s}: {verdict} ({why}){band_s}"


def _each(values: list[Any], runs: list[RunData], fmt: str = "g", unit: str = " m") -> str:
    """One value for every run (``50 m``), or each run's with its label where they differ."""
    text = [format(v, fmt) + unit if isinstance(v, (int, float)) else "n/a" for v in values]
    if len(set(text)) == 1:
        return text[0]
    return ", ".join(f"{t} ({html.escape(label(r, runs))})" for t, r in zip(text, runs))


def metric_notes(metrics: list[dict], runs: list[RunData]) -> dict[str, str]:
    """A sentence for each metric of the table that needs reading (HTML-safe
    text); a constant that differs between the runs (r, R, sigma_0, G_0's
    size) is given for each, with its label."""
    sig = [m.get("convergence_threshold_m") for m in metrics]
    s0 = _each(sig, runs)
    three = _each([3 * x if isinstance(x, (int, float)) else None for x in sig], runs)
    r_, R_ = _each([r.header.r for r in runs], runs), _each([r.header.R for r in runs], runs)
    g0 = _each([r.header.initial_i.size for r in runs], runs, "d", "")
    verdicts = [_nees_verdict(x) for x in metrics]
    nees = (
        verdicts[0]
        if len(runs) == 1
        else "; ".join(f"{html.escape(label(r, runs))}: {v}" for r, v in zip(runs, verdicts))
    )
    return {
        "mean_error_after_10s_m": "Distance between each UAV's estimate and the true target, averaged over UAVs and "
        f"over t >= 10 s; the bounded-error claim asks for less than 3 sigma_0 = {three}.",
        "final_mean_error_m": "The same at the last tick.",
        "convergence_time_s": f"First time after which the mean error stays below sigma_0 = {s0}.",
        "rms_mean_error_after_convergence_m": "Root mean square of the mean error from the convergence time on.",
        "nees_mean": "Normalised estimation error squared of the 4-state estimate, (x - x_hat)' M^-1 (x - x_hat), "
        f"averaged over UAVs and t >= 10 s (n/a for a shorter run): 4 for a filter whose covariance matches its "
        f"errors. Here {nees}.",
        "mean_state_error_after_10s_m": "The paper's own metric (Figs. 4 and 8): the norm of the whole state error "
        "eta_i = x_hat_i - x (position and velocity, in m and m/s together), averaged over UAVs and t >= 10 s.",
        "nees_verdict": "consistent if the mean NEES is within 1.96 standard errors of 4 (the standard error from "
        "the series' autocorrelation time); pessimistic below, optimistic above.",
        "safety_active_fraction": "Fraction of UAV-ticks at which the safety filter changed the controller's command.",
        "safety_unresolved_fraction": "Fraction of UAV-ticks at which none of the commands the safety filter tried "
        "kept every barrier (r and R, over its horizon): it flew the least bad one, with no guarantee.",
        "message_delivery_ratio": "Fraction of the messages sent over links that arrived (1 on a perfect network).",
        "mean_message_age_ticks": "Mean age of the neighbour information used, in ticks (0: all fresh): each tick's "
        "mean over the messages it used, averaged over the ticks.",
        "min_distance_to_failed_m": "How close a live UAV came to a failed one, which flies on, silent, outside "
        f"the communication graph (the min pair distance does not count it); below r = {r_} it flew into it.",
        "detection_ratio": "Fraction of UAV-ticks at which the UAV measured the target (1: every UAV, every tick).",
        "min_pair_distance_m": f"How close two UAVs came; the collision claim needs more than r = {r_}.",
        "max_pairs_within_r": f"How far the collision claim failed: the most pairs of UAVs at most r = {r_} apart "
        "at one tick (the min pair distance is the worst pair only).",
        "max_initial_links_beyond_R": f"How far the link claim failed: the most links of t = 0 longer than R = {R_} "
        "at one tick, of the initial links.",
        "max_initial_link_distance_m": f"Longest distance between two UAVs linked at t = 0; below R = {R_} "
        "every initial link is kept.",
        "min_lambda2": "Smallest algebraic connectivity of the communication graph: above 0 the team stayed "
        "connected, and larger means better connected.",
        "min_links": f"Fewest links of the communication graph at any tick (G_0 has {g0}).",
        "mean_centre_target_distance_m": "Mean distance of the team's centre from the target; the group-follows "
        f"claim asks for less than R = {R_} after 10 s.",
        "saturated_fraction": "Fraction of UAV-ticks at which an acceleration or turn-rate limit clipped the command.",
        "wall_time_s": "Wall-clock time of the loop that wrote the log (its recorders included).",
    }


class _Condition(NamedTuple):
    """One of Proposition 3's conditions as the summary states it: its label,
    the summary key that has it, the numbers shown, and whether it holds (None:
    the key is the condition's flag)."""

    label: str
    key: str
    shown: Callable[[dict], str]
    holds: Callable[[dict], bool] | None = None


_CONDITIONS: list[_Condition] = [
    _Condition(
        "initial energy below the bound, H(x0, v0) < c*",
        "guarantee_energy_ok",
        lambda m: f"{m['guarantee_energy_initial']:.4g} vs {m['guarantee_energy_bound']:.4g}",
    ),
    _Condition("complete initial graph G_0", "guarantee_initial_graph_complete", lambda m: ""),
    _Condition("bounded noise (Proposition 1's, which bounds b')", "guarantee_bounded_noise", lambda m: ""),
    _Condition(
        "feedback gain b > 2 b' (b' the largest ||C eta_i||)",
        "guarantee_b_ok",
        lambda m: f"b = {m['guarantee_b']:.3g}, b' = {m.get('guarantee_b_prime', float('nan')):.3g}",
    ),
    _Condition(
        "inputs never saturated (Eq. 13)", "guarantee_unsaturated", lambda m: f"{percent(m['saturated_fraction'])} %"
    ),
    _Condition(
        "speed limits never cut a short (Eq. 13)",
        "guarantee_speed_limited_fraction",
        lambda m: f"{percent(m['guarantee_speed_limited_fraction'])} %",
        lambda m: m["guarantee_speed_limited_fraction"] == 0,
    ),
    _Condition(
        "the paper's controller, unfiltered, on time",
        "guarantee_paper_controller",
        lambda m: f"{m['controller']}, safety {m['safety']}",
    ),
    _Condition("a perfect network and sensors", "guarantee_perfect_network", lambda m: ""),
    _Condition("the ideal airframe of Eq. (10), no wind", "guarantee_ideal_airframe", lambda m: ""),
    _Condition(
        "target within the UAVs' speed range",
        "guarantee_target_slower_fraction",
        lambda m: (
            f"slower {percent(m['guarantee_target_slower_fraction'])} %, "
            f"faster {percent(m['guarantee_target_faster_fraction'])} % of the run"
        ),
        lambda m: m["guarantee_target_slower_fraction"] == 0 and m.get("guarantee_target_faster_fraction") == 0,
    ),
]


def _guarantee_table(runs: list[RunData], metrics: list[dict]) -> str:
    """Proposition 3's conditions per run (HTML), with each run's verdict below."""
    if not all("guarantee_verdict" in m for m in metrics):
        return ""
    head = "<tr><th>condition</th>" + "".join(f"<th>{html.escape(label(r, runs))}</th>" for r in runs) + "</tr>"
    rows = []
    for name, key, shown, holds in _CONDITIONS:
        if not any(key in m for m in metrics):  # (a log older than the condition)
            continue
        cells = []
        for m in metrics:
            if key not in m:  # (this run's log or summary lacks the condition: not judged)
                cells.append("<td>n/a</td>")
                continue
            ok = holds(m) if holds is not None else bool(m[key])
            try:
                value = shown(m)
            except (KeyError, TypeError, ValueError):
                value = ""
            cells.append(f"<td class={'pass' if ok else 'fail'}>{'holds' if ok else 'FAILS'} {html.escape(value)}</td>")
        rows.append(f"<tr><td>{html.escape(name)}</td>{''.join(cells)}</tr>")
    verdicts = "".join(
        f"<li><b>{html.escape(label(r, runs))}</b>: {html.escape(str(m['guarantee_verdict']))}</li>"
        for r, m in zip(runs, metrics)
    )
    return (
        "<h2>Where the paper's guarantee holds (Proposition 3)</h2>"
        "<p>The conditions under which the paper proves that the initial links are kept and no two UAVs come "
        "closer than r, checked on this run. The claims above can hold without them; without them nothing "
        "guarantees they will.</p>"
        f"<table>{head}{''.join(rows)}</table><ul>{verdicts}</ul>"
    )


def _estimator_table(runs: list[RunData], metrics: list[dict]) -> str:
    """Each run's estimator and its shadows on the same measurements (HTML)."""
    parts = []
    for r, m in zip(runs, metrics):
        methods = [("", r.header.estimator + " (flew the team)")] + [
            (f"shadow_{x}_", f"{x} (shadow)") for x in r.header.shadows
        ]
        if len(methods) == 1:
            continue
        ref = m.get("shadow_centralized_mean_error_after_10s_m") if "centralized" in r.header.shadows else None
        if r.header.estimator == "centralized":
            ref = m.get("mean_error_after_10s_m")
        rows = []
        for prefix, name in methods:
            err = m.get(f"{prefix}mean_error_after_10s_m")
            ratio = err / ref if isinstance(err, float) and isinstance(ref, float) and ref > 0 else None
            rows.append(
                f"<tr><td>{html.escape(name)}</td><td class=num>{_fmt(err)}</td>"
                f"<td class=num>{_fmt(ratio)}</td>"
                f"<td class=num>{_fmt(m.get(f'{prefix}mean_state_error_after_10s_m'))}</td>"
                f"<td class=num>{_fmt(m.get(f'{prefix}nees_mean'))}</td>"
                f"<td>{_fmt(m.get(f'{prefix}nees_verdict'))}</td></tr>"
            )
        parts.append(
            f"<h3>{html.escape(label(r, runs))}</h3><table><tr><th>estimator</th><th>mean error after 10 s (m)</th>"
            "<th>ratio to centralized</th><th>full-state error (m, m/s)</th><th>mean NEES</th><th>covariance</th></tr>"
            + "".join(rows)
            + "</table>"
        )
    if not parts:
        return ""
    return (
        "<h2>Estimators on the same measurements</h2><p>Shadow estimators (<code>estimation.shadow</code>) run on "
        "the measurements of the run without feeding the controller. The centralized filter fuses every UAV's "
        "measurement: the optimal reference, not a distributed method.</p>" + "".join(parts)
    )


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
    # a link's path, relative and percent-encoded (a "#" or "?" in a directory's name is not a fragment or query)
    rel = lambda p: html.escape(quote(Path(os.path.relpath(p, out)).as_posix()), quote=True)  # noqa: E731
    head = (
        "<tr><th>metric</th>"
        + "".join(f"<th>{html.escape(label(r, runs))}</th>" for r in runs)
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
            css = "na" if holds is None else "pass" if holds else "fail"
            marks.append(f"<td class={css}>{claim_word(holds).upper()}</td>")
        claim_rows.append(f"<tr><td>{html.escape(c['claim'])}</td>{''.join(marks)}</tr>")
    claims_head = "<tr><th>claim</th>" + "".join(f"<th>{html.escape(label(r, runs))}</th>" for r in runs) + "</tr>"
    prov, stills = [], []
    for r in runs:
        h = r.header
        links, still = _recordings(r, rel)
        prov.append(
            f"<li><b>{html.escape(label(r, runs))}</b>: log <code>{html.escape(str(r.path))}</code>, scenario file "
            f"<code>{html.escape(h.scenario_file)}</code>, {r.n} UAVs, T = {h.T:g} s, "
            f"estimator {html.escape(h.estimator)}, controller {html.escape(h.controller)}, "
            f"safety {html.escape(h.safety)}, "
            f"versions: {html.escape(', '.join(f'{k} {v}' for k, v in h.versions.items()))}"
            + (f"<br>recordings: {links}" if links else "")
            + "</li>"
        )
        if still is not None:
            stills.append(
                f"<figure><img src='{rel(still)}' alt='last video frame'>"
                f"<figcaption>{html.escape(label(r, runs))}: last frame of "
                f"<a href='{rel(still.with_suffix('.mp4'))}'>run.mp4</a></figcaption></figure>"
            )
    sections = []
    if comparison:
        sections.append(("Comparison", list(comparison.items())))
    for r, figs in zip(runs, figures):
        sections.append((f"Figures: {label(r, runs)}", list(figs.items())))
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
    # the scenario text of each run, once for runs that share it
    texts: dict[str, list[RunData]] = {}
    for r in runs:
        texts.setdefault(r.header.scenario_toml, []).append(r)
    scen_html = "".join(
        f"<h2>Scenario ({html.escape(', '.join(label(r, runs) for r in rs))})</h2><pre>{html.escape(t)}</pre>"
        for t, rs in texts.items()
    )
    page = f"""<!doctype html><html lang="en"><head><meta charset="utf-8"><title>mjtrack report</title>
<link rel="icon" href="data:,">
<style>body{{font-family:sans-serif;max-width:1200px;margin:1em auto;padding:0 1em}}
table{{border-collapse:collapse;margin:0.5em 0}}
td,th{{border:1px solid #ccc;padding:3px 8px;font-size:13px;vertical-align:top;text-align:left}}
td.num{{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}}td.note{{color:#444;max-width:34em}}
.pass{{background:#d8f5d8}}.fail{{background:#f8d0d0}}.na{{background:#eeeeee}}
.grid{{display:grid;grid-template-columns:repeat(2,minmax(0,1fr));gap:14px;align-items:start}}
figure{{margin:0}}figure img{{display:block;width:100%;height:360px;object-fit:contain;border:1px solid #ddd}}
figcaption{{font-size:13px;text-align:center;padding:2px}}pre{{background:#f4f4f4;padding:8px;font-size:12px}}
</style></head><body><h1>mjtrack run report</h1><ul>{"".join(prov)}</ul>
<h2>The paper's claims, as this tool tests them</h2>
<p>The first two are Proposition 3's own statements (every initial link within R, no pair closer than
r, over the whole run). The other two use thresholds the paper does not give: for Propositions 1-2's
bounded error, the mean error after 10 s below 3 sigma_0; for Proposition 4, the group centre after
10 s within R of the target.</p>
<table>{claims_head}{"".join(claim_rows)}</table>
<h2>Metrics</h2><table>{head}{"".join(rows)}</table>
<p>All metrics: <a href="metrics.json">metrics.json</a>.</p>
{_guarantee_table(runs, metrics)}
{_estimator_table(runs, metrics)}
{"".join(fig_html)}
{scen_html}</body></html>"""
    return atomic_write(out / "report.html", page)
