"""Per-channel minimax design: augmentation, sampled-data cost, game gains, LQR, feasibility.

Pure numerics: no files, no printing. :func:`design` returns a :class:`Design` whose
channels carry everything the CLI prints and codegen needs; :meth:`Design.require_feasible`
raises :class:`~codegen.errors.InfeasibleDesignError` so that no infeasible design ever
reaches the code generator.
"""

from dataclasses import dataclass, field

import numpy as np

from ..errors import InfeasibleDesignError
from ..model import RigModel
from ..spec import CHANNELS
from . import analysis
from .augment import augment, map_weights
from .discretize import euler_cost, van_loan_cost, zoh
from .game import (
    solve_continuous_game,
    solve_continuous_lqr,
    solve_discrete_game,
    solve_discrete_lqr,
)

__all__ = ["ChannelDesign", "ChannelProblem", "Design", "design"]

TS_CAP = 1.0  # s: the largest sample period the Ts search looks at
RD_CAP = 1e12


@dataclass(frozen=True)
class ChannelProblem:
    """The continuous-time game of one channel (eqs 35-38), u and d in N·m."""

    channel: str
    A: np.ndarray
    Bu: np.ndarray
    Bd: np.ndarray
    Q: np.ndarray
    R: float
    Rd: float
    state_names: tuple

    @classmethod
    def from_spec(cls, spec, channel, model=None):
        model = model or RigModel.from_spec(spec)
        A, B = model.linearize(channel)
        mode = spec.control.augmentation
        Aa, Ba, names = augment(A, B, mode, channel=channel)
        w = spec.weights(channel)
        Q = map_weights(w.Q, w.q_layout, mode)
        return cls(channel, Aa, Ba, Ba.copy(), Q, w.R, w.Rd, names)

    def discrete(self, Ts, method, *, Rd=None, q_scale=1.0):
        """Sampled-data game at ``Ts``: ``(Ad, Bu, Bd, Qd, W, N)`` over ``v = [u; d]``."""
        Rd = self.Rd if Rd is None else Rd
        Wc = np.diag([self.R, -Rd])
        B = np.hstack([self.Bu, self.Bd])
        Q = self.Q * q_scale
        if method == "zoh_exact":
            Ad, Bv, Qd, N, W = van_loan_cost(self.A, B, Q, Wc, Ts)
        else:
            Ad, Bv = zoh(self.A, B, Ts)
            Qd, N, W = euler_cost(Q, Wc, Ts)
        return Ad, Bv[:, :1], Bv[:, 1:], Qd, W, N

    def solve(self, Ts, method, *, Rd=None, q_scale=1.0):
        Ad, Bu, Bd, Qd, W, N = self.discrete(Ts, method, Rd=Rd, q_scale=q_scale)
        return solve_discrete_game(Ad, Bu, Bd, Qd, W, N)


def _bisect(feasible, lo, hi, *, log=True, rtol=1e-4, max_iter=200):
    """Boundary between an infeasible ``lo`` and a feasible ``hi`` (or the reverse)."""
    f_lo = feasible(lo)
    for _ in range(max_iter):
        if abs(hi - lo) <= rtol * abs(hi):
            break
        mid = np.sqrt(lo * hi) if log else 0.5 * (lo + hi)
        if feasible(mid) == f_lo:
            lo = mid
        else:
            hi = mid
    return lo, hi


def rd_min(prob, Ts, method):
    """Smallest R_d (γ*²) for which every check passes at ``Ts``; ``None`` if none up to RD_CAP."""

    def ok(rd):
        return prob.solve(Ts, method, Rd=rd).ok

    hi = max(prob.Rd, prob.R)
    while not ok(hi):
        hi *= 4.0
        if hi > RD_CAP:
            return None
    lo = min(prob.Rd, prob.R) / 4.0
    while ok(lo):
        lo /= 4.0
        if lo < 1e-12:
            return 0.0
    return _bisect(ok, lo, hi)[1]


def ts_max(prob, method, Ts):
    """Largest Ts (up to TS_CAP) with every check passing, by a geometric scan then bisection.

    Returns ``None`` when no Ts down to 1 µs is feasible. Feasibility need not be monotone
    in Ts; the result is the first boundary above the largest feasible period found.
    """

    def ok(ts):
        return prob.solve(ts, method).ok

    ts = Ts
    if not ok(ts):
        while not ok(ts):
            ts /= 1.5
            if ts < 1e-6:
                return None
    while ts < TS_CAP:
        nxt = min(ts * 1.5, TS_CAP)
        if not ok(nxt):
            return _bisect(ok, ts, nxt)[0]
        ts = nxt
    return TS_CAP


def q_scale_max(prob, Ts, method):
    """Largest factor ``s <= 1`` such that ``s·Q`` is feasible; ``None`` if none down to 1e-8."""

    def ok(s):
        return prob.solve(Ts, method, q_scale=s).ok

    if ok(1.0):
        return 1.0
    lo = 0.5
    while not ok(lo):
        lo /= 2.0
        if lo < 1e-8:
            return None
    return _bisect(ok, lo, 1.0)[0]


@dataclass
class ChannelDesign:
    """Everything designed and verified for one channel."""

    channel: str
    Ts: float
    discretization: str
    problem: ChannelProblem
    A: np.ndarray
    Bu: np.ndarray
    Bd: np.ndarray
    Q: np.ndarray
    W: np.ndarray
    N: np.ndarray
    game: object
    rd_min: float | None
    ts_max: float | None
    q_scale_max: float | None
    K_lqr: np.ndarray
    P_lqr: np.ndarray
    continuous: object  # GameSolution of the continuous game
    K_lqr_continuous: np.ndarray
    analysis: dict

    @property
    def feasible(self):
        return self.game.ok

    @property
    def K(self):
        return self.game.K

    @property
    def Kd(self):
        return self.game.Kd

    def infeasibility_message(self):
        """Name the failed conditions and the nearest feasible choices."""
        f = ", ".join(f"{c.name} = {c.value:.6g} ({c.meaning})" for c in self.game.failed)
        hints = []
        p = self.problem
        if self.rd_min is not None:
            hints.append(f"raise Rd from {p.Rd:g} to above {self.rd_min:.6g} at Ts = {self.Ts:g} s")
        if self.ts_max is not None:
            hints.append(f"lower Ts from {self.Ts:g} s to below {self.ts_max:.6g} s with Rd = {p.Rd:g}")
        if self.q_scale_max is not None:
            hints.append(f"scale Q (the weight that sets the bandwidth) by at most {self.q_scale_max:.4g}")
        return f"{self.channel}: the game has no stabilising saddle point: {f}. Nearest feasible: " + (
            "; or ".join(hints) if hints else "none found"
        )


@dataclass
class Design:
    """The three channels of a rig's design.

    ``flown`` is the analysis of the loop that flies (:func:`~.flown.flown_analysis`: the rotor
    lag, and the estimator), per channel and loop; empty when a channel is infeasible or the
    augmentation is not ``integral_error`` (the layout the generated control law implements).
    """

    spec: object
    model: RigModel
    channels: dict
    flown: dict = field(default_factory=dict)

    @property
    def feasible(self):
        return all(c.feasible for c in self.channels.values())

    def gain_matrix(self, controller="game"):
        """The 3 × 3 gains of ``controller`` (``game`` or ``lqr``), a row per channel."""
        return np.vstack([self.channels[ch].K if controller == "game" else self.channels[ch].K_lqr for ch in CHANNELS])

    def require_feasible(self):
        """Raise :class:`InfeasibleDesignError` for the first infeasible channel."""
        for ch in self.channels.values():
            if not ch.feasible:
                raise InfeasibleDesignError(ch.channel, [c.name for c in ch.game.failed], ch.infeasibility_message())
        return self


def design_channel(spec, channel, model=None):
    """Design and verify one channel of ``spec`` (raises DesignError if ill-posed)."""
    prob = ChannelProblem.from_spec(spec, channel, model)
    Ts, method = spec.control.Ts, spec.control.discretization
    Ad, Bu, Bd, Qd, W, N = prob.discrete(Ts, method)
    game = solve_discrete_game(Ad, Bu, Bd, Qd, W, N)
    P_lqr, K_lqr = solve_discrete_lqr(Ad, Bu, Qd, W[:1, :1], N[:, :1])
    cont = solve_continuous_game(prob.A, prob.Bu, prob.Bd, prob.Q, prob.R, prob.Rd)
    _, K_lqr_c = solve_continuous_lqr(prob.A, prob.Bu, prob.Q, prob.R)
    feasible = game.ok
    res = ChannelDesign(
        channel=channel,
        Ts=Ts,
        discretization=method,
        problem=prob,
        A=Ad,
        Bu=Bu,
        Bd=Bd,
        Q=Qd,
        W=W,
        N=N,
        game=game,
        rd_min=rd_min(prob, Ts, method),
        ts_max=ts_max(prob, method, Ts),
        q_scale_max=None if feasible else q_scale_max(prob, Ts, method),
        K_lqr=K_lqr,
        P_lqr=P_lqr,
        continuous=cont,
        K_lqr_continuous=K_lqr_c,
        analysis={},
    )
    if feasible:
        res.analysis = analysis.analyse(res)
    return res


def design(spec):
    """Design all three channels of ``spec``. Check :attr:`Design.feasible` before use."""
    from .flown import flown_analysis

    model = RigModel.from_spec(spec)
    d = Design(spec, model, {ch: design_channel(spec, ch, model) for ch in CHANNELS})
    if d.feasible and spec.control.augmentation == "integral_error":
        d.flown = flown_analysis(spec, model.kappa, d.gain_matrix("game"), d.gain_matrix("lqr"))
    return d
