"""Safety layers for the controllers: filters on the commanded (a_i, w_i).

Fixed-wing UAVs cannot stop (p_v >= p_v,min) and turn at most w_max, so
keeping two of them apart takes seconds of look-ahead, not one tick: a
one-step control-barrier condition on the distance has relative degree two
in (a, w) and is not enough when the closing speed is 60 m/s and the turn
radius 70-100 m. Both filters here look ahead, are local (a UAV uses its
neighbours' positions and ground velocities only) and vectorised over UAVs,
and pick, where the nominal command breaks a barrier, from candidate
commands spanning the limits (:class:`CommandSet`, the same rule in both):

- :class:`LookaheadFilter` (``control.safety = "lookahead"``): a sampled-data
  barrier. It flies each candidate through the unicycle of Eq. (10) over the
  horizon and checks the predicted distances at every sample.
- :class:`BarrierFilter` (``control.safety = "cbf"``): a closed-form control
  barrier function per link, on the closest approach that the pair's
  straight-line motion predicts; linear in (a_i, w_i), so each candidate costs
  two multiply-adds a link. It is several times cheaper than the look-ahead.

What both guarantee: every command they output is within the input limits,
and a UAV whose barriers all hold is left alone (bit-identical: the filter is
silent). What they do not: the prediction assumes neighbours fly straight
(each neighbour's filter reacts too, and both UAVs of a pair react at once,
each expecting the other not to), and when no candidate clears a barrier
(three UAVs closing from three sides, a pair already inside r) they only do
their best. They are filters, not proofs: the team-size study in the README
measures how often they keep r.
"""

from __future__ import annotations

import numpy as np

from .control import ControlCommand
from .network import DENSE_MAX_N, Graph

__all__ = ["CommandSet", "LookaheadFilter", "BarrierFilter", "SafetyLayer", "safety_layer", "SAMPLE_STEP_S"]

#: The filter's sampling step along its horizon, s (the horizon is a whole number of them).
SAMPLE_STEP_S = 0.5


class CommandSet:
    """What both filters share: the limits, the candidate commands, the choice
    rule, and the call (numpy for small teams, a compiled kernel beyond).

    accel_limits, turn_rate_limits, speed_limits: the UAVs' input limits
    (m/s^2, rad/s) and speed limits (m/s). The candidates are every a in
    {a_min, 0, a_max} with every w in {w_min, w_min/2, 0, w_max/2, w_max}
    (``cand_a``, ``cand_w``, (C,) = (15,), a major).
    """

    #: Weight of a unit of summed shortfall against the distance from nominal (at most 2, the two spans):
    #: beyond 2 / 100 of a unit of shortfall, the smaller shortfall wins whatever the distance.
    SHORTFALL_WEIGHT = 100.0

    def __init__(
        self,
        accel_limits: tuple[float, float],
        turn_rate_limits: tuple[float, float],
        speed_limits: tuple[float, float],
    ):
        self.a_lim, self.w_lim, self.v_lim = accel_limits, turn_rate_limits, speed_limits
        a_lo, a_hi = accel_limits
        w_lo, w_hi = turn_rate_limits
        a_set, w_set = np.array([a_lo, 0.0, a_hi]), np.array([w_lo, w_lo / 2, 0.0, w_hi / 2, w_hi])
        self.a_set, self.w_set = a_set, w_set
        self.cand_a = np.repeat(a_set, w_set.size)  # (C,): every a with every w, a major
        self.cand_w = np.tile(w_set, a_set.size)
        self._scale = np.array([max(a_hi - a_lo, 1e-9), max(w_hi - w_lo, 1e-9)])
        # the largest planar acceleration (along-track a, cross-track p_v w), m/s^2
        self.u_max = float(np.hypot(max(abs(a_lo), abs(a_hi)), speed_limits[1] * max(abs(w_lo), abs(w_hi))))

    def __call__(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        """The filtered command and (N,) where the filter changed it.

        q, p: (N, 2) positions and ground velocities, m and m/s; speed,
        theta: (N,) airspeed and air heading, m/s and rad; cmd: the nominal
        command (within the limits); graph: G(q); initial_mask: (L,) which of
        its links are G_0's.
        Teams beyond :data:`~mjtrack.core.network.DENSE_MAX_N` go through the
        compiled kernel (the same numbers, bit for bit), small ones through numpy.
        """
        if q.shape[0] > DENSE_MAX_N:
            return self._filter_compiled(q, p, speed, theta, cmd, graph, initial_mask)
        return self._filter_numpy(q, p, speed, theta, cmd, graph, initial_mask)

    def _filter_numpy(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        raise NotImplementedError  # (each filter's own: numpy, vectorised; the compiled kernel's reference)

    def _filter_compiled(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        raise NotImplementedError  # (each filter's own kernel, for large teams)

    def _choose(
        self, cmd: ControlCommand, who: np.ndarray, bad: np.ndarray, total: np.ndarray, ca: np.ndarray, cw: np.ndarray
    ) -> tuple[ControlCommand, np.ndarray]:
        """The filtered command: each UAV of ``who`` (W,), whose nominal command
        breaks its barriers by ``bad`` (N,), takes the candidate (ca, cw) ((C,)
        or (W, C)) with the smallest summed shortfall ``total`` (W, C), ties
        going to the one nearest the nominal (the first on exact ties), and
        only where that shortfall is smaller than the nominal's. The command's
        ``unresolved`` marks the UAVs of ``who`` that no candidate clears (every
        total > 0): the layer's guarantee is void there, and the run counts it."""
        n = cmd.a.size
        dist = np.abs(ca - cmd.a[who, None]) / self._scale[0] + np.abs(cw - cmd.w[who, None]) / self._scale[1]
        best = np.argmin(total * self.SHORTFALL_WEIGHT + dist, axis=1)
        rows = np.arange(who.size)
        improve = total[rows, best] < bad[who]
        a, w = cmd.a.copy(), cmd.w.copy()
        chosen = who[improve]
        a[chosen] = np.broadcast_to(ca, total.shape)[rows[improve], best[improve]]
        w[chosen] = np.broadcast_to(cw, total.shape)[rows[improve], best[improve]]
        active = np.zeros(n, bool)
        active[chosen] = True
        unresolved = np.zeros(n, bool)
        unresolved[who] = total.min(axis=1) > 0.0
        return ControlCommand(cmd.u, a, w, cmd.saturated, active, unresolved), active


class LookaheadFilter(CommandSet):
    """The sampled-data look-ahead barrier (``control.safety = "lookahead"``).

    1. Each UAV i predicts its own motion over ``horizon_s`` under a command
       held constant (the unicycle of Eq. (10), speed clipped to its limits,
       flown through the air and carried by it: plus its drift p_i - p_v,i
       (cos theta_i, sin theta_i), the wind as its ground and air velocities
       give it) and each neighbour j's as a straight line at its current
       ground velocity p_j (what j broadcasts; j's own filter reacts too). The
       barrier for a pair is its predicted distance staying above ``r +
       margin_m`` at every sample, and for a link of G_0 below ``R - margin_m``.
    2. If the nominal command (the controller's, within the input limits)
       keeps every barrier, it is used unchanged.
    3. Otherwise UAV i picks, among the candidates of :class:`CommandSet`, the
       one with the smallest predicted violation (summed over its neighbours,
       the largest shortfall in metres of each), ties going to the one nearest
       the nominal command.

    r, R: safety distance and communication range, m; accel_limits,
    turn_rate_limits, speed_limits: the UAVs' input and speed limits;
    horizon_s: look-ahead of the r barrier, s; link_horizon_s: the shorter
    look-ahead of the R barrier (the paper's attraction acts on a stretched
    link within it, and a straight-line neighbour over seconds flags links
    that are not at risk); dt_s: the sampling step, s; margin_m: kept inside
    r and R, m.
    """

    def __init__(
        self,
        *,
        r: float,
        R: float,
        accel_limits: tuple[float, float],
        turn_rate_limits: tuple[float, float],
        speed_limits: tuple[float, float],
        horizon_s: float = 4.0,
        dt_s: float = SAMPLE_STEP_S,
        margin_m: float = 10.0,
        link_horizon_s: float = 1.0,
    ):
        super().__init__(accel_limits, turn_rate_limits, speed_limits)
        self.r_safe, self.R_safe = r + margin_m, R - margin_m
        self.dt = dt_s
        self.steps = max(1, round(horizon_s / dt_s))
        # how far a UAV can leave its straight line over the horizon: 1/2 u_max H^2
        self.deviation = 0.5 * self.u_max * (self.steps * self.dt) ** 2
        self.link_steps = max(1, min(self.steps, round(link_horizon_s / dt_s)))
        # the screen's thresholds (see _screen): a closest approach below sqrt(close2), a link stretching beyond
        # ``stretch`` over the link horizon
        self.H, self.H_link = self.dt * self.steps, self.dt * self.link_steps
        self.close2 = (self.r_safe + self.deviation) ** 2
        self.stretch = self.R_safe - 0.5 * self.u_max * self.H_link**2

    def _own_paths(
        self, q: np.ndarray, speed: np.ndarray, theta: np.ndarray, a: np.ndarray, w: np.ndarray, drift: np.ndarray
    ) -> np.ndarray:
        """Predicted positions (2, S, ...), x then y in m, at the samples t =
        dt, 2 dt, ... under constant a, w (arrays broadcastable with speed and
        theta; q and drift are (U, 2) and broadcast along their first axis).

        The unicycle flies through the air (speed and theta are air-relative
        in a wind) and the air carries it: the path is the air path plus
        ``drift`` t, the ground velocity minus the air velocity now (the wind,
        and any side-slip), held over the horizon as the neighbours' ground
        velocities are.

        Midpoint steps of the unicycle (Eq. (10), speed clipped): the heading
        at the step's midpoint is a unit vector that a constant turn rate
        rotates by the same w dt each step, so cos and sin are taken once and
        each step is a 2 x 2 rotation. The rotation is written out in real
        arithmetic (not as a complex product): numpy multiplies long complex
        arrays with fused multiply-adds and short ones without, so a complex
        phasor would round differently with the team size, and the compiled
        kernel of large teams (:func:`.kernels.lookahead_filter`) repeats these
        exact operations."""
        shape = np.broadcast(speed, a).shape
        v = np.broadcast_to(speed, shape).astype(float)
        h = 0.5 * self.dt
        ct, st = np.cos(theta), np.sin(theta)
        ch, sh = np.cos(h * w), np.sin(h * w)  # half a step's turn: the first midpoint
        tc, ts = ch * ch - sh * sh, 2.0 * sh * ch  # a whole step's: twice the half (no second cos, sin)
        hx = np.broadcast_to(ct * ch - st * sh, shape)
        hy = np.broadcast_to(ct * sh + st * ch, shape)
        col = q.shape[:1] + (1,) * (len(shape) - 1)
        x, y = q[:, 0].reshape(col), q[:, 1].reshape(col)
        dx, dy = drift[:, 0].reshape(col), drift[:, 1].reshape(col)
        out = np.empty((2, self.steps, *shape))
        lo, hi = self.v_lim
        for s in range(self.steps):
            v_next = np.minimum(np.maximum(v + a * self.dt, lo), hi)
            step = h * (v + v_next)
            x = x + step * hx
            y = y + step * hy
            t = self.dt * (s + 1.0)
            out[0, s] = x + t * dx  # (a zero drift adds exactly nothing)
            out[1, s] = y + t * dy
            v, hx, hy = v_next, hx * tc - hy * ts, hx * ts + hy * tc
        return out

    @staticmethod
    def drift(p: np.ndarray, speed: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """(N, 2) ground velocity p minus air velocity speed (cos theta, sin
        theta), m/s: the wind at each UAV as its own air data and ground track
        give it (zero to the bit on the kinematic plant, whose p is computed
        the same way)."""
        out: np.ndarray = p - speed[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        return out

    def _violation(
        self, own: np.ndarray, row: np.ndarray, other: np.ndarray, d0: np.ndarray, initial: np.ndarray
    ) -> np.ndarray:
        """Largest barrier shortfall (m) over the samples of each (UAV-side link, candidate).

        own: (2, S, U, C), the UAVs' predicted positions (x, y) per
        candidate; row: (E,) each link's UAV as a row of ``own``; other: (2,
        S, E), the neighbour's straight-line positions; d0: (E,) the pair's
        distance now; initial: (E,) the link belongs to G_0. A barrier
        already broken now counts only where it gets worse (a pair inside
        r + margin must not close further, an initial link beyond R - margin
        must not stretch further). Returns (E, C)."""
        # One sample at a time: the (E, C) working set stays in cache where (S, E, C) would not.
        # Squared distances throughout; the square root is monotone, so it is taken after the min / max.
        closest = far2 = None
        for s in range(self.steps):
            x = own[0, s].take(row, axis=0)
            x -= other[0, s][:, None]
            y = own[1, s].take(row, axis=0)
            y -= other[1, s][:, None]
            d2 = x * x
            d2 += y * y
            closest = d2 if closest is None else np.minimum(closest, d2, out=closest)
            if s < self.link_steps:
                far2 = d2.copy() if far2 is None else np.maximum(far2, d2, out=far2)
        assert closest is not None and far2 is not None
        short = np.minimum(self.r_safe, d0)[:, None] - np.sqrt(closest)
        far = np.sqrt(far2) - np.maximum(self.R_safe, d0)[:, None]
        far *= initial[:, None]
        out: np.ndarray = np.maximum(np.maximum(short, far), 0.0)
        return out

    def thresholds(self, speed: np.ndarray) -> tuple[float, float]:
        """The screen's thresholds for UAVs at airspeeds ``speed`` (N,), m/s:
        (close2, m^2, the squared closest approach below which a pair is at
        risk; stretch, m, the length beyond which an initial link is).

        Within the speed limits a UAV leaves its straight line by at most
        ``deviation`` (1/2 u_max H^2) over the horizon. A UAV beyond a limit
        is clipped back to it at once (:meth:`_own_paths`), a jump in speed
        no acceleration limit bounds, which moves it along its track by up
        to that excess times t more: the thresholds widen by the team's
        largest excess over each horizon."""
        lo, hi = self.v_lim
        excess = max(lo - float(speed.min()), float(speed.max()) - hi, 0.0) if speed.size else 0.0
        if not excess:
            return self.close2, self.stretch
        return (self.r_safe + self.deviation + excess * self.H) ** 2, self.stretch - excess * self.H_link

    def _screen(self, graph: Graph, p: np.ndarray, initial_mask: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """The links whose barriers some command could break over the horizon:
        the neighbour flies straight and the UAV leaves its straight line by at
        most ``deviation`` (half its largest acceleration times the horizon
        squared; more beyond a speed limit: :meth:`thresholds`), so a pair whose
        straight-line distance stays above r + margin + deviation, and an
        initial link whose stays below R - margin - that over the link horizon,
        is safe whatever the command. The bound is the same from both ends: one
        closest-approach formula per link."""
        close2, stretch_m = self.thresholds(speed)
        H, H_link = self.H, self.H_link
        dqx, dqy = graph.dq[:, 0], graph.dq[:, 1]
        dv = p.take(graph.b, axis=0) - p.take(graph.a, axis=0)
        dvx, dvy = dv[:, 0], dv[:, 1]
        vv = np.maximum(dvx * dvx + dvy * dvy, 1e-12)
        t_star = np.minimum(np.maximum(-(dqx * dvx + dqy * dvy) / vv, 0.0), H)
        cx, cy = dqx + t_star * dvx, dqy + t_star * dvy  # closest approach over the horizon (squared below)
        risky = cx * cx + cy * cy < close2
        fx, fy = dqx + H_link * dvx, dqy + H_link * dvy  # the link's end of the link horizon
        stretch = np.maximum(graph.dist, np.sqrt(fx * fx + fy * fy)) > stretch_m
        risky |= initial_mask & stretch
        out: np.ndarray = risky.nonzero()[0]
        return out

    def _filter_compiled(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        """:meth:`__call__` through :func:`.kernels.lookahead_filter` (large teams)."""
        from . import kernels  # (numba: loaded by large teams only)

        close2, stretch = self.thresholds(speed)
        a, w, active, unresolved, changed = kernels.lookahead_filter(
            q, p, speed, theta, cmd.a, cmd.w, graph.a, graph.b, graph.dq, graph.dist,
            initial_mask,
            a_set=self.a_set, w_set=self.w_set, scale=(float(self._scale[0]), float(self._scale[1])),
            r_safe=self.r_safe, R_safe=self.R_safe, speed_limits=self.v_lim, dt=self.dt, steps=self.steps,
            link_steps=self.link_steps, H=self.H, H_link=self.H_link, close2=close2, stretch=stretch,
            weight=self.SHORTFALL_WEIGHT,
        )  # fmt: skip
        if not changed:  # no nominal command broke a barrier: the very same command
            return cmd, active
        return ControlCommand(cmd.u, a, w, cmd.saturated, active, unresolved), active

    def _filter_numpy(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        """:meth:`__call__` in numpy, vectorised over UAVs and links (small
        teams, and the reference of the compiled kernel)."""
        n = q.shape[0]
        active = np.zeros(n, bool)
        if not graph.a.size:
            return cmd, active
        keep = self._screen(graph, p, initial_mask, speed)
        if not keep.size:
            return cmd, active
        # Each link at risk seen from both ends: the UAV (side) against its neighbour (other).
        a_, b_ = graph.a[keep], graph.b[keep]
        side, other = np.concatenate([a_, b_]), np.concatenate([b_, a_])
        init = np.concatenate([initial_mask[keep], initial_mask[keep]])
        d0 = np.concatenate([graph.dist[keep], graph.dist[keep]])
        t = self.dt * np.arange(1, self.steps + 1)[:, None]
        straight = q.T[:, None] + t * p.T[:, None]  # (2, S, N): what each UAV's neighbours expect of it
        uavs = np.bincount(side, minlength=n).nonzero()[0]
        rows = np.empty(n, np.intp)  # each UAV's row in ``uavs`` (a gather: no sort)
        rows[uavs] = np.arange(uavs.size)
        drift = self.drift(p, speed, theta)
        nominal = self._own_paths(q[uavs], speed[uavs], theta[uavs], cmd.a[uavs], cmd.w[uavs], drift[uavs])  # (2, S, U)
        row = rows[side]
        viol = self._violation(nominal[..., None], row, straight[:, :, other], d0, init)[:, 0]  # (E,)
        bad = np.bincount(side, weights=viol, minlength=n)
        who = (bad > 0).nonzero()[0]
        if not who.size:
            return cmd, active
        # The UAVs whose nominal command breaks a barrier: try every candidate.
        sel = (bad[side] > 0).nonzero()[0]
        rows[who] = np.arange(who.size)
        row = rows[side[sel]]  # each selected link's UAV, as a row of ``who``
        own = self._own_paths(
            q[who], speed[who][:, None], theta[who][:, None], self.cand_a[None], self.cand_w[None], drift[who]
        )
        cand_viol = self._violation(own, row, straight[:, :, other[sel]], d0[sel], init[sel])  # (E, C)
        n_c = self.cand_a.size
        total = np.bincount((row[:, None] * n_c + np.arange(n_c)).ravel(), cand_viol.ravel(), who.size * n_c)
        total = total.reshape(who.size, n_c)  # (W, C): each UAV's summed shortfall per candidate
        return self._choose(cmd, who, bad, total, self.cand_a, self.cand_w)


class BarrierFilter(CommandSet):
    """A closed-form control barrier function per link (``control.safety = "cbf"``).

    For a pair (i, j), with q_ij = q_j - q_i and p_ij = p_j - p_i (ground
    positions and velocities, m and m/s), the straight-line relative motion
    comes closest at t* = clip(-q_ij . p_ij / |p_ij|^2, 0, H), at
    c = q_ij + t* p_ij. Two barriers, each a predicted distance:

    - the r barrier, every link: h = |c| - (r + margin);
    - the R barrier, links of G_0: h = (R - margin) - |f|, f = q_ij + H_R p_ij
      (the link's length H_R = ``link_horizon_s`` ahead).

    With j flying straight (p_j' = 0) and i's planar acceleration
    u_i = a_i e_i + p_v,i w_i n_i (e_i = (cos theta_i, sin theta_i) its air
    heading, n_i = e_i turned by +90 degrees: the unicycle of Eq. (10); a
    steady wind adds no acceleration), each barrier's derivative is affine in
    u_i: h' = n . p_ij - lever (n . u_i), with n = c / |c| and lever = t* for
    the r barrier (c is perpendicular to p_ij at an interior t*, so only the
    lever term moves it) and n = -f / |f|, lever = H_R for the R barrier. The
    barrier condition h' >= -gamma h is then one half-plane a link:

        n . u_i <= (n . p_ij + gamma h) / lever                      (*)

    the same bound from j's end with -n (both UAVs react, each expecting the
    other not to). The speed limits enter through u_i: a command that would
    take p_v,i past a limit within the tick (``period_s``) is clipped to the
    acceleration that reaches it.

    If the nominal command keeps every (*), it is used unchanged. Otherwise
    UAV i picks the candidate with the smallest summed shortfall of (*)
    (m/s^2) among the nominal projected onto its most violated half-plane
    (the closed-form solution of the one-constraint barrier QP in the scaled
    (a, w) plane, clipped to the limits) and the 15 of :class:`CommandSet`.
    A link whose bound exceeds the largest planar acceleration any command
    gives (u_max within the speed limits, :meth:`screen_bound`) holds for
    every command and is not looked at further (the screen), and a pair that
    is not closing within H (t* = 0) has no r condition.

    r, R: safety distance and communication range, m; the limits as in
    :class:`CommandSet`; period_s: the command period (the sensor period T),
    s; horizon_s: H, s; gamma_per_s: gamma, 1/s (smaller: the barrier acts
    earlier and more gently); margin_m: kept inside r and R, m;
    link_horizon_s: H_R, s (at most H).
    """

    def __init__(
        self,
        *,
        r: float,
        R: float,
        accel_limits: tuple[float, float],
        turn_rate_limits: tuple[float, float],
        speed_limits: tuple[float, float],
        period_s: float,
        horizon_s: float = 4.0,
        gamma_per_s: float = 0.5,
        margin_m: float = 10.0,
        link_horizon_s: float = 1.0,
    ):
        super().__init__(accel_limits, turn_rate_limits, speed_limits)
        self.r_safe, self.R_safe = r + margin_m, R - margin_m
        # (the R barrier looks no further than the r barrier, as the look-ahead's)
        self.period, self.H, self.H_link = period_s, horizon_s, min(link_horizon_s, horizon_s)
        self.gamma = gamma_per_s

    def screen_bound(self, speed: np.ndarray) -> float:
        """The largest planar acceleration |u| (m/s^2) that any command gives
        UAVs at airspeeds ``speed`` (N,): u_max, or more where a speed is
        beyond its limits (the clip then pulls it back within the tick,
        :meth:`accelerations`). A half-plane whose bound exceeds it holds for
        every command (the screen)."""
        lo, hi = self.v_lim
        (a_lo, a_hi), (w_lo, w_hi) = self.a_lim, self.w_lim
        if not speed.size:
            return self.u_max
        v_top, v_bottom = max(float(speed.max()), hi), min(float(speed.min()), lo)
        a = max(abs(a_lo), abs(a_hi), (lo - v_bottom) / self.period, (v_top - hi) / self.period)
        return float(np.hypot(a, v_top * max(abs(w_lo), abs(w_hi))))

    def barriers(
        self, graph: Graph, p: np.ndarray, initial_mask: np.ndarray, u_bound: float | None = None
    ) -> tuple[np.ndarray, ...]:
        """The half-planes (*) that some command could break, from each link's
        agent a: rows n . u_a <= bound (from b: -n . u_b <= bound). Returns
        link (K,) the rows' links, the r rows first, then the R rows, each in
        link order; nx, ny (K,) the unit normal n; bound (K,), m/s^2.

        p: (N, 2) ground velocities, m/s; initial_mask: (L,) the links of G_0;
        u_bound: the screen's bound, m/s^2 (:meth:`screen_bound`; default
        u_max). A pair on an exact collision course (c = 0: its normal
        undefined) gets n = p_ij turned by +90 degrees, so that the two turn
        apart to opposite sides."""
        u_bound = self.u_max if u_bound is None else u_bound
        dqx, dqy = graph.dq[:, 0], graph.dq[:, 1]
        dv = p.take(graph.b, axis=0) - p.take(graph.a, axis=0)
        dvx, dvy = dv[:, 0], dv[:, 1]
        vv = np.maximum(dvx * dvx + dvy * dvy, 1e-12)
        t_star = np.minimum(np.maximum(-(dqx * dvx + dqy * dvy) / vv, 0.0), self.H)
        cx, cy = dqx + t_star * dvx, dqy + t_star * dvy
        c = np.sqrt(cx * cx + cy * cy)
        # (the divisions where the condition exists, t* > 0; by 1.0 elsewhere, dropped below)
        r_row = t_star > 0.0
        hit = r_row & (c == 0.0)
        c_, lever = np.where(r_row & ~hit, c, 1.0), np.where(r_row, t_star, 1.0)
        speed_ = np.sqrt(vv)
        rnx, rny = np.where(hit, -dvy / speed_, cx / c_), np.where(hit, dvx / speed_, cy / c_)
        r_bound = ((rnx * dvx + rny * dvy) + self.gamma * (c - self.r_safe)) / lever
        r_row &= r_bound < u_bound
        fx, fy = dqx + self.H_link * dvx, dqy + self.H_link * dvy
        f = np.sqrt(fx * fx + fy * fy)
        R_row = initial_mask & (f > 0.0)
        f_ = np.where(R_row, f, 1.0)
        Rnx, Rny = -fx / f_, -fy / f_
        R_bound = ((Rnx * dvx + Rny * dvy) + self.gamma * (self.R_safe - f)) / self.H_link
        R_row &= R_bound < u_bound
        r_k, R_k = r_row.nonzero()[0], R_row.nonzero()[0]
        return (
            np.concatenate([r_k, R_k]),
            np.concatenate([rnx[r_k], Rnx[R_k]]),
            np.concatenate([rny[r_k], Rny[R_k]]),
            np.concatenate([r_bound[r_k], R_bound[R_k]]),
        )

    def accelerations(
        self, speed: np.ndarray, ct: np.ndarray, st: np.ndarray, a: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """u = a_eff e + p_v w n (m/s^2, x and y) of UAVs at airspeed ``speed``
        with heading cosines ``ct``, sines ``st``, under commands (a, w)
        (broadcast together); a_eff is a clipped to what reaches the speed
        limits within one command period."""
        lo, hi = self.v_lim
        a_eff = np.minimum(np.maximum(a, (lo - speed) / self.period), (hi - speed) / self.period)
        vw = speed * w
        return a_eff * ct - vw * st, a_eff * st + vw * ct

    def _filter_compiled(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        """:meth:`__call__` through :func:`.kernels.barrier_filter` (large teams; q enters through graph.dq)."""
        from . import kernels  # (numba: loaded by large teams only)

        a, w, active, unresolved, changed = kernels.barrier_filter(
            p, speed, theta, cmd.a, cmd.w, graph.a, graph.b, graph.dq, initial_mask,
            cand_a=self.cand_a, cand_w=self.cand_w, limits=(*self.a_lim, *self.w_lim, *self.v_lim),
            scale=(float(self._scale[0]), float(self._scale[1])), weight=self.SHORTFALL_WEIGHT,
            r_safe=self.r_safe, R_safe=self.R_safe, period=self.period, H=self.H, H_link=self.H_link,
            gamma=self.gamma, u_max=self.screen_bound(speed),
        )  # fmt: skip
        if not changed:
            return cmd, active
        return ControlCommand(cmd.u, a, w, cmd.saturated, active, unresolved), active

    def _filter_numpy(
        self,
        q: np.ndarray,
        p: np.ndarray,
        speed: np.ndarray,
        theta: np.ndarray,
        cmd: ControlCommand,
        graph: Graph,
        initial_mask: np.ndarray,
    ) -> tuple[ControlCommand, np.ndarray]:
        """:meth:`__call__` in numpy, vectorised over the half-planes (small
        teams, and the reference of the compiled kernel). (q enters through
        graph.dq: the same arguments as the look-ahead's.)"""
        n = p.shape[0]
        active = np.zeros(n, bool)
        if not graph.a.size:
            return cmd, active
        link, nx, ny, bound = self.barriers(graph, p, initial_mask, self.screen_bound(speed))
        if not link.size:
            return cmd, active
        # Every row from both ends: agent a with n, then agent b with -n (the same bound).
        side = np.concatenate([graph.a[link], graph.b[link]])
        nx, ny, bound = np.concatenate([nx, -nx]), np.concatenate([ny, -ny]), np.concatenate([bound, bound])
        ct, st = np.cos(theta), np.sin(theta)
        ux, uy = self.accelerations(speed[side], ct[side], st[side], cmd.a[side], cmd.w[side])
        short = np.maximum((nx * ux + ny * uy) - bound, 0.0)
        bad = np.bincount(side, weights=short, minlength=n)
        who = (bad > 0).nonzero()[0]
        if not who.size:
            return cmd, active
        # The UAVs whose nominal command breaks a half-plane: the projection and the 15 candidates.
        sel = (bad[side] > 0).nonzero()[0]  # their rows, in row order
        rows = np.empty(n, np.intp)
        rows[who] = np.arange(who.size)
        row = rows[side[sel]]
        # each UAV's most violated row: the first of its largest shortfall in row order
        order = np.lexsort((sel, -short[sel], row))
        first = order[np.r_[True, row[order][1:] != row[order][:-1]]]
        k = sel[first]  # (W,) the worst row of each UAV of who, in the order of who
        v, c_, s_ = speed[who], ct[who], st[who]
        ka = nx[k] * c_ + ny[k] * s_  # the row in (a, w): ka a + kw w <= bound (a not clipped)
        kw = v * (ny[k] * c_ - nx[k] * s_)
        sa2, sw2 = self._scale[0] * self._scale[0], self._scale[1] * self._scale[1]
        den = ka * ka * sa2 + kw * kw * sw2
        excess = np.maximum((ka * cmd.a[who] + kw * cmd.w[who]) - bound[k], 0.0)  # (0: broken by the speed clip only)
        step = np.where(den > 0.0, excess / np.where(den > 0.0, den, 1.0), 0.0)
        proj_a = np.minimum(np.maximum(cmd.a[who] - step * ka * sa2, self.a_lim[0]), self.a_lim[1])
        proj_w = np.minimum(np.maximum(cmd.w[who] - step * kw * sw2, self.w_lim[0]), self.w_lim[1])
        ca = np.concatenate([proj_a[:, None], np.broadcast_to(self.cand_a, (who.size, self.cand_a.size))], axis=1)
        cw = np.concatenate([proj_w[:, None], np.broadcast_to(self.cand_w, (who.size, self.cand_w.size))], axis=1)
        n_c = ca.shape[1]
        ux, uy = self.accelerations(v[row, None], c_[row, None], s_[row, None], ca[row], cw[row])  # (E, C)
        cand_short = np.maximum((nx[sel, None] * ux + ny[sel, None] * uy) - bound[sel, None], 0.0)
        total = np.bincount((row[:, None] * n_c + np.arange(n_c)).ravel(), cand_short.ravel(), who.size * n_c)
        return self._choose(cmd, who, bad, total.reshape(who.size, n_c), ca, cw)


#: A safety layer: what ``control.safety`` names.
SafetyLayer = LookaheadFilter | BarrierFilter


def safety_layer(
    name: str,
    *,
    r: float,
    R: float,
    accel_limits: tuple[float, float],
    turn_rate_limits: tuple[float, float],
    speed_limits: tuple[float, float],
    period_s: float,
    horizon_s: float,
    margin_m: float,
    gamma_per_s: float,
) -> SafetyLayer | None:
    """The safety layer that ``control.safety`` names (``none``: None), from the
    scenario's values: r, R, m; the limits; period_s, the command period T, s;
    horizon_s, s; margin_m, m; gamma_per_s (``cbf`` only), 1/s."""
    if name == "none":
        return None
    if name == "lookahead":
        return LookaheadFilter(
            r=r, R=R, accel_limits=accel_limits, turn_rate_limits=turn_rate_limits, speed_limits=speed_limits,
            horizon_s=horizon_s, margin_m=margin_m,
        )  # fmt: skip
    if name == "cbf":
        return BarrierFilter(
            r=r, R=R, accel_limits=accel_limits, turn_rate_limits=turn_rate_limits, speed_limits=speed_limits,
            period_s=period_s, horizon_s=horizon_s, gamma_per_s=gamma_per_s, margin_m=margin_m,
        )  # fmt: skip
    raise ValueError(f"control.safety: none, lookahead or cbf, got {name!r}")
