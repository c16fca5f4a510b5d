"""Imperfect networks: the packets between UAVs, and what each UAV hears.

The paper assumes every neighbour's estimate and state arrive every tick.
Here the exchange is explicit. Each tick k every UAV j broadcasts one packet
to the UAVs within range (the links of G(q)): its *estimate* message, the
prior x_bar_j the consensus term of Eq. (3) reads, and its *state* message,
(q_j, p_j), which the controller's neighbour terms of Eq. (15) read. The
packet on each directed link j -> i is delivered or lost:

* loss process (``comms.packet_loss`` = p): ``iid`` loses each packet with
  probability p, independently over directed links and ticks;
  ``gilbert_elliott`` makes each directed link a two-state Markov chain,
  Good (delivered) and Bad (lost), with P(B -> G) = 1 / L_b (bursts of
  L_b = ``comms.mean_burst_ticks`` ticks on average) and
  P(G -> B) = p / (L_b (1 - p)), so its long-run loss rate is p;
* range fading (``comms.fade_start_m`` = d_f): a packet over distance d is
  delivered with probability f(d) = 1 for d <= d_f and
  f(d) = (1 + cos(pi (d - d_f) / (R - d_f))) / 2 on (d_f, R], falling
  smoothly to 0 at R (independent of the loss process; one uniform draw
  u per packet decides both: with Gilbert-Elliott, a packet the chain lets
  through, u >= p_bad, fades if (u - p_bad) / (1 - p_bad), uniform on
  [0, 1) and independent of the chain's step, is >= f(d));
* scheduled link failures: every packet on a failed link (both directions)
  is lost over [t_s, t_s + duration).

A packet sent at k arrives at k + d (``comms.latency_ticks`` = d) and carries
its send tick. What a UAV uses, per channel (``comms.stale_estimate``,
``comms.stale_state``):

* ``drop``: the packets that arrive this tick, as they were sent (d ticks
  old); a neighbour whose packet did not arrive is left out of this tick's
  sums (and of the degree that normalises the consensus gain);
* ``hold``: the last packet received from each neighbour, if at most
  ``comms.max_age_ticks`` old, brought to now with the constant-velocity
  model (position + age T velocity), so a lost packet is bridged by the
  last one. Without faults both are exactly the paper's exchange.

As in the paper, UAV i's neighbours are the UAVs within R (the links of
G(q)): a packet that arrives after its link has broken, or a held message
from a UAV that has left range, is not used.

The faults hit the channels in ``comms.channels`` (one draw per packet for
all of them: a packet carries both messages); the others deliver every
message at once, from the current graph. Draws come from the run's own
``comms`` stream, so turning faults on never shifts the target's or the
sensors' random numbers. Everything is vectorised over the directed links
of G(q), and the payloads of the last ticks are kept once per UAV. Each
tick's per-link work (draws to outcomes, the chains, the packets in flight,
the messages used) is one compiled pass (:func:`.kernels.link_exchange`,
loaded only by runs with faults) that keeps the current links' state in
arrays aligned with them, carried over by merging the sorted link lists;
the per-pair tables hold only the links out of range. The numpy steps it
replaces are kept as its reference (``Network(..., compiled=False)``):
the same draws, the same results.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from .network import DENSE_MAX_N, Graph, pair_keys

__all__ = ["Inbox", "Exchange", "Network", "LinkFailure", "fade_probability", "incidence", "CHANNELS"]

_NEVER = np.iinfo(np.int64).min // 4  # a tick long before any run
_NO_KEYS, _NO_OK = np.empty(0, np.int64), np.empty(0, bool)  # (kernel arguments unused)

#: The two messages of a packet.
CHANNELS = ("estimate", "state")


class LinkFailure(NamedTuple):
    """The link between UAVs a and b carries nothing over ticks [start, stop)."""

    a: int
    b: int
    start: int
    stop: int


class Inbox:
    """What the UAVs use this tick on one channel: one entry per (receiver i,
    sender j) (the order carries no meaning).

    n: UAVs; i, j: (E,) receivers and senders; x: (E, 4) the message brought
    to now ([q, p] of an estimate, or of a state: m and m/s); age: (E,) ticks
    since it was sent. Sums over a receiver's entries are one product with
    the (N, E) incidence matrix for small teams (as :func:`network.link_sum`),
    ``bincount`` s beyond.
    """

    __slots__ = ("_scatter", "age", "i", "j", "n", "x")

    def __init__(
        self, n: int, i: np.ndarray, j: np.ndarray, x: np.ndarray, age: np.ndarray, scatter: np.ndarray | None = None
    ):
        self.n, self.i, self.j, self.x, self.age = n, i, j, x, age
        self._scatter = scatter  # (the inboxes of a tick with the same entries share one: :func:`incidence`)
        if scatter is None and n <= DENSE_MAX_N:
            self._scatter = incidence(n, i)

    @property
    def degree(self) -> np.ndarray:
        """(N,) messages each UAV uses: its neighbours this tick."""
        out: np.ndarray = np.bincount(self.i, minlength=self.n)
        return out

    def sum(self, f: np.ndarray) -> np.ndarray:
        """Per-receiver sums of a per-entry quantity f (E, d) -> (N, d)."""
        if self._scatter is not None:
            dense: np.ndarray = self._scatter @ f
            return dense
        out = np.zeros((self.n, f.shape[1]))  # (float even with no entries, where bincount gives ints)
        for c in range(f.shape[1]):
            out[:, c] = np.bincount(self.i, weights=f[:, c], minlength=self.n)
        return out


def incidence(n: int, i: np.ndarray) -> np.ndarray:
    """(N, E) 1 at (i[e], e), else 0: its product with per-entry values (E, d)
    is their sums per receiver (N, d)."""
    out = np.zeros((n, i.size))
    out[i, np.arange(i.size)] = 1.0
    return out


class Exchange(NamedTuple):
    """One tick of the network, for the controller, the filters and the records.

    delivered: (2L,) for the directed links of G(q) (receivers ``graph.i``,
    senders ``graph.j``), whether this tick's packet gets through (it
    arrives ``latency`` ticks later); edge_age: (2L,) the age, in ticks, of
    the message each receiver uses from each neighbour on the first faulted
    channel in the order of :data:`CHANNELS` (the estimate channel if it is
    faulted, else the state channel) (NaN: none); inboxes: the :class:`Inbox` of each payload block
    (the state message, each estimator's estimate message), None for a block
    whose channel is perfect (use G(q)).
    """

    delivered: np.ndarray
    edge_age: np.ndarray
    inboxes: dict[str, Inbox | None]


def fade_probability(d: np.ndarray, fade_start_m: float, R: float) -> np.ndarray:
    """Delivery probability of a packet over distance d (m): 1 up to
    ``fade_start_m``, a raised cosine down to 0 at R, 0 beyond."""
    x = np.minimum(np.maximum((np.asarray(d, float) - fade_start_m) / (R - fade_start_m), 0.0), 1.0)
    out: np.ndarray = 0.5 * (1.0 + np.cos(np.pi * x))
    return out


class Network:
    """The packets of a run, tick by tick (see the module doc).

    n: UAVs; T: sensor period, s; R: communication range, m; rng: the run's
    ``comms`` stream; blocks: the payload's 4-column blocks as (name,
    channel), each [position (2), velocity (2)] (the state message, and
    the estimate message of each distributed estimator: a packet carries
    them all); packet_loss, loss_model, mean_burst_ticks, fade_start_m,
    latency_ticks, max_age_ticks, channels: as the ``comms`` keys; stale:
    ``drop`` or ``hold``, or one of them per channel; link_failures: the
    scheduled :class:`LinkFailure` s; compiled: exchange with the compiled
    pass of :func:`.kernels.link_exchange` (False: the numpy steps it is
    tested against; the same draws and results).
    """

    def __init__(
        self,
        n: int,
        T: float,
        R: float,
        rng: np.random.Generator,
        blocks: Sequence[tuple[str, str]] = (("state", "state"), ("estimate", "estimate")),
        *,
        packet_loss: float = 0.0,
        loss_model: str = "iid",
        mean_burst_ticks: float = 1.0,
        fade_start_m: float | None = None,
        latency_ticks: int = 0,
        stale: str | dict[str, str] = "drop",
        max_age_ticks: int = 10,
        channels: Sequence[str] = CHANNELS,
        link_failures: Sequence[LinkFailure] = (),
        compiled: bool = True,
    ):
        if loss_model not in ("iid", "gilbert_elliott"):
            raise ValueError(f"unknown loss model {loss_model!r}: iid or gilbert_elliott")
        if isinstance(stale, str):
            stale = dict.fromkeys(CHANNELS, stale)
        stale = {**dict.fromkeys(CHANNELS, "drop"), **stale}
        if not set(stale.values()) <= {"drop", "hold"}:
            raise ValueError(f"unknown stale-message policy in {stale!r}: drop or hold")
        self.n, self.T, self.R, self.rng = n, float(T), float(R), rng
        self.loss, self.loss_model = float(packet_loss), loss_model
        self.fade_start = fade_start_m
        self.latency, self.stale, self.max_age = int(latency_ticks), stale, int(max_age_ticks)
        self.channels = tuple(c for c in CHANNELS if c in channels)  # (fixed order: the records' age is the first's)
        self.blocks = [(name, ch, slice(4 * b, 4 * b + 4)) for b, (name, ch) in enumerate(blocks)]
        # The records' age: of the first faulted channel that carries a block (a run whose estimators share
        # no estimates sends none: its age was the unused estimate channel's, 0, beside held states 0.9 old).
        carried = [c for c in self.channels if any(ch == c for _, ch, _ in self.blocks)]
        self._age_channel: str | None = (carried + list(self.channels) + [None])[0]
        self.failures = list(link_failures)
        self.hold = any(stale[c] == "hold" for c in self.channels)
        # Gilbert-Elliott: P(G -> B) and P(B -> G) per tick (always Bad at a loss rate of 1)
        self._b_to_g = 0.0 if self.loss >= 1.0 else 1.0 / mean_burst_ticks
        self._g_to_b = 1.0 if self.loss >= 1.0 else self.loss * self._b_to_g / (1.0 - self.loss)
        # Per directed pair (flat N x N tables, key = receiver * N + sender, as LinkSet's):
        pairs = n * n
        self._bad = np.zeros(
            pairs if loss_model == "gilbert_elliott" else 0, bool
        )  # Gilbert-Elliott: the chain's state
        ge = loss_model == "gilbert_elliott"  # and the tick it was (so a link back in range catches up)
        self._drawn = np.full(pairs if ge else 0, _NEVER, np.int64)
        self._last = np.full(pairs, _NEVER, np.int64)  # send tick of the newest packet received
        # packets in flight: (send tick, pair keys, delivered) of the last ``latency`` ticks (compiled:
        # the links' keys a N + b, and delivered per directed link)
        self._flight: deque[tuple[int, np.ndarray, np.ndarray]] = deque()
        # every UAV's payload of the last ticks, by tick modulo H (a held message is read from it)
        self._H = self.latency + (self.max_age if self.hold else 0) + 1
        self._ring = np.zeros((len(self.blocks), self._H * n, 4))  # per block, rows slot * N + UAV
        lam = 1.0 - self._g_to_b - self._b_to_g  # the chain's one-step autocorrelation
        self._lam = lam
        # The compiled pass, loaded here: a run with faults pays numba's import (about 0.1 s, once a
        # process) while it is built; a run without them never does. It holds the state of the current
        # links in arrays aligned with them (the tables above keep only the links out of range).
        self._kernel: Any = None
        if compiled:
            from . import kernels

            self._kernel = kernels.link_exchange
            fade = fade_start_m is not None
            self._fp = np.array([self.loss, lam, fade_start_m if fade else 0.0, self.R, self.T])
            first = int(self.stale[self._age_channel] == "hold") if self._age_channel else 0  # (the records' age)
            used = {self.stale[c] for c in self.channels}
            self._ip = np.array(
                [n, 0, 0, self._H, self.max_age, ge, fade, self.latency > 0, first, "drop" in used, "hold" in used,
                 n <= DENSE_MAX_N],
                np.int64,
            )  # fmt: skip
            self._policy = np.array(
                [(self.stale[ch] == "hold") if ch in self.channels else -1 for _, ch, _ in self.blocks], np.int64
            )
            # (block, name, policy) with Python ints: read every tick, and a numpy scalar costs more to index
            self._block_policy = [(b, blk[0], int(p)) for b, (blk, p) in enumerate(zip(self.blocks, self._policy))]
            self._fail = np.array([list(f) for f in self.failures], np.int64).reshape(-1, 4)
            # last tick's links (keys a N + b) and their state (3, 2L): chain, tick drawn, newest send tick
            self._links: tuple[np.ndarray, np.ndarray] = (_NO_KEYS, np.empty((3, 0), np.int64))

    def _lost(self, k: int, graph: Graph, keys: np.ndarray, recv: np.ndarray, send: np.ndarray) -> np.ndarray:
        """(2L,) True where this tick's packet on a directed link is lost."""
        e = recv.size
        if self.loss_model == "gilbert_elliott":
            # Each link's chain, advanced in closed form over the ticks since it was last drawn:
            # P(Bad after m steps | s) = pi_B + (s - pi_B) lambda^m (m = 1 on a link that stayed in range;
            # a link never seen starts from pi_B, the long-run loss rate).
            drawn = self._drawn[keys]
            m = (k - drawn).astype(float)
            s = self._bad[keys].astype(float)
            # (a link never seen: lambda^m = 0, also for lambda = -1, a chain that alternates every tick)
            p_bad = self.loss + (s - self.loss) * np.where(drawn == _NEVER, 0.0, self._lam**m)
            u = self.rng.random(e)
            lost = u < p_bad
            self._bad[keys], self._drawn[keys] = lost, k
            if self.fade_start is not None:  # from the same draw: given Good, (u - p_bad) / (1 - p_bad) is uniform
                dist = np.concatenate([graph.dist, graph.dist])
                rest = (u - p_bad) / np.where(p_bad < 1.0, 1.0 - p_bad, 1.0)
                lost = lost | (rest >= fade_probability(dist, self.fade_start, self.R))
        else:
            p_deliver: float | np.ndarray = 1.0 - self.loss
            if self.fade_start is not None:
                p_deliver = p_deliver * fade_probability(
                    np.concatenate([graph.dist, graph.dist]), self.fade_start, self.R
                )
            lost = self.rng.random(e) >= p_deliver  # one draw per packet
        for f in self.failures:
            if f.start <= k < f.stop:
                lost |= ((recv == f.a) & (send == f.b)) | ((recv == f.b) & (send == f.a))
        out: np.ndarray = lost
        return out

    def exchange(self, k: int, graph: Graph, payload: np.ndarray, alive: np.ndarray | None = None) -> Exchange:
        """Send this tick's packets over G(q) and return what arrives and is used.

        k: tick; graph: G(q) of the live UAVs (a failed UAV has no links, so it
        neither sends nor receives); payload: (N, 4 B) every UAV's blocks
        (see the class doc); alive: (N,) or None (unused: the graph says it).
        One compiled pass (:func:`.kernels.link_exchange`) unless built with
        ``compiled=False``.
        """
        if self._kernel is None:
            return self._exchange_numpy(k, graph, payload)
        n, latency = self.n, self.latency
        e = 2 * graph.a.size
        draws = self.rng.random(e)  # (the numpy path's: one per packet)
        k0 = k - latency
        keys0, ok0 = _NO_KEYS, _NO_OK
        if latency and self._flight and self._flight[0][0] <= k0:
            _, keys0, ok0 = self._flight.popleft()
        ip = self._ip
        ip[1], ip[2] = k, k0
        delivered, ages, ij, x, scatter, keys, state, *count = self._kernel(
            graph.a, graph.b, graph.dist, draws, self._fail, *self._links,
            self._bad, self._drawn, self._last, keys0, ok0, self._ring, payload, self._policy, self._fp, ip,
        )  # fmt: skip
        self._links = keys, state
        if latency:
            self._flight.append((k, keys, delivered))
        boxes: dict[str, Inbox | None] = {}
        for b, name, p in self._block_policy:
            if p < 0:
                boxes[name] = None
                continue
            c = count[p]
            boxes[name] = Inbox(
                n, ij[p, 0, :c], ij[p, 1, :c], x[b, :c], ages[1 + p, :c], scatter[p, :, :c] if scatter.size else None
            )
        return Exchange(delivered, ages[0], boxes)

    def _exchange_numpy(self, k: int, graph: Graph, payload: np.ndarray) -> Exchange:
        """:meth:`exchange` in numpy, step by step (the reference of the compiled pass)."""
        recv, send = graph.i, graph.j  # directed links j -> i: the links (a <- b), then reversed
        keys = pair_keys(recv, send, self.n)
        delivered = ~self._lost(k, graph, keys, recv, send)
        slot = k % self._H
        self._ring[:, slot * self.n : (slot + 1) * self.n] = payload.reshape(self.n, -1, 4).transpose(1, 0, 2)
        # The packets that arrive now: sent ``latency`` ticks ago and delivered; used on the links of G(q).
        if self.latency:
            self._flight.append((k, keys, delivered))
            k0 = k - self.latency
            if self._flight[0][0] <= k0:
                _, keys0, ok0 = self._flight.popleft()
                self._last[keys0[ok0]] = k0
        else:
            k0 = k
            self._last[keys[delivered]] = k
        last = self._last[keys]
        # The messages each policy uses, as indices into the directed links, with their ages and send ticks.
        views: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | int]] = {}
        for policy in {self.stale[c] for c in self.channels}:
            if policy == "drop":  # what arrived this tick
                idx = (last == k0).nonzero()[0]
                views["drop"] = (idx, np.full(idx.size, float(k - k0)), (k0 % self._H) * self.n)
            else:  # the newest message from each neighbour, if not too old
                idx = (last >= k - self.max_age).nonzero()[0]
                sent = last.take(idx)
                views["hold"] = (idx, (k - sent).astype(float), (sent % self._H) * self.n)
        boxes: dict[str, Inbox | None] = {}
        for b, (name, ch, _cols) in enumerate(self.blocks):
            if ch not in self.channels:
                boxes[name] = None
                continue
            policy = self.stale[ch]
            idx, age, row0 = views[policy]
            j = send.take(idx)
            x = self._ring[b].take(row0 + j, axis=0)  # (E, 4): the messages as sent
            if policy == "hold":  # brought to now: position + age T velocity (column by column: faster)
                lead = age * self.T
                x[:, 0] += lead * x[:, 2]
                x[:, 1] += lead * x[:, 3]
            boxes[name] = Inbox(self.n, recv.take(idx), j, x, age)
        # For the records: the age of what each receiver uses on the first faulted channel in use.
        assert self._age_channel is not None  # (a Network has a faulted channel)
        idx, age, _ = views[self.stale[self._age_channel]]
        edge_age = np.full(recv.size, np.nan)
        edge_age[idx] = age
        return Exchange(delivered, edge_age, boxes)
