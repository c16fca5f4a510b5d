"""Discrete events detected from successive step records.

An :class:`EventDetector` compares each tick with the one before and reports
what changed: a link formed or lost (an *initial* link lost is a warning, as
the controller promises to keep it), a pair closing within the repulsion
distance r_a (and, as an error, within the safety distance r), a UAV starting
to saturate its inputs; and, in a run with faults, a UAV failing, a scheduled
link failure starting and ending, and an outage: a link through which no
packet has got for ``outage_ticks`` ticks in a row (a loss burst), and its end.
The comparisons are set operations on integer pair keys, vectorised over links.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.network import pair_keys

__all__ = ["Event", "EventDetector", "INFO", "WARNING", "ERROR"]

# Levels as in foxglove.Log (and Python logging, divided by ten).
INFO, WARNING, ERROR = 2, 3, 4


@dataclass(frozen=True)
class Event:
    t: float
    level: int
    kind: str  # link_formed, link_lost, initial_link_lost, within_r_a, within_r, saturation,
    # uav_failed, link_failed, link_restored, outage, outage_over
    message: str


def _in_sorted(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) bool: which of a's values are in b, both sorted and unique (as
    a graph's link keys are: a < b, each link once). A binary search each:
    np.isin and np.setdiff1d sort both again, 3x the cost at 10^4 links a tick."""
    if not b.size:
        return np.zeros(a.size, bool)
    pos = np.minimum(np.searchsorted(b, a), b.size - 1)
    out: np.ndarray = b[pos] == a
    return out


class EventDetector:
    """Stateful: call with each :class:`~mjtrack.sim.fields.Tick` in order;
    returns the events at that tick. Ticks where nothing changed cost a few
    array comparisons.

    n: UAVs; r_a, r: repulsion and safety distances, m; initial_i, initial_j:
    links of G_0; link_failures: the scheduled (a, b, t_start, t_end) (s);
    outage_ticks: ticks without a packet through a link that make an outage.
    """

    def __init__(
        self,
        n: int,
        r_a: float,
        r: float,
        initial_i: np.ndarray,
        initial_j: np.ndarray,
        link_failures: tuple[tuple[int, int, float, float], ...] = (),
        outage_ticks: int = 10,
    ):
        self.n, self.r_a, self.r = n, r_a, r
        self._failures = sorted(
            [
                (t0, WARNING, "link_failed", (a, b), f"link failed (scheduled): UAV {a} - UAV {b}")
                for a, b, t0, _ in link_failures
            ]
            + [
                (t1, INFO, "link_restored", (a, b), f"link restored: UAV {a} - UAV {b}")
                for a, b, _, t1 in link_failures
            ]
        )
        self.outage_ticks = int(outage_ticks)
        self._silent_keys = np.empty(0, np.int64)  # links with ticks of no packet through, and how many
        self._silent = np.empty(0, np.int64)
        self._alive: np.ndarray | None = None
        self._initial = np.sort(pair_keys(initial_i, initial_j, n))
        self._links = self._initial
        self._close_a = self._close_r = np.empty(0, np.int64)
        self._sat = np.zeros(n, bool)
        self._raw: tuple | None = None  # link_i, link_j bytes of the last tick
        self._keys = self._initial
        self._d_order = np.arange(self._initial.size)

    def batch(self, b) -> list[list[Event]] | None:
        """The events of every tick of the :class:`~mjtrack.sim.fields.TickBatch`
        b, found for the whole batch at once (a list per tick, as calling the
        detector with each tick in turn gives, and the state moved past b), or
        None, the state untouched, where b needs the per-tick path: its links
        change (or are not the last tick's, in the same order), it has
        faults, or a scheduled link failure falls in it. A per-tick call
        costs about 60 us: at N = 4, most of an MCAP worker's time per tick
        after the messages."""
        K = len(b)
        if not K or self._raw is None or "alive" in b.fields:
            return None
        if self._failures and self._failures[0][0] <= float(b.t[-1]) + 1e-9:
            return None
        L = len(self._raw[0]) // b.link_i.itemsize
        if b.link_i.size != K * L or (np.diff(b.link_offsets) != L).any():
            return None
        prev_i = np.frombuffer(self._raw[0], b.link_i.dtype)
        prev_j = np.frombuffer(self._raw[1], b.link_j.dtype)
        if L and not ((b.link_i.reshape(K, L) == prev_i).all() and (b.link_j.reshape(K, L) == prev_j).all()):
            return None
        t = b.t.tolist()
        out: list[list[Event]] = [[] for _ in range(K)]
        keys = self._keys
        dist = b.link_dist.reshape(K, L)[:, self._d_order]  # (K, L) in key order
        if self._close_a.size or (dist.size and dist.min() < self.r_a):
            for attr, close, kind, level, what in (
                ("_close_a", dist < self.r_a, "within_r_a", INFO, f"closer than r_a = {self.r_a:g} m"),
                ("_close_r", dist <= self.r, "within_r", ERROR, f"within safety distance r = {self.r:g} m"),
            ):
                before = _in_sorted(keys, getattr(self, attr))
                new = close & ~np.concatenate([before[None], close[:-1]])  # pairs that came within, per tick
                for k, m in zip(*new.nonzero()):
                    out[k].append(Event(t[k], level, kind, f"{self._pair(keys[m])} {what} ({dist[k, m]:.1f} m)"))
                setattr(self, attr, keys[close[-1]])
        sat = np.asarray(b.saturated, bool).reshape(K, self.n)
        started = sat & ~np.concatenate([self._sat[None], sat[:-1]])
        for k, u in zip(*started.nonzero()):
            out[k].append(
                Event(
                    t[k],
                    INFO,
                    "saturation",
                    f"UAV {u} saturating its inputs (a = {b.a_cmd[k, u]:.2f} m/s^2, w = {b.w_cmd[k, u]:.3f} rad/s)",
                )
            )
        self._sat = sat[-1].copy()
        return out

    def _pair(self, key) -> str:
        return f"UAV {int(key) // self.n} - UAV {int(key) % self.n}"

    def __call__(self, tick) -> list[Event]:
        t = tick.t
        d = tick.link_dist
        out: list[Event] = []
        dead = None
        if tick.has("alive"):  # a run with faults: its UAV failures first (they explain the links they take along)
            out += self._faults(tick, t)
            dead = ~np.asarray(tick.alive, bool)
        raw = (tick.link_i.tobytes(), tick.link_j.tobytes())
        if raw != self._raw:  # the links as given changed (same links in the same order: nothing to do)
            keys = pair_keys(tick.link_i, tick.link_j, self.n)
            sorted_ = keys.size < 2 or bool((keys[1:] > keys[:-1]).all())  # (a graph's own order is)
            order = np.arange(keys.size) if sorted_ else np.argsort(keys)
            keys = keys if sorted_ else keys[order]
            self._keys, self._d_order, self._raw = keys, order, raw
            if keys.tobytes() != self._links.tobytes():
                for k in keys[~_in_sorted(keys, self._links)]:
                    out.append(Event(t, INFO, "link_formed", f"link formed: {self._pair(k)}"))
                lost = self._links[~_in_sorted(self._links, keys)]
                for k, was_initial in zip(lost, _in_sorted(lost, self._initial)):
                    gone = [u for u in divmod(int(k), self.n) if dead is not None and dead[u]]
                    if gone:  # (not the team's to keep any more: the claims are over the live UAVs)
                        out.append(Event(t, INFO, "link_lost", f"link lost with failed UAV {gone[0]}: {self._pair(k)}"))
                    elif was_initial:
                        out.append(Event(t, WARNING, "initial_link_lost", f"initial link lost: {self._pair(k)}"))
                    else:
                        out.append(Event(t, INFO, "link_lost", f"link lost: {self._pair(k)}"))
                self._links = keys
        keys, d = self._keys, d[self._d_order]
        # Close pairs: nothing to compare when no pair is, or was, within r_a (the common case).
        if self._close_a.size or (d.size and d.min() < self.r_a):
            for attr, close, kind, level, what in (
                ("_close_a", keys[d < self.r_a], "within_r_a", INFO, f"closer than r_a = {self.r_a:g} m"),
                ("_close_r", keys[d <= self.r], "within_r", ERROR, f"within safety distance r = {self.r:g} m"),
            ):
                before = getattr(self, attr)
                if close.tobytes() != before.tobytes():
                    new = close[~_in_sorted(close, before)]
                    if new.size:  # (keys are sorted: each new pair's distance by a binary search)
                        dist = d[np.searchsorted(keys, new)].tolist()
                        out += [Event(t, level, kind, f"{self._pair(k)} {what} ({x:.1f} m)") for k, x in zip(new, dist)]
                    setattr(self, attr, close)
        sat = np.asarray(tick.saturated, bool)
        started = sat & ~self._sat
        for u in started.nonzero()[0]:
            out.append(
                Event(
                    t,
                    INFO,
                    "saturation",
                    f"UAV {u} saturating its inputs (a = {tick.a_cmd[u]:.2f} m/s^2, w = {tick.w_cmd[u]:.3f} rad/s)",
                )
            )
        self._sat = sat.copy()
        while self._failures and self._failures[0][0] <= t + 1e-9:
            _t0, level, kind, (a, b), msg = self._failures.pop(0)
            if not np.isin([a * self.n + b, b * self.n + a], self._keys).any():  # (a pair out of range)
                level, msg = INFO, f"{msg} (not linked now)"
            out.append(Event(t, level, kind, msg))
        return out

    def _faults(self, tick, t: float) -> list[Event]:
        out: list[Event] = []
        alive = np.asarray(tick.alive, bool)
        if self._alive is not None:
            for u in (self._alive & ~alive).nonzero()[0]:
                out.append(Event(t, ERROR, "uav_failed", f"UAV {u} failed: silent from now on"))
        elif not alive.all():
            for u in (~alive).nonzero()[0]:
                out.append(Event(t, ERROR, "uav_failed", f"UAV {u} failed: silent from now on"))
        self._alive = alive.copy()
        # outages: consecutive ticks with no packet through a link (in either direction)
        keys = pair_keys(tick.link_i, tick.link_j, self.n)
        pos = np.searchsorted(self._silent_keys, keys)
        pos = np.minimum(pos, max(self._silent_keys.size - 1, 0))
        before = np.where(self._silent_keys[pos] == keys, self._silent[pos], 0) if self._silent_keys.size else 0
        before = np.broadcast_to(before, keys.shape)
        dark = np.asarray(tick.link_delivered) == 0
        now = np.where(dark, before + 1, 0)
        for k in keys[now == self.outage_ticks]:
            out.append(
                Event(t, WARNING, "outage", f"outage: no packet through {self._pair(k)} for {self.outage_ticks} ticks")
            )
        for k, m in zip(keys[(before >= self.outage_ticks) & ~dark], before[(before >= self.outage_ticks) & ~dark]):
            out.append(Event(t, INFO, "outage_over", f"packets through {self._pair(k)} again after {int(m)} ticks"))
        order = np.argsort(keys)
        self._silent_keys, self._silent = keys[order], now[order]
        return out
