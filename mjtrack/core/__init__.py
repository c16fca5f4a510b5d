"""The numerical core: numpy and scipy (numba for large teams), vectorised over agents.

    motion.py      the target's constant-velocity model and its random acceleration   Eq. (1), Section 7
    sensing.py     distance-dependent position measurements                           Eq. (2), Section 7
    network.py     the proximity graph G(q) as links, link sums, lambda_2             Section 2
    estimation.py  the Kalman consensus filter, all UAVs at once                      Eqs. (3)-(5)
    control.py     sigma-norm potentials, Eqs. (15)-(16), Eq. (12), input limits      Section 5
    metrics.py     team metrics of a tick or a series; the paper's claims
    guarantees.py  Proposition 3's conditions and the energy H, measured              Section 6
    safety.py      safety layers on the commands: look-ahead and barrier filters
    comms.py       imperfect networks: packets, loss, latency, what each UAV hears
    wind.py        steady wind and Dryden turbulence
    kernels.py     the compiled (numba) passes of large teams; compiling.py times their compilation
    reference.py   plain per-agent versions of the filter and controller (tests, bench)

Arrays carry a leading agent axis (q: (N, 2), x_hat: (N, 4), P: (N, 4, 4));
pair quantities are computed once per link. Nothing here imports MuJoCo,
the recorders or the configuration: the core can be tested, benchmarked
and replayed on logged data alone.
"""
