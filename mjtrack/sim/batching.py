"""Step records in, column-wise batches of ticks out: once a run, for every consumer that takes batches.

:class:`Batcher` is the one place a run's records become
:class:`~mjtrack.sim.fields.TickBatch` es (the per-tick team metrics, the
energy, the fault columns: :meth:`TickBatch.from_records`).
:class:`TickConsumer` is the base of every consumer that wants batches (the
recorders, the video, :class:`~mjtrack.sim.results.TickCollector`).

:meth:`Simulation.run <mjtrack.sim.loop.Simulation.run>` batches the records
once and hands each batch to every :class:`TickConsumer` it runs, and to its
summary, through :meth:`TickConsumer.take`, so that a run with MCAP, Rerun and
a video computes each tick's metrics once, not once a consumer (at N = 1024
they cost about as much as the rest of the loop beyond physics). Used on its
own, as a plain :class:`~mjtrack.sim.records.Consumer`, a
:class:`TickConsumer` batches its records itself, with the same
:class:`Batcher`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..core.network import LinkSet
from .fields import TickBatch
from .records import RunEnd, RunHeader, StepRecord

__all__ = ["Batcher", "TickConsumer", "BatchFeed"]


class Batcher:
    """Collects step records and makes a :class:`TickBatch` of every ``size``.

    header: the run's; size: ticks a batch (>= 1); covariances: keep M
    (K, N, 4, 4) in the batches. The realised a and w of a batch's first tick
    come from the last tick of the batch before (0 at the run's start).
    """

    def __init__(self, header: RunHeader, size: int, covariances: bool = True):
        if size < 1:
            raise ValueError(f"a batch needs at least one tick, got {size}")
        self.size, self.covariances, self._T = size, covariances, header.T
        self._initial = LinkSet(header.n, header.initial_i, header.initial_j)
        self._params = header.scenario().potential_params()
        self._prev: tuple[Any, Any] | None = None  # (speed, heading) of the last tick batched
        self._recs: list[StepRecord] = []

    def add(self, rec: StepRecord) -> TickBatch | None:
        """Keep ``rec``; the batch when it makes ``size`` ticks, else None."""
        self._recs.append(rec)
        return self.flush() if len(self._recs) >= self.size else None

    def flush(self) -> TickBatch | None:
        """The batch of the records kept so far (None if there are none)."""
        recs, self._recs = self._recs, []
        if not recs:
            return None
        batch = TickBatch.from_records(recs, self._initial, self._prev, self._T, self.covariances, self._params)
        self._prev = (batch.speed[-1], batch.heading[-1])
        return batch


class TickConsumer:
    """A simulation consumer that takes the run as :class:`TickBatch` es of
    :attr:`batch` ticks or a few more (see the module doc); subclasses
    implement :meth:`open` (with the run's header), :meth:`ship` (each batch)
    and :meth:`close` (with its end). :attr:`covariances`: whether its batches
    need M; a batch shared with other consumers may have M anyway, and a
    consumer must not change a batch it was given. A subclass that overrides
    ``__call__`` gets every record there, as any consumer, and batches them
    itself (the loop does not share its batches with it)."""

    batch = 25
    covariances = True

    def start(self, header: RunHeader) -> None:
        self.header = header
        self._batcher = Batcher(header, self.batch, self.covariances)
        self._taken: list[TickBatch] = []  # the loop's batches not yet shipped (fewer than ``batch`` ticks)
        self.open(header)

    def __call__(self, rec: StepRecord) -> None:
        """One record (a consumer run on its own; the loop calls :meth:`take` instead)."""
        batch = self._batcher.add(rec)
        if batch is not None:
            self.ship(batch)

    def take(self, batch: TickBatch) -> None:
        """A batch of the loop's (the records it holds never reach :meth:`__call__`),
        shipped once this consumer holds ``batch`` ticks (the loop's batches are the
        smallest any of its takers asks for)."""
        self._taken.append(batch)
        if sum(len(b) for b in self._taken) >= self.batch:
            self._ship_taken()

    def _ship_taken(self) -> None:
        taken, self._taken = self._taken, []
        if taken:
            self.ship(TickBatch.concat(taken))

    def finish(self, end: RunEnd) -> None:
        self._ship_taken()
        batch = self._batcher.flush()
        if batch is not None:
            self.ship(batch)
        self.close(end)

    @classmethod
    def takes_batches(cls, consumer: Any) -> bool:
        """Whether the loop may hand ``consumer`` its shared batches: a TickConsumer
        whose ``__call__`` is this class's (one that overrides it wants the records)."""
        return isinstance(consumer, cls) and type(consumer).__call__ is cls.__call__

    # -- for subclasses -------------------------------------------------------
    def open(self, header: RunHeader) -> None:
        raise NotImplementedError

    def ship(self, batch: TickBatch) -> None:
        raise NotImplementedError

    def close(self, end: RunEnd) -> None:
        raise NotImplementedError


class BatchFeed:
    """The loop's one batching for several batch takers (objects with
    ``take(batch)``): batches of the smallest ``batch`` any of them asks
    for (25 if none does), with M if any of them wants it (``covariances``)."""

    def __init__(self, header: RunHeader, takers: Sequence[Any]):
        self.takers = list(takers)
        size = min([int(t.batch) for t in self.takers if hasattr(t, "batch")] or [TickConsumer.batch])
        self._batcher = Batcher(header, size, any(getattr(t, "covariances", False) for t in self.takers))

    def add(self, rec: StepRecord) -> None:
        batch = self._batcher.add(rec)
        if batch is not None:
            self._hand(batch)

    def flush(self) -> None:
        """Hand over the records kept so far (at the run's end, before the consumers finish)."""
        batch = self._batcher.flush()
        if batch is not None:
            self._hand(batch)

    def _hand(self, batch: TickBatch) -> None:
        """``batch`` to every taker, also after one of them failed on it (each
        gets every tick, as a consumer with its own records would); then the
        first failure is raised."""
        failed: Exception | None = None
        for t in self.takers:
            try:
                t.take(batch)
            except Exception as e:
                failed = failed or e
        if failed is not None:
            raise failed
