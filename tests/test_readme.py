"""The README works as written: its shell blocks run in order, each command after
the ones before it, and its Python examples run too.

To fit a test, and only so: simulated durations are cut to a few seconds
(``--duration``, or ``run.duration_s`` where a command has no such option), ``/tmp/``
becomes a fresh temporary directory, the viewer runs on a virtual display and
closes at the end of its run, and the benchmark runs its quick section 3 only. The
Quick start's ``bash scripts/test.sh`` is the test suite this test belongs to, so it
is not run again from here. A command whose comment says ``(exit N)`` must exit N;
every other one must exit 0.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT
from system import VirtualDisplay

README = ROOT / "README.md"
SECONDS = 3  # simulated time of every run
pytestmark = [pytest.mark.slow, pytest.mark.video, pytest.mark.ray]


def blocks(lang: str) -> list[str]:
    """The README's fenced code blocks in ``lang``, in order."""
    return re.findall(rf"^```{lang}\n(.*?)^```", README.read_text(), re.S | re.M)


def commands(block: str) -> list[tuple[str, str]]:
    """(command, its comment) of each command of a shell block (continued lines joined)."""
    out, cur = [], ""
    for line in block.splitlines():
        cur += line
        if cur.rstrip().endswith("\\"):
            cur = cur.rstrip()[:-1] + " "
            continue
        code, _, comment = cur.partition("  #")
        if code.strip() and not code.lstrip().startswith("#"):
            out.append((" ".join(code.split()), comment.strip()))
        cur = ""
    return out


def shorten(cmd: str, tmp: Path) -> str | None:
    """The command as this test runs it (see the module doc), or None to leave it out."""
    if cmd == "bash scripts/test.sh":
        return None
    cmd = cmd.replace("/tmp/", f"{tmp}/")
    if cmd == "bash scripts/demo.sh":
        return f"{cmd} --duration {SECONDS}"
    if cmd.startswith("timeout "):  # bounded by its own clock, as written
        return cmd
    words = cmd.split()
    if words[:2] == ["python", "-m"] and words[2] == "mjtrack.bench":
        return f"{cmd} --quick --only 3"
    if words[0] != "mjtrack":
        return cmd
    sub = words[1]
    is_log = any(w.endswith(".mcap") for w in words[2:3])
    if sub in ("run", "sweep") or (sub == "view" and not is_log):
        if "--duration" in words:
            cmd = re.sub(r"--duration \S+", f"--duration {SECONDS}", cmd)
        else:
            cmd += f" --duration {SECONDS}"
    if sub == "fidelity":
        cmd += f" --set run.duration_s={SECONDS}"
    if sub == "view":
        cmd = re.sub(r" --speed \S+", "", cmd) + " --speed 16 --close-at-end"
    return cmd


def test_the_readme_names_commands_that_exist():
    cmds = [c for b in blocks("bash") for c, _ in commands(b)]
    assert "bash scripts/demo.sh" in cmds and any(c.startswith("mjtrack view ") for c in cmds)
    subs = {c.split()[1] for c in cmds if c.startswith("mjtrack ")}
    assert subs == {"run", "render", "analyze", "export", "view", "recover", "fidelity", "sweep", "scenario"}


def test_readme_shell_blocks_run_in_order(tmp_path):
    display = VirtualDisplay()
    script, expected = ["set -u", f"cd {ROOT}"], []
    status = tmp_path / "status"
    for block in blocks("bash"):
        for cmd, comment in commands(block):
            run = shorten(cmd, tmp_path)
            if run is None:
                continue
            m = re.search(r"\(exit (\d+)\)", comment)
            k = len(expected)
            expected.append((cmd, run, int(m.group(1)) if m else 0))
            script += [
                f"echo '$ {run}' >> {tmp_path}/output",
                f"start=$(date +%s.%N); {run} >> {tmp_path}/output 2>&1",
                f'echo "{k} $? $start $(date +%s.%N)" >> {status}',
            ]
    (tmp_path / "readme.sh").write_text("\n".join(script) + "\n")
    t0 = time.perf_counter()
    try:
        subprocess.run(["bash", str(tmp_path / "readme.sh")], env=display.env(), timeout=900, check=False)
    finally:
        display.close()
    took = time.perf_counter() - t0
    got = [line.split() for line in status.read_text().splitlines()]
    output = (tmp_path / "output").read_text(errors="replace")
    assert len(got) == len(expected), output[-3000:]
    for (cmd, run, rc), (k, code, start, end) in zip(expected, got):
        assert int(code) == rc, f"{cmd}\n  ran as: {run}\n  exit {code}, wanted {rc}\n{_section(output, run)}"
    assert "Traceback" not in output
    slowest = max((float(e) - float(s), expected[int(k)][0]) for k, _, s, e in got)
    print(f"README shell blocks: {len(got)} commands in {took:.0f} s; slowest {slowest[0]:.1f} s: {slowest[1]}")
    # What they made, read back.
    for name in ("e2/run.mcap", "e2m/run.mcap", "cmp/report.html", "r1/run.mp4", "r1/top.mp4", "r1/part.mp4",
                 "k1/run.mcap", "f1/fidelity.json", "s1/results.parquet", "s1r/results.parquet"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    assert (ROOT / "out" / "paper_example1" / "summary.json").exists()


def _section(output: str, run: str) -> str:
    start = output.find(f"$ {run}\n")
    return output[start : start + 3000] if start >= 0 else output[-3000:]


def test_readme_python_examples_run(tmp_path):
    code = "\n".join(blocks("python"))
    assert 'Path("out/r").mkdir' in code  # they make what they need
    short = code.replace(
        'mjtrack.load_scenario("scenarios/paper_example1.toml")',
        f'mjtrack.load_scenario("scenarios/paper_example1.toml").with_overrides({{"run.duration_s": {SECONDS}.0}})',
    )
    assert short != code
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    (tmp_path / "examples.py").write_text(short)
    p = subprocess.run([sys.executable, "examples.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    for name in ("run.mcap", "run.rrd", "run.mp4"):
        assert (tmp_path / "out" / "r" / name).stat().st_size > 0
