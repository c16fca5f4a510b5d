"""The base of every recorder: step records in, column-wise batches of ticks out."""

from __future__ import annotations

from ..core.network import LinkSet
from ..sim.fields import TickBatch
from ..sim.records import RunEnd, RunHeader, StepRecord

__all__ = ["TickConsumer"]


class TickConsumer:
    """A simulation consumer that turns step records into
    :class:`~mjtrack.sim.fields.TickBatch` es of :attr:`batch` ticks and
    hands them to :meth:`ship`; subclasses implement :meth:`open` (with the
    run's header), :meth:`ship` and :meth:`close` (with its end)."""

    batch = 25

    def start(self, header: RunHeader) -> None:
        self.header = header
        self._initial = LinkSet(header.n, header.initial_i, header.initial_j)
        self._params = header.scenario().potential_params()
        self._prev: tuple | None = None  # (speed, heading) of the last tick shipped
        self._recs: list[StepRecord] = []
        self.open(header)

    def __call__(self, rec: StepRecord) -> None:
        self._recs.append(rec)
        if len(self._recs) >= self.batch:
            self._ship_records()

    def finish(self, end: RunEnd) -> None:
        self._ship_records()
        self.close(end)

    def _ship_records(self) -> None:
        recs, self._recs = self._recs, []
        if recs:
            batch = TickBatch.from_records(recs, self._initial, self._prev, self.header.T, params=self._params)
            self._prev = (batch.speed[-1], batch.heading[-1])
            self.ship(batch)

    # -- for subclasses -------------------------------------------------------
    def open(self, header: RunHeader) -> None:
        raise NotImplementedError

    def ship(self, batch: TickBatch) -> None:
        raise NotImplementedError

    def close(self, end: RunEnd) -> None:
        raise NotImplementedError
