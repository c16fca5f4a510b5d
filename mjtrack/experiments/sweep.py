"""Monte-Carlo and parameter sweeps: many independent runs of one scenario.

A sweep is the product of named variants (override sets, e.g. controllers),
a grid of scenario values (``--grid KEY=V1,V2``, any number of keys), plants
and seed indices 0..S-1. A scenario's ``[sweep]`` section is a recipe: its
grid, variants, seeds, plants and duration are what ``mjtrack sweep FILE``
runs where the command line does not say (:meth:`Sweep.from_recipe`). Run seed i is derived
from the scenario's base seed and i alone (:func:`run_seed`), so every grid
point and plant sees the same random draws for seed i (paired comparisons),
and any run is repeated alone by ``mjtrack run SCENARIO --set KEY=V --seed
SEED --plant P`` (each row holds that command).

Engines, all behind one :class:`concurrent.futures.Executor`-shaped loop:
``serial`` (in-process), ``local`` (a process pool over the cores) and
``ray`` (an existing cluster via ``address``, or a local one). Workers get a
small spec (scenario TOML text, plant, seed) and send back one small row
(summary metrics, wall time) plus the mean-error curve; no logs travel.

A sweep's job is one of :data:`KINDS`: ``run`` (one closed-loop run on one
plant: ``mjtrack sweep``) or ``fidelity`` (one open- and closed-loop
comparison of the MuJoCo plant with the kinematic reference per grid point
and seed: ``mjtrack fidelity --grid``, see :mod:`mjtrack.experiments.fidelity`).
Both share the grid, the seeds, the engines, resume and progress here; they
differ only in what a worker computes and in the tables written at the end.

Each finished run is written at once to ``DIR/runs/RUN_ID.json`` (atomic
rename), so re-running the same sweep into the same directory skips what is
done, and an interrupted sweep leaves only whole files. The tables
(``results.parquet``, ``results.csv``, ``aggregate.csv``) and figures are
rebuilt from those files at the end, also atomically.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import time
import tomllib
import traceback
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.metrics import CLAIMS, claims
from ..files import atomic_output, atomic_write, json_safe
from ..sim.loop import (
    FaultWarning,
    RunInterrupted,
    deferred_stop_signals,
    ignore_stop_signals,
    stop_signals_held,
    warn_of_faults_beyond,
)
from ..sim.scenario import ALTERNATIVES, MAX_SEEDS, Scenario, ScenarioError, parse_scenario, within
from ..sim.tomltext import toml_value

__all__ = ["Sweep", "RunSpec", "run_seed", "parse_grid", "run_one", "run_sweep", "aggregate", "ENGINES", "KINDS"]

ENGINES = ("local", "ray", "serial")
#: What one job of a sweep is: a closed-loop run on one plant, or a fidelity comparison of both plants.
KINDS = ("run", "fidelity")


def run_seed(base_seed: int, index: int) -> int:
    """Seed of seed index ``index`` of a sweep with base seed ``base_seed``."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, np.uint32)[0])


def _split_values(text: str) -> list[str]:
    """``V1,V2,...`` split at the commas outside brackets and quotes, so a value
    may be a TOML list: ``[-5,5],[-3,3]`` -> ``["[-5,5]", "[-3,3]"]``."""
    out, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ScenarioError("--grid", text, "a closing bracket without its opening one")
        elif ch == "," and depth == 0:
            out.append(text[start:i])
            start = i + 1
    if depth or quote:
        raise ScenarioError("--grid", text, "a bracket or a quote is not closed")
    out.append(text[start:])
    return out


def parse_grid(items: Iterable[str], source: str = "--grid") -> list[tuple[str, list[Any]]]:
    """``["a.b=1,2", "c.d=x,y"]`` -> ``[("a.b", [1, 2]), ("c.d", ["x", "y"])]`` (values as
    TOML; a list value in brackets: ``"e.f=[1,2],[3,4]"``)."""
    out: list[tuple[str, list[Any]]] = []
    for item in items:
        key, sep, vals = item.partition("=")
        key = key.strip()
        if not sep or not key or not vals.strip():
            raise ScenarioError(source, key or item, "expected KEY=V1,V2,...")
        parsed = []
        for v in _split_values(vals):
            v = v.strip()
            try:
                parsed.append(tomllib.loads(f"v = {v}")["v"])
            except tomllib.TOMLDecodeError:
                parsed.append(v)
        if any(k == key for k, _ in out):
            raise ScenarioError(source, key, "given twice")
        _refuse_repeats(parsed, source, key)
        out.append((key, parsed))
    return out


def _refuse_repeats(values: list[Any], source: str, key: str) -> None:
    """A plant or grid value given twice: the same runs twice (one file, two rows in the tables)."""
    twice = [v for i, v in enumerate(values) if v in values[:i]]
    if twice:
        what = f"{twice[0]}" if not key else f"the value {twice[0]!r}"  # (no key: the plants)
        raise ScenarioError(source, key, f"{what} is given twice")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: what a worker needs (small, picklable)."""

    run_id: str
    point: int  # grid point index
    params: dict  # grid key -> value
    variant: str  # the variant's name ("" without variants)
    overrides: dict  # every key this run sets: the sweep's --set, then the variant's, then the grid's
    plant: str
    seed_index: int
    seed: int
    scenario_toml: str  # the grid point's full scenario
    scenario_file: str
    duration_s: float | None
    kind: str = "run"  # one of KINDS

    def repeat_command(self) -> str:
        """The ``mjtrack run`` (or ``fidelity``) command line that repeats this run alone."""
        import shlex

        sets = " ".join(f"--set {k}={_toml_value(v)}" for k, v in self.overrides.items())
        path = shlex.quote(self.scenario_file)
        command = f"fidelity {path} {sets} --seed {self.seed}"
        if self.kind == "run":
            command = f"run {path} {sets} --seed {self.seed} --plant {self.plant}"
        if self.duration_s:
            command += f" --duration {self.duration_s:.12g}"
        return f"mjtrack {command}".replace("  ", " ")

    def identity(self) -> dict:
        """The columns that say which run a row is (every row starts with them)."""
        return {
            "run_id": self.run_id,
            "point": self.point,
            "plant": self.plant,
            "seed_index": self.seed_index,
            "seed": self.seed,
            "variant": self.variant,
            **{f"param.{k}": v for k, v in self.params.items()},
        }


def run_one(spec: RunSpec) -> dict:
    """Run one spec; never raises: a failure is a row with status 'failed'.

    ``spec.kind`` says what runs: ``run``, the closed loop on ``spec.plant``
    (its summary metrics, ``claim.*`` and the mean-error curve), or
    ``fidelity``, :func:`mjtrack.experiments.fidelity.study_metrics` (both plants)."""
    row = spec.identity()
    row["repeat"] = spec.repeat_command()
    t0 = time.perf_counter()
    try:
        s = parse_scenario(tomllib.loads(spec.scenario_toml), source=spec.scenario_file)
        if _too_large_alone(s, spec):  # (the repeat is refused as the sweep was without the flag)
            row["repeat"] += " --allow-large"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FaultWarning)  # (said once, by the sweep: see Sweep)
            if spec.kind == "fidelity":
                from .fidelity import study_metrics

                row.update(study_metrics(s, spec.seed))
            else:
                row.update(_run_metrics(s, spec))
        row["status"], row["error"] = "ok", ""
    except Exception as e:  # reported per run; the sweep goes on
        row["status"] = "failed"
        row["error"] = f"{type(e).__name__}: {e}"
        if os.environ.get("MJTRACK_DEBUG"):
            row["error"] += "\n" + traceback.format_exc()
    row["run_wall_s"] = time.perf_counter() - t0
    row["worker_pid"] = os.getpid()
    return row


def _too_large_alone(s: Scenario, spec: RunSpec) -> bool:
    """Whether ``spec``'s run alone is one the command line refuses without
    ``--allow-large`` (a sweep that needed the flag may be made of runs that do not)."""
    from ..sim.budget import estimate, problems

    b = estimate(s, "mujoco" if spec.kind == "fidelity" else spec.plant, False, duration_s=spec.duration_s)
    if spec.kind == "fidelity":  # (its five runs, one after another, as the command checks them)
        from .fidelity import FIDELITY_RUNS

        b = b.of_runs(len(FIDELITY_RUNS))
    return bool(problems(b, None, False))


def _run_metrics(s: Scenario, spec: RunSpec) -> dict:
    """One closed-loop run of ``s`` on ``spec.plant``: its summary metrics,
    ``claim.*`` and ``curve_mean_error_m`` (for error bands across seeds)."""
    from ..sim.loop import Simulation

    sim = Simulation(s, spec.plant, seed=spec.seed, duration_s=spec.duration_s)
    summary = sim.run()
    row = dict(summary)  # (with the versions of what ran it: provenance for each run)
    row.update({f"claim.{k}": v for k, v in claims(summary, s.sensing.sigma0_m, s.network.comm_range_m).items()})
    row["curve_mean_error_m"] = sim.team_series.mean_error.tolist()
    return row


def _toml_value(v: Any) -> str:
    """A value as ``--set`` reads it back (TOML), quoted for a shell where it needs to be."""
    import shlex

    if (
        isinstance(v, str)
        and v[:1].isalpha()
        and v.replace("_", "").isalnum()
        and v not in ("true", "false", "inf", "nan")
    ):
        return v  # a bare word reads back as the string it is
    return shlex.quote(toml_value(v))


def _replaces(late: str, early: str) -> bool:
    """Whether setting dotted key ``late`` after ``early`` replaces what ``early`` set
    (the same key, a table above it: ``uavs.grid`` replaces ``uavs.grid.count``, or
    one of its alternatives: ``uavs.grid`` replaces ``uavs.positions_m``, see
    :data:`~mjtrack.sim.scenario.ALTERNATIVES`)."""
    if within(early, late):
        return True
    return any(within(late, a) and within(early, b) for g in ALTERNATIVES for a in g for b in g if a != b)


class Sweep:
    """The runs of a sweep and where they go.

    Args:
        scenario: the base scenario; variants and grid values override it.
        seeds: seed indices per grid point and plant.
        grid: [(dotted key, values)]; every combination is a grid point.
        plants: plant names.
        duration_s: overrides run.duration_s for every run.
        variants: [(name, {dotted key: value})], crossed with the grid
            (variant-major); none: the grid alone.
        kind: what each job is (:data:`KINDS`); a ``fidelity`` job runs both
            plants itself, so ``plants`` is ignored (the plant under test, mujoco).
        sets: the command line's ``--set`` overrides ("KEY=VALUE"), already
            applied to ``scenario``: recorded in sweep.json and in each row's
            ``repeat`` command (which starts from the scenario file).
    """

    def __init__(
        self,
        scenario: Scenario,
        seeds: int,
        grid=(),
        plants=("mujoco",),
        duration_s=None,
        variants=(),
        kind: str = "run",
        sets=(),
    ):
        from ..sim.plants import PLANTS
        from ..sim.scenario import parse_override

        if kind not in KINDS:
            raise ValueError(f"unknown sweep kind {kind!r}, choose from {', '.join(KINDS)}")
        self.kind = kind
        self.sets = dict(parse_override(o, "--set") for o in sets)
        if kind == "fidelity":
            plants = ("mujoco",)
        if not 1 <= seeds <= MAX_SEEDS:  # (the runs are listed before any is sized: a huge count ate memory)
            raise ScenarioError("--seeds", "", f"must be 1 to {MAX_SEEDS}, got {seeds}")
        if not plants:
            raise ScenarioError("--plant", "", f"no plant given, choose from {', '.join(PLANTS)}")
        for p in plants:
            if p not in PLANTS:
                raise ScenarioError("--plant", "", f"unknown plant {p!r}, choose from {', '.join(PLANTS)}")
        _refuse_repeats(list(plants), "--plant", "")
        self.scenario, self.seeds, self.grid, self.plants = scenario, int(seeds), list(grid), list(plants)
        for key, vals in self.grid:  # (a recipe's grid: the command line's is checked as it is parsed)
            _refuse_repeats(vals, scenario.source, f"sweep.grid.{key}")
        # --duration equal to the scenario's own is the same sweep as none (its key, and so its resume);
        # the refusal of a grid over run.duration_s below still goes by what was given
        given = duration_s
        if duration_s is not None and float(duration_s) == scenario.run.duration_s:
            duration_s = None
        self.duration_s = duration_s
        self.variants = [(str(n), dict(o)) for n, o in variants]
        names = [n for n, _ in self.variants]
        if len(set(names)) != len(names):
            raise ScenarioError(scenario.source, "sweep.variants", f"names a variant twice: {names}")
        keys = [k for k, _ in self.grid]
        # Keys the sweep sets itself would be overridden in every run: refused, not recorded as if they ran.
        swept = [("grid", k) for k in keys] + [(f"variant {n}", k) for n, o in self.variants for k in o]
        for where, k in swept:
            if k == "sweep" or k.startswith("sweep."):
                raise ScenarioError(
                    scenario.source, f"{where}: {k}", "the [sweep] recipe is read once, not per run: sweep it as a key"
                )
            if k == "run.seed":
                raise ScenarioError(
                    scenario.source, f"{where}: run.seed", "each run's seed comes from --seeds (sweep.seeds)"
                )
            if k == "run.duration_s" and given is not None:
                raise ScenarioError(
                    scenario.source,
                    f"{where}: run.duration_s",
                    "--duration (sweep.duration_s) sets every run's duration: drop it to sweep the durations",
                )
        # A value set first and then replaced by a later one (--set, then a variant's, then the grid's, or one
        # grid key's by another's table above it) would be recorded as if it ran: refused, naming both.
        for g1, g2 in itertools.permutations(keys, 2):  # (two alternatives: both set, refused as in a file)
            if within(g2, g1):
                raise ScenarioError(
                    scenario.source, f"grid: {g2}",
                    f"the grid also sets {g1}, a table above it: one of the two would be recorded but not run",
                )  # fmt: skip
        for n, o in self.variants:
            for k in o:
                late = next((g for g in keys if _replaces(g, k)), None)
                if late is not None:
                    raise ScenarioError(
                        scenario.source, f"variant {n}: {k}", f"the grid sets {late} in every run, over the variant's"
                    )
        # (a --set that some variants replace still applies to the others' runs, and each row's overrides say
        # which: refused where no run keeps it, the grid's key or every variant's)
        for k in self.sets:
            by_grid = next((g for g in keys if _replaces(g, k)), None)
            if by_grid is not None:
                raise ScenarioError("--set", k, f"the sweep's grid sets {by_grid} in every run, over --set")
            if self.variants and all(any(_replaces(g, k) for g in o) for _, o in self.variants):
                raise ScenarioError("--set", k, "every variant of the sweep sets it, over --set")
        combos = [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in self.grid))]
        #: (variant name, grid values) of each grid point, variant-major
        self.points = [(n, p) for n, _ in (self.variants or [("", {})]) for p in combos]
        sets = dict(self.variants)
        self.overrides = [{**sets.get(n, {}), **p} for n, p in self.points]
        # Validate every grid point now: a bad value is one line before anything runs.
        src = scenario.source
        base = scenario.without_sweep()
        self.point_scenarios = []
        for (name, params), o in zip(self.points, self.overrides):
            try:
                self.point_scenarios.append(base.with_overrides(o) if o else base)
            except ScenarioError as e:  # say which grid point (or variant) set the value
                where = ", ".join([f"variant {name}"] * bool(name) + [f"{k}={v!r}" for k, v in params.items()])
                raise ScenarioError(e.source, e.key, f"{e.reason} (at the grid point {where})") from None
        if duration_s is not None:
            self.point_scenarios = [
                s.with_overrides({"run.duration_s": float(duration_s)}) for s in self.point_scenarios
            ]
        for ps in self.point_scenarios:  # (once here: the runs, in the workers, keep quiet about it)
            warn_of_faults_beyond(ps, ps.n_ticks)
        self.base_seed = scenario.run.seed
        # A random layout is drawn from each run's seed: placed now for every one (about 50 us a UAV), so that
        # one that does not fit is a line before anything runs, not a failed run halfway (the scenario's own
        # check placed its base seed's only).
        for (name, params), ps in zip(self.points, self.point_scenarios):
            layout = ps.uavs.random
            if layout is None or layout.seed is not None:
                continue
            for i in range(seeds):
                try:
                    layout.positions(run_seed(self.base_seed, i))
                except ValueError as e:
                    where = ", ".join([f"variant {name}"] * bool(name) + [f"{k}={v!r}" for k, v in params.items()])
                    at = f"the grid point {where}, " if where else ""
                    raise ScenarioError(src, "uavs.random", f"{e} ({at}seed index {i})") from None
        self.scenario_file = src

    @classmethod
    def from_recipe(
        cls,
        scenario: Scenario,
        seeds: int | None = None,
        grid: list[tuple[str, list[Any]]] | None = None,
        plants: list[str] | None = None,
        duration_s: float | None = None,
        sets=(),
    ) -> Sweep:
        """A sweep of ``scenario`` with its ``[sweep]`` recipe filling in what
        is not given (None); without a recipe: 8 seeds, the MuJoCo plant, no grid."""
        r = scenario.sweep
        if grid is None:
            grid = list(r.grid.items()) if r else []
        return cls(
            scenario,
            seeds if seeds is not None else (r.seeds if r and r.seeds else 8),
            grid,
            plants if plants is not None else (list(r.plants) if r and r.plants else ["mujoco"]),
            duration_s if duration_s is not None else (r.duration_s if r else None),
            [(v.name, v.set) for v in r.variants] if r else (),
            sets=sets,
        )

    def key(self) -> dict:
        """What identifies this sweep (its directory must hold the same one)."""
        return {
            "scenario_sha256": hashlib.sha256(self.scenario.text.encode()).hexdigest(),
            "scenario_file": self.scenario_file,
            "grid": self.grid,
            **({"variants": self.variants} if self.variants else {}),
            "plants": self.plants,
            "seeds": self.seeds,
            "base_seed": self.base_seed,
            "duration_s": self.duration_s,
            **({"kind": self.kind} if self.kind != "run" else {}),
        }

    def about(self) -> str:
        """One line of what the sweep ran, for its figures' metadata (:func:`~mjtrack.sim.provenance.about`)."""
        from ..sim.provenance import about

        what = "a " + ("fidelity study" if self.kind == "fidelity" else "sweep")
        grid = "; ".join(f"{k} = {', '.join(map(str, v))}" for k, v in self.grid) or "no grid"
        variants = f", variants {', '.join(n for n, _ in self.variants)}" if self.variants else ""
        seeds = f"{self.seeds} seeds from {self.base_seed}"
        return about(self.scenario.run.name, self.scenario.sha256(), f"{what}: {grid}{variants}, {seeds}, "
                     f"plants {', '.join(self.plants)}")  # fmt: skip

    def specs(self) -> list[RunSpec]:
        out = []
        for j, ((variant, params), over, s) in enumerate(zip(self.points, self.overrides, self.point_scenarios)):
            text = s.to_toml()
            for plant in self.plants:
                for i in range(self.seeds):
                    out.append(
                        RunSpec(
                            f"g{j:03d}-{plant if self.kind == 'run' else self.kind}-s{i:04d}",
                            j,
                            params,
                            variant,
                            {**{k: v for k, v in self.sets.items() if not any(_replaces(g, k) for g in over)}, **over},
                            plant,
                            i,
                            run_seed(self.base_seed, i),
                            text,
                            self.scenario_file,
                            self.duration_s,
                            self.kind,
                        )
                    )
        return out


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class SweepStopped(RunInterrupted):
    """A sweep stopped by SIGINT or SIGTERM after ``done`` of its ``total``
    runs (those before included); the tables cover them."""

    def __init__(self, signum: int, done: int, total: int, failed: int = 0):
        super().__init__(signum)
        self.done, self.total, self.failed = done, total, failed


def _worker_init() -> None:
    """Pool worker start-up. One BLAS thread per worker: the runs are parallel
    already, and a forked worker inherits the parent's BLAS pool, which would
    oversubscribe the cores (measured: 1.80x -> 1.98x speed-up on 2 cores).
    ``gc.freeze()``: the worker's collections would otherwise traverse the heap
    inherited from the parent, copying every page of it. And the stop signals
    ignored: the parent stops the workers (a worker that a group's SIGINT
    killed in the middle of the pool's bookkeeping left the sweep hanging)."""
    import gc

    from threadpoolctl import threadpool_limits

    ignore_stop_signals()
    gc.freeze()
    threadpool_limits(1)


class _Now:
    """The serial engine: each run where it is submitted, in this process."""

    def submit(self, fn, arg):
        import concurrent.futures as cf

        f: cf.Future = cf.Future()
        f.set_result(fn(arg))
        return f

    def stop(self) -> None:
        pass

    def shutdown(self, cancel_futures=False):
        pass


class _Pool:
    """The local engine: a process pool whose runs in flight ``stop`` abandons."""

    def __init__(self, workers: int):
        import concurrent.futures as cf
        import multiprocessing as mp

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        self.ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)

    def submit(self, fn, arg):
        return self.ex.submit(fn, arg)

    def stop(self) -> None:
        """Kill the workers: their runs in flight are lost, nothing else (a
        worker only computes; the parent writes every file). The pool has
        no public way to, so this reads its process table."""
        for p in list(getattr(self.ex, "_processes", {}).values()):
            p.kill()

    def shutdown(self, cancel_futures=False):
        if getattr(self.ex, "_broken", False):
            # A worker died: the pool stops the others with SIGTERM, which they ignore (see _worker_init), and
            # would wait for them to finish whatever they hold (forever, if a result fills its pipe).
            self.stop()
        self.ex.shutdown(cancel_futures=cancel_futures)


def probe_ray(address: str) -> None:
    """Refuse an address Ray cannot use, or a HOST:PORT (or ray://HOST:PORT)
    where nothing listens, in one line and at once: Ray itself retries its
    connection for over 90 s before it gives up, and its errors for a
    malformed address are tracebacks. ``auto`` (the cluster this machine
    runs) and ``local`` (a new one) go to Ray as they are."""
    import socket

    if address in ("auto", "local"):
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ScenarioError("--address", address, "expected HOST:PORT, ray://HOST:PORT, auto or local")
    if ":" in host and not (host.startswith("[") and host.endswith("]")):
        raise ScenarioError("--address", address, "an IPv6 host goes in brackets: [HOST]:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5.0).close()
    except socket.gaierror as e:
        raise ScenarioError("--address", address, f"cannot resolve the host {host!r} ({e.strerror})") from None
    except OSError as e:
        why = e.strerror or type(e).__name__.replace("Error", " error").lower()
        raise ScenarioError("--address", address, f"no Ray cluster answers there ({why})") from None


def _executor(engine: str, workers: int, address: str | None):
    """The engine: submit(fn, spec) -> a concurrent.futures.Future; stop()
    (abandon the runs in flight); shutdown(cancel_futures)."""
    if engine == "serial":
        return _Now()
    if engine == "local":
        return _Pool(workers)
    if engine == "ray":
        try:
            import ray
        except ImportError:
            raise ScenarioError(
                "--engine", "ray", "Ray is not installed (pip install ray), use --engine local"
            ) from None

        if not ray.is_initialized():
            kw = {"address": address} if address else {"num_cpus": workers}
            try:
                ray.init(
                    include_dashboard=False,
                    log_to_driver=False,
                    runtime_env={"env_vars": dict.fromkeys(_THREAD_VARS, "1")},
                    **kw,
                )
            except (ConnectionError, ValueError) as e:  # (no cluster at "auto", or one Ray would not join)
                where = address or "a local cluster"
                said = str(e).strip()
                raise ScenarioError(
                    "--address" if address else "--engine", where, said.splitlines()[0] if said else type(e).__name__
                ) from None
        remote = ray.remote(num_cpus=1)(run_one)

        class _Ray:
            def __init__(self) -> None:
                self.refs: list[Any] = []

            def submit(self, fn, arg):
                self.refs.append(remote.remote(arg))
                return self.refs[-1].future()  # a concurrent.futures.Future

            def stop(self) -> None:
                for ref in self.refs:
                    ray.cancel(ref, force=True)

            def shutdown(self, cancel_futures=False):
                pass

        return _Ray()
    raise ScenarioError("--engine", "", f"unknown engine {engine!r}, choose from {', '.join(ENGINES)}")


def run_sweep(
    sweep: Sweep,
    out: Path,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool | str = True,
) -> dict:
    """Run what is not yet done into ``out`` and rebuild the tables and figures.

    ``progress``: False, True (a bar on a terminal, a line every few seconds
    elsewhere) or a mode of :func:`mjtrack.progress.progress_mode`; it counts
    the runs finished and failed, then the tables and figures.

    Returns {"done": ..., "skipped": ..., "failed": ..., "wall_s": ..., "rows": DataFrame}.
    """
    out = Path(out)
    if engine == "ray" and address:  # (before anything is written into out)
        probe_ray(address)
    runs_dir = out / "runs"
    key_path = out / "sweep.json"
    key = sweep.key()
    if key_path.exists():
        try:
            old = json.loads(key_path.read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except ValueError as e:  # (json's errors and UnicodeDecodeError are ValueErrors)
            raise ScenarioError(
                str(key_path), "", f"is not a sweep's record ({e}): remove it, or use another --out"
            ) from None
        old.pop("versions", None)  # (what the sweep was started with: a resume under other versions is allowed)
        old.pop("sets", None)  # (a record: the scenario's sha256 above already tells --set apart)
        # (so is the scenario's path: the same file named from another directory, or absolutely, is the same sweep)
        old.pop("scenario_file", None)
        if old != json.loads(json.dumps({k: v for k, v in key.items() if k != "scenario_file"})):
            raise ScenarioError(
                str(key_path),
                "",
                "this directory holds a different sweep (scenario, --set, grid, "
                "plants, seeds or duration differ): use another --out",
            )
    specs = sweep.specs()
    todo = [s for s in specs if not _finished(runs_dir / f"{s.run_id}.json")]
    workers = workers or os.cpu_count() or 1
    failed = n_done = 0
    t0 = time.perf_counter()
    from ..progress import Progress, progress_mode

    mode = progress if isinstance(progress, str) else progress_mode(progress)
    skipped = len(specs) - len(todo)
    title, unit = ("sweep", "runs") if sweep.kind == "run" else (sweep.kind, "comparisons")
    bar = Progress(
        f"{title} {sweep.scenario.run.name}",
        max(len(todo), 1),
        counts=lambda done, total: (
            f"{done:.0f}/{total:.0f} {unit} ({done - failed:.0f} ok, {failed} failed"
            + (f", {skipped} done before" if skipped else "")
            + ")"
        ),
        mode=mode,
    )
    bar.update(note=f"starting {engine} engine" if todo else "")
    ex = None
    if todo:
        try:  # (an engine that cannot start, e.g. Ray not installed, closes the bar too; Ray's start installs
            # signal handlers of its own, so it starts before ours)
            ex = _executor(engine, min(workers, len(todo)), address)
        except BaseException:
            bar.close("stopped")
            raise
        bar.update(note="")
    try:  # (once the engine has started: one that cannot start leaves nothing in out)
        runs_dir.mkdir(parents=True, exist_ok=True)
        if not key_path.exists():  # with what started it (each run's row has the versions that ran it)
            from ..sim.provenance import versions

            sets = {"sets": sweep.sets} if sweep.sets else {}
            atomic_write(key_path, json.dumps({**key, **sets, "versions": versions()}, indent=2) + "\n")
    except BaseException:
        bar.close("stopped")
        if ex is not None:
            ex.shutdown(cancel_futures=True)
        raise
    # SIGINT and SIGTERM stop the sweep between runs: the workers' runs in flight are abandoned, the
    # tables are written for the runs done, and SweepStopped says how many (a re-run resumes); a second
    # signal stops it at once, the tables as they were
    with deferred_stop_signals() as stop:
        if ex is not None:
            try:
                for spec, row in _completed(ex, todo, engine == "serial", stop):
                    failed += row["status"] != "ok"
                    atomic_write(runs_dir / f"{spec.run_id}.json", json.dumps(json_safe(row)) + "\n")
                    n_done += 1
                    bar.update(n_done)
            except RunInterrupted as e:
                if stop:  # a second signal
                    bar.close("stopped")
                    raise
                stop.append(e.signum)  # (the serial engine's run, stopped between its ticks)
            except BaseException:
                bar.close("stopped")
                raise
            finally:
                with stop_signals_held():  # (a signal in the middle would leave workers behind)
                    if stop:
                        ex.stop()
                    ex.shutdown(cancel_futures=True)
        wall = time.perf_counter() - t0
        try:
            bar.update(note="writing the tables and figures" + (" of the runs done" if stop else ""))
            rows = load_rows(runs_dir, [s.run_id for s in specs])
            if sweep.kind == "fidelity":
                from .fidelity import write_study

                write_study(rows, out, sweep)
            else:
                write_tables(rows, out, sweep)
        finally:
            bar.close("stopped" if stop else "done")
    if stop:  # (also one that came after every run had finished, while the tables were written: said, not dropped)
        n_failed = int((rows["status"] != "ok").sum()) if len(rows) else 0  # (those before included)
        raise SweepStopped(stop[0], skipped + n_done, len(specs), n_failed)
    return {"done": len(todo), "skipped": len(specs) - len(todo), "failed": failed, "wall_s": wall, "rows": rows}


def _completed(ex, todo: list[RunSpec], serial: bool, stop: list[int]):
    """(spec, row) of each run as it finishes, until a stop signal is noted in
    ``stop``; the serial engine runs them one by one here (so progress moves
    after each), the others as submitted."""
    import concurrent.futures as cf

    if serial:
        for spec in todo:
            if stop:
                return
            yield spec, run_one(spec)
        return
    if stop:  # (a signal while the engine started)
        return
    futs = {ex.submit(run_one, s): s for s in todo}
    pending = set(futs)
    while pending and not stop:
        done, pending = cf.wait(pending, timeout=0.2, return_when=cf.FIRST_COMPLETED)
        for f in done:
            spec = futs[f]
            try:
                row = f.result()
            except Exception as e:  # the worker itself died
                row = {**spec.identity(), "status": "failed", "error": f"worker lost: {type(e).__name__}: {e}"}
            yield spec, row
    for f in pending:  # stopped: the runs that finished meanwhile are kept, the others abandoned
        if f.done() and not f.cancelled() and f.exception() is None:
            yield futs[f], f.result()


def _finished(path: Path) -> bool:
    if not path.exists():
        return False
    try:
        return json.loads(path.read_text()).get("status") == "ok"
    except (json.JSONDecodeError, OSError):
        return False


def load_rows(runs_dir: Path, run_ids: list[str]):
    """One row per run (DataFrame, sorted by run id), curves excluded."""
    import pandas as pd

    rows = []
    for rid in run_ids:
        p = runs_dir / f"{rid}.json"
        if p.exists():
            r = json.loads(p.read_text())
            r.pop("curve_mean_error_m", None)
            rows.append(r)
    return pd.DataFrame(rows).sort_values("run_id").reset_index(drop=True) if rows else pd.DataFrame()


def load_curves(runs_dir: Path, run_ids: list[str]) -> dict[str, np.ndarray]:
    out = {}
    for rid in run_ids:
        p = runs_dir / f"{rid}.json"
        if p.exists():
            c = json.loads(p.read_text()).get("curve_mean_error_m")
            if c:
                out[rid] = np.asarray(c, float)
    return out


KEY_METRICS = (
    "mean_error_after_10s_m",
    "mean_state_error_after_10s_m",
    "nees_mean",
    "min_pair_distance_m",
    "max_pairs_within_r",  # (how far each safety claim failed: the worst pair or link is not all of it)
    "max_initial_link_distance_m",
    "max_initial_links_beyond_R",
    "min_lambda2",
    "mean_centre_target_distance_m",
    "saturated_fraction",
    "safety_active_fraction",
    "safety_unresolved_fraction",  # (where the safety layer found no command keeping every barrier)
    "min_distance_to_failed_m",  # (NaN in a run where no UAV failed)
)


def _std(v) -> float:
    """The sample standard deviation (ddof 1) of a column, NaN skipped; scaled
    by its largest value first where the squares would overflow (a diverged
    filter's errors, 1e260 m: pandas' std gives inf for two finite values)."""
    x = v.to_numpy(float)
    x = x[~np.isnan(x)]
    if x.size < 2:
        return float("nan")
    s = float(np.abs(x).max())
    if 1e150 < s < np.inf:
        return s * float(np.std(x / s, ddof=1))
    return float(v.std(ddof=1))


def aggregate(rows, sweep: Sweep):
    """Per grid point and plant: count, failures, mean/std/quantiles of the
    key metrics and the fraction of runs in which each claim held."""
    import pandas as pd

    if rows.empty:
        return pd.DataFrame()
    params = [c for c in rows.columns if c.startswith("param.")]
    out = []
    for (point, plant), g in rows.groupby(["point", "plant"], sort=True):
        ok = g[g["status"] == "ok"]
        rec = {
            "point": point,
            "plant": plant,
            "variant": g["variant"].iloc[0] if "variant" in g else "",
            **{p: g[p].iloc[0] for p in params},
            "runs": len(g),
            "failed": int((g["status"] != "ok").sum()),
        }
        for m in KEY_METRICS:
            v = ok[m].astype(float) if m in ok else pd.Series(dtype=float)
            rec.update(
                {
                    f"{m}.mean": v.mean(),
                    f"{m}.std": _std(v),
                    f"{m}.q10": v.quantile(0.1),
                    f"{m}.median": v.median(),
                    f"{m}.q90": v.quantile(0.9),
                }
            )
        for c in CLAIMS:
            col = f"claim.{c}"
            judged = ok[col].dropna() if col in ok else ok.iloc[:0]  # (None: a run too short to judge it)
            rec[f"{col}.fraction"] = float(judged.astype(bool).mean()) if len(judged) else float("nan")
            rec[f"{col}.judged"] = len(judged)  # (the runs the fraction is over)
        out.append(rec)
    return pd.DataFrame(out)


def write_tables(rows, out: Path, sweep: Sweep) -> None:
    """results.parquet, results.csv, aggregate.csv and the figures, each atomically."""
    if rows.empty:
        return
    with atomic_output(out / "results.parquet") as tmp:
        rows.to_parquet(tmp, index=False)
    atomic_write(out / "results.csv", rows.to_csv(index=False))
    agg = aggregate(rows, sweep)
    atomic_write(out / "aggregate.csv", agg.to_csv(index=False))
    from .sweep_figures import plot_claims, plot_sweep

    plot_sweep(rows, load_curves(out / "runs", list(rows["run_id"])), sweep, out)
    plot_claims(agg, sweep, out)
