"""Loading a logged run into memory: ``mjtrack.load_run``.

    run = mjtrack.load_run("out/r/run.mcap")           # arrays, from the log alone
    run.q.shape, run.x_hat.shape, run.M.shape          # (K, N, 2), (K, N, 4), (K, N, 4, 4)
    run.frame("uavs")                                  # tidy DataFrame: one row per tick and UAV

``load_run(path, topics=[...])`` reads only the topics asked for (e.g.
``["/team/metrics"]`` for the team curves of a long, large run), so memory
and time follow what is read. The result is the same
:class:`~mjtrack.sim.results.RunData` that ``mjtrack.run`` returns, with the
same field names (:data:`~mjtrack.sim.fields.FIELDS`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..files import as_path
from ..sim.fields import TickBatch
from ..sim.records import RunEnd
from ..sim.results import RunData
from .logs import LogError, columns_from, decode, iter_messages, log_topics, read_end, read_header, topic_group

__all__ = ["load_run", "LogError"]

#: How a log without its end record ended, as RunData.end says it.
CUT_SHORT = "no end record: the log was cut short (see mjtrack recover)"


def load_run(path: str | Path, topics: Iterable[str] | None = None) -> RunData:
    """Read a ``run.mcap`` into a :class:`~mjtrack.sim.results.RunData` (default: every numeric topic).

    A log cut short (no index) is read up to its last complete chunk, with a
    warning (its ``end`` then says ``completed = False``); ticks missing a
    topic at the end are dropped so that every array has the same K.
    """
    path = as_path(path, "load_run")
    header = read_header(path)
    known = log_topics(header)
    topics = (topics,) if isinstance(topics, str) else tuple(topics or known)  # (one topic, as a string)
    bad = [t for t in topics if t not in known]
    if bad:
        raise LogError(f"{path}: unknown topic(s) {', '.join(bad)}; choose from {', '.join(known)}")
    per: dict[str, tuple[list[float], list[dict[str, np.ndarray]]]] = {tp: ([], []) for tp in topics}
    for topic, t, dec in iter_messages(path, topics):
        ts, vals = per[topic]
        ts.append(t)
        vals.append(decode(topic_group(topic) or "", dec))
    K = min(len(v[0]) for v in per.values())
    if K == 0:
        raise LogError(f"{path}: no complete tick in the log")
    if any(len(v[0]) != K for v in per.values()):
        warnings.warn(f"{path}: topics end at different ticks (cut short?): keeping the first {K}", stacklevel=2)
    ticks = [{tp: per[tp][1][k] for tp in topics} for k in range(K)]
    cols, offsets = columns_from(ticks, topics)
    times = np.asarray(per[topics[0]][0][:K])
    end = read_end(path) or RunEnd(completed=False, ticks=K, wall_time_s=float("nan"), reason=CUT_SHORT)
    return RunData(header, end, TickBatch(np.arange(K), times, cols, offsets), None, path)
