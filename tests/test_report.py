"""``report.html`` and the figures: what they say, and the page in a real browser
(Debian's headless Chromium): it loads, every image decodes, no console errors."""

from __future__ import annotations

import json
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES
from system import need

import mjtrack
from mjtrack.analysis import figures as figmod
from mjtrack.analysis.figures import coinciding
from mjtrack.cli import main
from mjtrack.record import Recorders, VideoOptions, VideoRecorder


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 12 s kinematic run with every recording, and one on the MuJoCo plant (same seed)."""
    root = tmp_path_factory.mktemp("rep")
    s = mjtrack.load_scenario(EXAMPLES[0])
    k, m = root / "k", root / "m"
    for d in (k, m):
        d.mkdir()
    video = VideoRecorder(k / "run.mp4", VideoOptions(width=320, height=240, fps=5, camera="topdown"), k / "run.png")
    mjtrack.Simulation(s, "kinematic", duration_s=12.0).run([Recorders(k), video])
    mjtrack.Simulation(s, "mujoco", duration_s=12.0).run([Recorders(m, ("mcap",))])
    return k, m


class _Page(HTMLParser):
    """Tables (rows of cell texts), images and links of a page."""

    def __init__(self):
        super().__init__()
        self.tables, self.imgs, self.links, self._cell = [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "img":
            self.imgs.append(a["src"])
        elif tag == "a":
            self.links.append(a["href"])

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append(self._cell.strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def _analyze(logs, out, capsys):
    assert main(["analyze", *map(str, logs), "--out", str(out), "--no-progress"]) == 0, capsys.readouterr().err
    page = _Page()
    page.feed((out / "report.html").read_text())
    return page


def test_report_rows_links_and_sentences(recorded, tmp_path, capsys):
    k, _ = recorded
    page = _analyze([k / "run.mcap"], tmp_path, capsys)
    claims, metrics, conditions = page.tables  # (no shadow estimators: no estimator table)
    assert all(len(r) == len(claims[0]) == 2 for r in claims)  # no ragged rows
    assert all(len(r) == len(metrics[0]) == 3 for r in metrics)
    rows = {r[0]: r for r in metrics}
    nees = rows["mean NEES (4 if consistent)"]
    assert float(nees[1]) < 3.5 and "pessimistic" in nees[2] and "consensus step does not shrink" in nees[2]
    assert "3 sigma_0 = 30 m" in rows["mean error after 10 s (m)"][2]
    assert "r = 50 m" in rows["min pair distance (m)"][2] and "R = 350 m" in rows["max initial-link distance (m)"][2]
    for name in ("run.mp4", "run.png", "run.mcap", "run.rrd", "summary.json", "scenario.toml"):
        hits = [h for h in page.links if h.endswith(name)]
        if name in ("summary.json", "scenario.toml"):  # only mjtrack run --out writes these
            assert not hits
            continue
        assert hits and (tmp_path / hits[0]).resolve() == (k / name).resolve(), name
    assert any(src.endswith("run.png") for src in page.imgs)
    for src in page.imgs:
        assert (tmp_path / src).is_file(), src


def test_report_links_are_percent_encoded(recorded, tmp_path, capsys):
    """A run directory named with "#", "?", a quote and non-ASCII: every link
    and image is a URL that resolves to the file (a raw "#" made the rest of
    the path a fragment)."""
    import shutil
    from urllib.parse import unquote, urlsplit

    k, _ = recorded
    odd = tmp_path / "it's #1 ?x ✈"
    shutil.copytree(k, odd)
    out = tmp_path / "an"
    page = _analyze([odd / "run.mcap"], out, capsys)
    targets = page.links + page.imgs
    assert any(h.endswith("run.mcap") for h in targets)
    for h in targets:
        parts = urlsplit(h)
        assert not parts.fragment and not parts.query and "#" not in h and "?" not in h, h
        assert (out / unquote(parts.path)).is_file(), h


def _chromium(page: Path, tmp_path: Path) -> tuple[dict, list[str]]:
    """Load ``page`` in headless Chromium; returns (what a check script found
    after the load event, the console messages)."""
    exe = need("chromium")["chromium"]
    probe = page.with_name(page.stem + "_check.html")  # beside it, so relative paths resolve the same
    check = """<script>window.addEventListener('load', () => {
      const imgs = [...document.images];
      const ok = i => i.complete && i.naturalWidth > 0 && i.naturalHeight > 0;
      const bad = imgs.filter(i => !ok(i)).map(i => i.getAttribute('src'));
      document.body.setAttribute('data-check', JSON.stringify({n: imgs.length, bad: bad, title: document.title}));
    });</script>"""
    probe.write_text(page.read_text().replace("</body>", check + "</body>"))
    flags = [
        "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={tmp_path / 'chromium-profile'}", "--enable-logging=stderr", "--v=0",
        "--virtual-time-budget=10000", "--dump-dom",
    ]  # fmt: skip
    out = subprocess.run([exe, *flags, probe.as_uri()], capture_output=True, text=True, timeout=120)
    m = re.search(r'data-check="([^"]*)"', out.stdout)
    assert m, (out.returncode, out.stdout[-2000:], out.stderr[-2000:])
    found = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    console = [line for line in out.stderr.splitlines() if ":CONSOLE" in line]
    return found, console


@pytest.mark.slow
def test_report_in_headless_chromium(recorded, tmp_path, capsys):
    k, m = recorded
    one = tmp_path / "one"
    page = _analyze([k / "run.mcap"], one, capsys)
    found, console = _chromium(one / "report.html", tmp_path)
    assert (
        found == {"n": len(page.imgs), "bad": [], "title": "mjtrack report"} and found["n"] == 8
    )  # 7 figures and the still
    assert console == []
    two = tmp_path / "two"
    page = _analyze([m / "run.mcap", k / "run.mcap"], two, capsys)
    found, console = _chromium(two / "report.html", tmp_path)
    assert found["bad"] == [] and found["n"] == len(page.imgs) == 17 and console == []


@pytest.mark.slow
def test_the_chromium_check_can_fail(tmp_path):
    """The check above sees a missing image, a broken one and a script error."""
    (tmp_path / "broken.png").write_bytes(b"not a png")
    page = tmp_path / "p.html"
    page.write_text(
        "<!doctype html><html><head><title>t</title><link rel='icon' href='data:,'></head><body>"
        "<img src='missing.png'><img src='broken.png'><script>nosuch();</script></body></html>"
    )
    found, console = _chromium(page, tmp_path)
    assert sorted(found["bad"]) == ["broken.png", "missing.png"]
    assert any("nosuch is not defined" in c for c in console)


# -- the figures ------------------------------------------------------------------------------
@pytest.fixture
def captured(monkeypatch):
    """The matplotlib figures run_figures / comparison_figures make, by name (not closed)."""
    made = {}

    def keep(fig, out, name, about):
        made[name] = fig
        return [Path(out) / f"{name}.png"]

    monkeypatch.setattr(figmod, "_save", keep)
    yield made
    import matplotlib.pyplot as plt

    for fig in made.values():
        plt.close(fig)


def _legend(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def test_figures_say_what_they_show(recorded, captured, tmp_path):
    k, _ = recorded
    run = mjtrack.load_run(k / "run.mcap")
    figmod.run_figures(run, tmp_path)
    # connectivity: lambda_2 and the link count on axes of their own
    ax_l, ax_n = captured["connectivity"].axes
    assert ax_l.get_ylabel() == r"$\lambda_2$" and ax_n.get_ylabel() == "number of links"
    assert np.allclose(ax_l.lines[0].get_ydata()[:3], run.lambda2[:3]) and ax_n.lines[0].get_ydata()[0] == 6
    assert ax_l.get_ylim()[1] > np.nanmax(run.lambda2) and ax_n.get_ylim()[1] > np.max(run.n_links)
    # a lambda_2 sampled every 20 ticks (large teams): its last sample holds to the end of the run
    K = run.lambda2.size
    sampled = np.where(np.arange(K) % 20 == 0, run.lambda2, np.nan)
    last = (K - 1) // 20 * 20
    assert last < K - 1
    run.lambda2 = sampled
    figmod.run_figures(run, tmp_path)
    (line,) = [ln for ln in captured["connectivity"].axes[0].lines if ln.get_label() == r"$\lambda_2$"]
    assert line.get_xdata()[-1] == pytest.approx(run.t[-1]) and line.get_ydata()[-1] == sampled[last]
    # distances: pairs named (Example 1 has 6, all initial), no "other pairs", legend off the lines
    fig = captured["distances"]
    ax = fig.axes[0]
    names = _legend(ax)
    assert "UAVs 0-1 (G_0)" in names and not any("other pairs" in x for x in names)
    assert "R = 350 m (range)" in names and "r = 50 m (safety)" in names
    fig.canvas.draw()
    leg, box = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert leg.x0 >= box.x1  # beside the axes, not over the R line
    # error: mathtext label, one legend entry per UAV
    ax = captured["error"].axes[0]
    assert ax.get_ylabel() == r"estimation error $\|q_\xi - \hat{q}_i\|$ (m)"
    assert _legend(ax) == ["UAV 0", "UAV 1", "UAV 2", "UAV 3", "mean over UAVs (kcf)"]
    # the paper's metric: the full-state error, with its own label
    ax = captured["state_error"].axes[0]
    assert "Figs. 4, 8" in ax.get_title() and r"\eta_i" in ax.get_ylabel()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), run.mean_state_error)
    # NEES against the chi-square band of a consistent filter for 4 UAVs: chi2(16) / 4
    ax = captured["nees"].axes[0]
    band = ax.collections[0]  # (fill_between in data units: the band of the team alive at each tick)
    y = band.get_paths()[0].vertices[:, 1]
    lo, hi = y.min(), y.max()
    assert lo == pytest.approx(6.908 / 4, rel=1e-3) and hi == pytest.approx(28.845 / 4, rel=1e-3)


def test_shadow_estimators_and_the_guarantee_in_report_figures_and_cli(tmp_path, captured, capsys):
    """Shadows are drawn beside the primary estimator, tabled with their ratio to
    the centralized filter, and the CLI prints them and Proposition 3's verdict."""
    out = tmp_path / "run"
    args = ["run", str(EXAMPLES[0]), "--plant", "kinematic", "--duration", "15", "--no-rerun", "--no-progress"]
    assert main([*args, "--set", 'estimation.shadow=["centralized","local"]', "--out", str(out)]) == 0
    said = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    for method in ("centralized", "local"):
        e = summary[f"shadow_{method}_mean_error_after_10s_m"]
        assert f"shadow {method:<12} mean error {e:6.2f} m" in said
    assert "estimator kcf, controller paper, safety none" in said
    assert "Proposition 3 does not apply: H(x0, v0) = 3560 >= c* = 2816" in said  # Example 1 (README: guarantees)
    assert all(len(line) <= 100 for line in said.splitlines())
    page = _analyze([out / "run.mcap"], tmp_path / "an", capsys)
    conditions, estimators = page.tables[2], page.tables[3]
    assert conditions[1][0].startswith("initial energy") and conditions[1][1].startswith("FAILS 3560 vs 2816")
    rows = {r[0]: r for r in estimators[1:]}
    assert set(rows) == {"kcf (flew the team)", "centralized (shadow)", "local (shadow)"}
    assert float(rows["centralized (shadow)"][2]) == 1.0
    ratio = summary["mean_error_after_10s_m"] / summary["shadow_centralized_mean_error_after_10s_m"]
    assert float(rows["kcf (flew the team)"][2]) == pytest.approx(ratio, rel=1e-3)
    assert rows["local (shadow)"][5] == summary["shadow_local_nees_verdict"]
    run = mjtrack.load_run(out / "run.mcap")
    for name in ("error", "state_error", "nees"):
        ax = captured[name].axes[0]
        assert {"centralized (shadow)", "local (shadow)"} <= set(_legend(ax)), name
    cen = run.ticks.estimator("centralized")
    shadow_line = next(ln for ln in captured["error"].axes[0].lines if ln.get_label() == "centralized (shadow)")
    np.testing.assert_allclose(shadow_line.get_ydata(), cen.mean_error)


def test_distances_of_a_big_team_say_what_colour_means(captured, tmp_path):
    run = mjtrack.run(EXAMPLES[0].parent / "swarm16_manoeuvring.toml", plant="kinematic", duration_s=3.0)
    figmod.run_figures(run, tmp_path)
    names = _legend(captured["distances"].axes[0])
    assert "colour: the pair's lower-numbered UAV" in names and "other pairs" in names
    # the trajectories of a team too big to name: one collection of every UAV's path, one of the starts
    from matplotlib.collections import LineCollection, PathCollection

    ax = captured["trajectories"].axes[0]
    paths = [c for c in ax.collections if isinstance(c, LineCollection)]
    starts = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(paths) == len(starts) == 1 and len(paths[0].get_segments()) == len(starts[0].get_offsets()) == run.n
    np.testing.assert_array_equal(paths[0].get_segments()[5], run.q[:, 5])
    assert "UAVs (colour: UAV)" in _legend(ax)
    est = [c for c in captured["estimates"].axes[0].collections if isinstance(c, LineCollection)]
    assert len(est) == 1 and len(est[0].get_segments()) == run.n and not est[0].get_rasterized()  # (16: vectors)


def test_coinciding_curves_are_noted(recorded, captured, tmp_path):
    k, m = recorded
    a, b = mjtrack.load_run(k / "run.mcap"), mjtrack.load_run(m / "run.mcap")
    figmod.comparison_figures([a, a, b], tmp_path)
    names = _legend(captured["comparison_error"].axes[0])
    assert "on top of paper_example1 / kinematic / seed 1: at most 0 m apart" in names[1]
    x = np.linspace(0, 1, 100)
    assert coinciding([x, x + 1e-4, x + 0.5, x[:50] + 0.2]) == [None, (0, pytest.approx(1e-4)), None, None]
    # a curve over the first part of another (a log cut short beside its whole run) hides under it: noted
    assert coinciding([x, x[:50]]) == [None, (0, 0.0)] and coinciding([x[:50], x]) == [None, (0, 0.0)]


def test_the_estimates_of_a_team_beyond_64_are_an_image_in_the_svg(captured, tmp_path):
    """Each UAV's noisy estimate path as vectors made a 7.8 MB estimates.svg at 1024 UAVs (0.3 MB as an
    image inside it); the smooth trajectories stay vectors."""
    from matplotlib.collections import LineCollection

    from mjtrack.experiments.bench import team_scenario

    run = mjtrack.run(team_scenario(80, 2.0), plant="kinematic")
    figmod.run_figures(run, tmp_path)
    (est,) = [c for c in captured["estimates"].axes[0].collections if isinstance(c, LineCollection)]
    (path,) = [c for c in captured["trajectories"].axes[0].collections if isinstance(c, LineCollection)]
    assert est.get_rasterized() and not path.get_rasterized() and len(est.get_segments()) == 80
