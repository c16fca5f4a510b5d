"""A run's data in memory: what ``mjtrack.run`` returns and ``mjtrack.load_run`` reads.

:class:`RunData` is one run's header, end, optional summary, and its ticks
as one :class:`~mjtrack.sim.fields.TickBatch`: every field of
:data:`~mjtrack.sim.fields.FIELDS` is an attribute with a leading tick
axis K, with the same name and meaning whether the run was just simulated
or read back from its log.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .batching import TickConsumer
from .fields import TickBatch
from .loop import Simulation
from .records import RunEnd, RunHeader
from .scenario import Scenario

if TYPE_CHECKING:
    import pandas as pd

    from .plants import Plant

__all__ = ["RunData", "TickCollector", "run"]


@dataclass
class RunData:
    """One run: ``header`` (what produced it), ``end`` (how it ended),
    ``summary`` (the ``summary.json`` dict: a value that is not a finite
    number is None there, as in ``mjtrack.analysis.run_metrics``; None for a
    log, see that), ``ticks`` (all of its ticks) and
    ``path`` (its log, or None in memory).

    Every field of ``ticks`` is an attribute: ``t`` (K,), ``q``/``p`` (K, N, 2),
    ``x_hat`` (K, N, 4), ``M`` (K, N, 4, 4), ``a_cmd``/``a_real`` (K, N),
    ``mean_error`` (K,), ``link_i`` (all links), ... (see ``FIELDS``).
    """

    header: RunHeader
    end: RunEnd
    ticks: TickBatch
    summary: dict[str, Any] | None = None
    path: Path | None = None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in ("header", "end", "ticks", "summary", "path"):
            raise AttributeError(name)
        return getattr(self.ticks, name)

    @property
    def n(self) -> int:
        """Number of UAVs N."""
        return self.header.n

    @property
    def t(self) -> Any:
        return self.ticks.t

    @property
    def fields(self) -> tuple[str, ...]:
        return self.ticks.fields

    @property
    def scenario(self) -> Scenario:
        return self.header.scenario()

    def frame(self, table: str) -> pd.DataFrame:
        """Tidy DataFrame: ``uavs``, ``target``, ``team`` or ``links``
        (see :meth:`~mjtrack.sim.fields.TickBatch.frame`)."""
        return self.ticks.frame(table)

    def __repr__(self) -> str:
        h = self.header
        where = f", log={str(self.path)!r}" if self.path else ""
        return (
            f"RunData({h.scenario_name!r}, plant={h.plant!r}, seed={h.seed}, n={h.n}, ticks={len(self.ticks)}{where})"
        )


class TickCollector(TickConsumer):
    """A consumer keeping every tick in memory (batched as it goes), for
    :class:`RunData`. covariances: keep M (K, N, 4, 4) as well."""

    batch = 64

    def __init__(self, covariances: bool = False):
        self.covariances = covariances

    def open(self, header: RunHeader) -> None:
        self._batches: list[TickBatch] = []

    def ship(self, batch: TickBatch) -> None:
        if not self.covariances and "M" in batch.fields:  # (a batch shared with a consumer that wanted M)
            batch = batch.without_covariances()
        self._batches.append(batch)

    def close(self, end: RunEnd) -> None:
        self.end = end
        self.ticks = TickBatch.concat(self._batches)
        self._batches = []


def run(
    scenario: Scenario | str | Path,
    plant: str | Plant = "mujoco",
    seed: int | None = None,
    duration_s: float | None = None,
    covariances: bool = False,
    consumers: tuple = (),
) -> RunData:
    """Run a scenario (object or file path) to its end; returns its :class:`RunData`
    (with ``summary``, what ``summary.json`` holds: NaN and infinities are None,
    as in :func:`mjtrack.analysis.run_metrics` of its log). ``covariances=True``
    keeps M (K, N, 4, 4) too."""
    from ..files import json_safe

    if not isinstance(consumers, (list, tuple)):  # (one consumer given alone: it said "Value after * must be ...")
        raise TypeError(f"run(consumers=...) takes a list or tuple of consumers, got {type(consumers).__name__}")
    col = TickCollector(covariances=covariances)
    summary = Simulation(scenario, plant, seed=seed, duration_s=duration_s).run([col, *consumers])
    return RunData(col.header, col.end, col.ticks, json_safe(summary))
