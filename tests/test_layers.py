"""The package's layers: a module imports only from the layers below it, and
heavy libraries load only where they are needed.

Read statically from the source (every ``import`` statement, at any depth),
plus two fresh interpreters that check what importing really loads.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "mjtrack"

#: Layers, bottom first. A module may import its own layer and those below.
LAYERS = [
    ("base", ["mjtrack._lazy", "mjtrack.files", "mjtrack.style", "mjtrack.resources", "mjtrack.progress"]),
    ("core", ["mjtrack.core"]),
    ("runtime", ["mjtrack.sim"]),
    ("record", ["mjtrack.record"]),
    ("read", ["mjtrack.analysis"]),
    ("experiments", ["mjtrack.experiments", "mjtrack.bench", "mjtrack.viewer"]),
    ("cli", ["mjtrack.cli", "mjtrack.__main__"]),
]
FACADE = "mjtrack"  # the lazy top-level package: only __version__ and the GL backend are taken from it below

#: What the numerical core may import besides the standard library and itself.
CORE_EXTERNAL = {"numpy", "scipy", "numba"}
#: The modules that may load MuJoCo when imported (the plant, its scene, video frames, the benchmark,
#: and the live viewer, which opens mujoco.viewer's window and draws with the frames' overlays).
MUJOCO_MODULES = {
    "mjtrack.sim.plants.mujoco_plant",
    "mjtrack.sim.plants.scene",
    "mjtrack.record.frames",
    "mjtrack.experiments.bench",
    "mjtrack.viewer",
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def layer_of(module: str) -> int:
    best = None
    for k, (_, prefixes) in enumerate(LAYERS):
        for pre in prefixes:
            if module == pre or module.startswith(pre + "."):
                best = k
    if best is None:
        raise AssertionError(f"{module} is in no layer: add it to tests/test_layers.py LAYERS")
    return best


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def _imports(module: str, top_level_only: bool) -> list[tuple[str, int]]:
    """(imported module, line) for every import in ``module``; with
    ``top_level_only``, only those that run at import time (not inside a
    function, not under ``if TYPE_CHECKING``)."""
    tree = ast.parse(MODULES[module].read_text())
    pkg = module if _is_package(module) else module.rpartition(".")[0]
    out = []

    def visit(node: ast.AST, nested: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                if not top_level_only:
                    visit(child, True)
                continue
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                if not top_level_only:
                    visit(child, True)
                continue
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = pkg.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module or ""
                for a in child.names:
                    sub = f"{mod}.{a.name}"
                    out.append((sub if sub in MODULES else mod, child.lineno))
            visit(child, nested)

    visit(tree, False)
    return out


def test_every_module_has_a_layer():
    for m in MODULES:
        if m != FACADE:
            layer_of(m)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != FACADE))
def test_no_module_imports_a_layer_above_it(module):
    own = layer_of(module)
    for target, line in _imports(module, top_level_only=False):
        if not target.startswith("mjtrack"):
            continue
        if target == FACADE:
            continue  # `from .. import __version__` (or RENDER_GL): the facade itself imports nothing eagerly
        assert layer_of(target) <= own, (
            f"{module} (layer {LAYERS[own][0]}) imports {target} (layer {LAYERS[layer_of(target)][0]}) at line {line}"
        )


def _closure(module: str) -> set[str]:
    """Top-level package names of everything importing ``module`` loads (statically)."""
    seen, ext, todo = set(), set(), [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:k]) for k in range(2, len(parts))]  # parent packages run first
        for target, _ in _imports(m, top_level_only=True):
            if target.startswith("mjtrack"):
                if target in MODULES:
                    todo.append(target)
            else:
                ext.add(target.split(".")[0])
    return ext


def test_core_imports_numpy_and_scipy_only():
    std = set(sys.stdlib_module_names)
    for m in MODULES:
        if m != FACADE and layer_of(m) == 1:
            for target, line in _imports(m, top_level_only=False):
                top = target.split(".")[0]
                assert top in std | CORE_EXTERNAL | {"mjtrack"}, f"{m} imports {target} (line {line})"


def test_mujoco_is_imported_only_by_the_plant_the_scene_the_frames_and_the_bench():
    for m in sorted(MODULES):
        uses = [line for target, line in _imports(m, top_level_only=False) if target.split(".")[0] == "mujoco"]
        assert not uses or m in MUJOCO_MODULES, f"{m} imports mujoco (line {uses[0]})"
    # and so importing the recorders, the read side or the loop does not load it:
    for m in (
        "mjtrack.record.mcap_writer",
        "mjtrack.record.rerun_writer",
        "mjtrack.record.video",
        "mjtrack.record.workers",
        "mjtrack.analysis.report",
        "mjtrack.analysis.figures",
        "mjtrack.analysis.runlog",
        "mjtrack.sim.loop",
        "mjtrack.sim.results",
        "mjtrack.cli",
    ):
        assert "mujoco" not in _closure(m), m


HEAVY = ("mujoco", "mcap", "rerun", "pydantic", "matplotlib", "pandas", "typer", "av", "google.protobuf", "numba")


def _loaded_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nimport json\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_importing_the_core_loads_nothing_heavy():
    # (mjtrack.core.kernels is the one core module that loads numba: its callers import it lazily, for large teams)
    core = [m for m in MODULES if m != FACADE and layer_of(m) == 1 and m != "mjtrack.core.kernels"]
    loaded = _loaded_after("\n".join(f"import {m}" for m in core))
    assert not {h for h in HEAVY if h in loaded}


def test_import_mjtrack_is_lazy():
    loaded = _loaded_after("import mjtrack")
    assert "numpy" not in loaded and not {h for h in HEAVY if h in loaded}
    loaded = _loaded_after("import mjtrack.sim.loop, mjtrack.sim.results")
    assert not {h for h in ("mujoco", "mcap", "rerun", "matplotlib", "pandas", "typer") if h in loaded}


def _cli_loads(args: list[str], **env: str) -> tuple[set[str], str]:
    """The modules a CLI command leaves loaded, and the MUJOCO_GL it ran with."""
    probe = (
        "import json, os, sys\nfrom mjtrack.cli import main\n"
        f"rc = main({args!r})\n"
        "print(json.dumps([rc, os.environ.get('MUJOCO_GL'), sorted(sys.modules)]))"
    )
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")} | env
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=environ)
    rc, gl, mods = json.loads(out.stdout.strip().splitlines()[-1])
    assert rc == 0, out.stderr
    return set(mods), gl


def test_the_command_freezes_its_start_up_out_of_the_collector():
    """The console script's entry (mjtrack.__main__) imports the CLI with the
    collector off, freezes what the imports made, and runs the command with
    the collector on (a long run still collects its cycles)."""
    ex1 = PKG.parent / "scenarios" / "paper_example1.toml"
    probe = (
        "import gc, sys\nimport mjtrack.__main__ as entry\n"
        f"sys.argv = ['mjtrack', 'scenario', {str(ex1)!r}]\nrc = entry.main()\n"
        "print(rc, gc.isenabled(), gc.get_freeze_count())"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    rc, enabled, frozen = out.stdout.strip().splitlines()[-1].split()
    assert (rc, enabled) == ("0", "True") and int(frozen) > 30_000, out.stdout[-300:]


def test_a_small_run_loads_no_scipy():
    """Example 1 from the CLI never imports scipy (0.3-0.4 s at start-up): its
    summary's chi-square band, the scenario's closest-pair check and the
    small-team graph are numpy; large teams import scipy where they use it."""
    args = ["run", str(PKG.parent / "scenarios" / "paper_example1.toml"), "--duration", "2"]
    mods, _ = _cli_loads(args)
    assert "mjtrack.sim.summary" in mods and not [m for m in mods if m.split(".")[0] == "scipy"]


def test_a_run_loads_no_opengl_unless_the_user_chose_a_backend():
    # Nothing in `mjtrack run` draws in its own process (videos render in workers), so EGL (30 ms) is not loaded.
    args = ["run", str(PKG.parent / "scenarios" / "paper_example1.toml"), "--duration", "0.5"]
    mods, gl = _cli_loads(args)
    assert "mujoco" in mods and "OpenGL" not in mods and gl == "disable"
    mods, gl = _cli_loads(args, MUJOCO_GL="egl")  # a backend the user set is kept
    assert "OpenGL" in mods and gl == "egl"
