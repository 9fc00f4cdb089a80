"""The learner of the value of stored energy (``mpc_dp_value``): a value function of the
state of energy, fitted on the prices the market actually cleared at, offered as the
curve in place of its supervisor's plan value, while that curve beats the supervisor's.

Why. A curve bid sells q(p) = argmax_q [p q h + V1(s - q h)] at whatever price p comes:
all that decides what it earns is V1, the value of the energy left after the interval.
The supervisor's V1 (``mpc_dp_learned``'s plan) is the value of a 24-hour plan on one
point forecast with nothing after it: it does not know how often the forecast misses,
nor what energy left at the horizon is worth. This learner's V1 is the expected value of
the energy under the prices that come, learned from those prices.

The value (one file, top to bottom):

- **post-decision states.** V(s, x_t) is the value of holding s MWh after interval t,
  with x_t what is known at t's gate (:func:`gate_features`: the time of day and the
  forecast's next value, its maxima over the next 6 and 24 hours, its mean over 24 hours,
  each as asinh(price / scale)). Linear in x, piecewise linear in s (``knots`` pieces):
  V(s, x) = b(s)ᵀ Θ x.
- **the target** (fitted value iteration; Powell's value of energy for storage): the
  price p of interval t + 1 is revealed before the curve dispatches, so
  V(s, x_t) = E[ max_q { r_{t+1}(q; p) + γ V(s - q h, x_{t+1}) } ], the max inside the
  expectation. Each settled interval gives a sample of the inside for every state of
  the grid at once (the moves are the planner's, the revenue r its response model's at
  the cleared price less its own modelled impact: the price without the battery); the
  expectation is the regression. ``lam`` > 0 mixes in the next sample's own target
  (TD(λ) along the replayed days: λ = 1 is the best path in hindsight).
- **the fit**: ridge least squares of Θ on the targets of every grid state of every
  sample, in closed form (the design is a Kronecker product of the state basis and the
  features, so the normal equations are two small eigenproblems), ``sweeps`` times per
  fit, each from the last fit's values; every ``refit_every`` intervals on the last
  ``replay_days`` days, once ``warmup_days`` have settled.

Known at bid time only: a sample joins the fit once the price of its next interval has
cleared and the features of the next gate are known; nothing of a later interval is
read (tested). Deterministic: no randomness anywhere.

The trust rule (authority only while its curve beats its supervisor's). Every trading
day both curves start from the plant's state of energy: the one with authority is bid
from the plant's, the other from its own shadow state and cleared by the market *in
shadow* (``BidInfo.shadow_bands`` at ``shadow_soe_mwh``: the emulator clears it alone on
the interval's market, the feed by its shadow settlement), its shadow state following
its shadow dispatch. At the day's end the learner's advantage is its revenue less the
supervisor's, plus the difference of their end states of energy valued at the day's
median cleared price (neither controller's own value: a neutral price for the energy
one of them kept). The learner has authority for the next day while the mean of its
last ``trust_days`` advantages is above zero by ``trust_z`` standard errors.

Why not torchrl's value estimators: they estimate the value of the states a trajectory
visits; this target is the whole grid of states at once, by the planner's moves, which
is what lets one day of prices teach the value of every state of energy (off-policy:
no exploration is needed, nothing is ever bid to learn).
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from bidder.controller import ControllerOutput, LearnedCurve, Learner, Outcome
from bidder.dp_mpc import DPMPCController
from bidder.planner import DPPlan
from bidder.shield import ShieldDecision
from foundation.bands import trading_day
from foundation.battery import soe_after
from foundation.config import BatteryConfig, ValueConfig
from gateway.messages import Bid, MarketState, Telemetry

__all__ = ["ValueController", "ValueFunction", "gate_features"]

log = logging.getLogger(__name__)


def gate_features(state: MarketState, price_scale_aud_per_mwh: float = 100.0) -> np.ndarray:
    """x_t: what is known at interval t's gate of the value after it: the time of day
    after the interval (two harmonics) and the forecast beyond this interval, as
    asinh(price / scale) (a spike of 10,000 $/MWh is 5.3 units, 100 $/MWh 0.88)."""
    spd = max(1, state.steps_per_day)
    tau = 2 * math.pi * ((state.step_of_day + 1) % spd) / spd
    f = np.asarray(state.price_forecast_aud_per_mwh, float)
    ahead = f[1:] if f.size > 1 else f[:1]
    day = ahead[:spd]
    soon = ahead[:max(1, spd // 4)]

    def a(v: float) -> float:
        return math.asinh(v / price_scale_aud_per_mwh)

    return np.array([1.0, math.sin(tau), math.cos(tau), math.sin(2 * tau), math.cos(2 * tau),
                     a(float(ahead[0])), a(float(soon.max())), a(float(day.max())),
                     a(float(day.mean()))])


@dataclass
class ValueFunction:
    """V(s, x) = b(s)ᵀ Θ x on the planner's grid, fitted by value iteration."""

    grid_mwh: np.ndarray
    offsets: np.ndarray
    """The planner's grid moves (+ charge, - discharge), in grid steps, increasing."""
    gamma: float
    lam: float = 0.0
    knots: int = 6
    ridge: float = 1e-4
    theta: np.ndarray | None = None
    """(knots + 1, features); None before the first fit."""
    fits: int = 0

    def __post_init__(self) -> None:
        g = np.asarray(self.grid_mwh, float)
        u = (g - g[0]) / max(g[-1] - g[0], 1e-12)
        ramps = [np.maximum(0.0, u - k / self.knots) for k in range(1, self.knots)]
        self.basis = np.column_stack([np.ones_like(u), u, *ramps])
        """b(s) on the grid: (grid, knots + 1)."""
        self._down = -int(self.offsets[0])

    def values(self, x: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """V on the grid for each row of ``x`` (samples, features): (samples, grid); with
        ``base`` (samples or one row, grid), the fitted function is a correction to it."""
        x = np.atleast_2d(np.asarray(x, float))
        if self.theta is None:
            v = np.zeros((x.shape[0], self.basis.shape[0]))
        else:
            v = x @ self.theta.T @ self.basis.T
        return v if base is None else v + np.atleast_2d(base)

    def backup(self, rewards: np.ndarray, after: np.ndarray) -> np.ndarray:
        """max over moves a of rewards[:, a] + γ after[:, s + offsets[a]], for every
        state s of every row (a move off the grid is not a move)."""
        n, g = after.shape
        pad = np.full((n, g + self.offsets.size - 1), -np.inf)
        pad[:, self._down:self._down + g] = self.gamma * after
        if n == 1:  # one row (the TD(lambda) recursion): every move at once
            windows = np.lib.stride_tricks.sliding_window_view(pad[0], self.offsets.size)
            return (windows + rewards[0][None, :]).max(axis=1)[None, :]
        out = np.full((n, g), -np.inf)
        for a in range(self.offsets.size):  # many rows: a move at a time (less memory)
            np.maximum(out, pad[:, a:a + g] + rewards[:, a:a + 1], out=out)
        return out

    def targets(self, x: np.ndarray, rewards: np.ndarray, x_next: np.ndarray,
                chained: np.ndarray, base_next: np.ndarray | None = None) -> np.ndarray:
        """Each sample's target on the grid. ``chained[i]``: sample i + 1 is the gate after
        sample i's (its target may be mixed in, by ``lam``); ``base_next``: the base
        under the next gate's values (:meth:`values`)."""
        v_next = self.values(x_next, base_next)
        if self.lam == 0.0:
            return self.backup(rewards, v_next)
        # The recursion runs sample by sample, newest first (each target is the next
        # one's input), thousands of steps a fit: one padded row and its moves' view of
        # it, (move, state), are made once and written into, so that a step allocates
        # nothing. The same sums as ``backup`` on one row, and a max (exact in any
        # order): the same bits, in a third of the time.
        n, g = v_next.shape
        m = self.offsets.size
        pad = np.full(g + m - 1, -np.inf)
        inner = pad[self._down:self._down + g]
        windows = np.lib.stride_tricks.as_strided(pad, shape=(m, g),
                                                  strides=(pad.strides[0],) * 2,
                                                  writeable=False)
        summed = np.empty((m, g))
        after = np.empty(g)
        y = np.empty_like(v_next)
        for i in range(n - 1, -1, -1):
            if i == n - 1 or not chained[i]:
                after[:] = v_next[i]
            else:
                np.add((1 - self.lam) * v_next[i], self.lam * y[i + 1], out=after)
            np.multiply(self.gamma, after, out=inner)
            np.add(windows, rewards[i][:, None], out=summed)
            np.maximum.reduce(summed, axis=0, out=y[i])
        return y

    def fit(self, x: np.ndarray, rewards: np.ndarray, x_next: np.ndarray,
            chained: np.ndarray, sweeps: int, base: np.ndarray | None = None,
            base_next: np.ndarray | None = None) -> None:
        """``sweeps`` rounds of: targets with the current values, then Θ by ridge least
        squares over every (sample, grid state); with ``base`` and ``base_next`` (each
        sample's, and its next gate's, on the grid), Θ fits the targets less ``base``."""
        x = np.asarray(x, float)
        B = self.basis
        lb, U = np.linalg.eigh(B.T @ B)
        ls, W = np.linalg.eigh(x.T @ x)
        alpha = self.ridge * float(lb.mean()) * float(ls.mean()) + 1e-12
        denom = np.outer(lb, ls) + alpha
        for _ in range(sweeps):
            y = self.targets(x, rewards, x_next, chained, base_next)
            if base is not None:
                y = y - base
            C = B.T @ y.T @ x  # (knots + 1, features)
            self.theta = U @ ((U.T @ C @ W) / denom) @ W.T
        self.fits += 1


@dataclass
class _Gate:
    """What the controller keeps of one gate until its sample is complete."""

    interval_id: int
    x: np.ndarray
    demand_mw: float
    cap: float
    floor: float
    v1: np.ndarray | None = None
    """The supervisor's plan value after this interval (``value.base: plan``)."""


@dataclass
class ValueController(Learner):
    """The supervisor's curve until the learned value earns the right to replace it."""

    battery: BatteryConfig
    energy_hours: float
    config: ValueConfig
    supervisor: DPMPCController
    agent_id: str = "battery"
    name: str = "mpc_dp_value"
    frozen: bool = False
    authority: bool = False
    _gates: dict[int, _Gate] = field(default_factory=dict)
    _samples: deque = field(default_factory=deque)
    """Complete samples, oldest first: (gate id, x, rewards of the next interval, x of
    the next gate)."""
    _since_fit: int = 0
    _shadow_soe: float | None = None
    _day: str | None = None
    _day_revenue: list[float] = field(default_factory=lambda: [0.0, 0.0])
    """(learner, supervisor) revenue today, applied or in shadow."""
    _day_valued: bool = False
    """The learned value bid the whole day (from its first gate): the day can be judged."""
    _day_prices: list[float] = field(default_factory=list)
    """The cleared prices of the day's intervals (the neutral price of energy kept)."""
    _advantages: deque = field(default_factory=deque)
    _pending: tuple[int, bool, float] | None = None
    """(interval id, learner applied, the shadow bid's state of energy) of the last bid."""
    decisions: int = 0
    with_authority: int = 0
    days_judged: int = 0

    def __post_init__(self) -> None:
        c, p = self.config, self.supervisor.planner
        self.value = ValueFunction(p.grid, p.offsets, gamma=c.gamma, lam=c.lam,
                                   knots=c.knots, ridge=c.ridge)
        self._advantages = deque(maxlen=c.trust_days)

    # ------------------------------------------------------------------ the value
    def _learn(self, state: MarketState, telemetry: Telemetry) -> None:
        """This gate's features kept; the sample of the gate two back completed by the
        price of the interval just cleared (its price without the battery, as the
        supervisor estimates it); a fit when it is due."""
        t = int(state.interval_id)
        price = self.supervisor.no_battery_price(state, telemetry)
        if price is not None and not self.frozen:
            done = self._gates.get(t - 1)  # the interval just cleared: its demand, limits
            before = self._gates.get(t - 2)  # the post-decision state it follows
            if done is not None and before is not None:
                r = self.supervisor.planner.rewards(
                    self.supervisor.response, np.array([done.demand_mw]),
                    np.array([done.cap]), np.array([done.floor]),
                    self.supervisor.planner.powers, np.array([price]))[0]
                self._samples.append((before.interval_id, before.x, r, done.x, before.v1,
                                      done.v1))
                keep = self.config.replay_days * max(1, state.steps_per_day)
                while len(self._samples) > keep:
                    self._samples.popleft()
                self._since_fit += 1
        self._gates = {k: v for k, v in self._gates.items() if k >= t - 2}
        self._gates[t] = _Gate(t, gate_features(state, self.config.price_scale_aud_per_mwh),
                               float(state.demand_forecast_mw[0]),
                               state.price_cap_aud_per_mwh, state.price_floor_aud_per_mwh)
        warm = len(self._samples) >= self.config.warmup_days * max(1, state.steps_per_day)
        if warm and not self.frozen and (self.value.theta is None
                                         or self._since_fit >= self.config.refit_every):
            self.fit()

    def fit(self) -> None:
        """Fit the value on the samples kept (the first fit with five times the sweeps:
        it starts from nothing)."""
        ids = np.array([s[0] for s in self._samples])
        x = np.array([s[1] for s in self._samples])
        r = np.array([s[2] for s in self._samples])
        x_next = np.array([s[3] for s in self._samples])
        chained = np.append(ids[1:] == ids[:-1] + 1, False)
        sweeps = self.config.sweeps * (5 if self.value.theta is None else 1)
        base = base_next = None
        if self.config.base == "plan":
            base = np.array([s[4] for s in self._samples])
            base_next = np.array([s[5] for s in self._samples])
        self.value.fit(x, r, x_next, chained, sweeps, base, base_next)
        self._since_fit = 0

    # ------------------------------------------------------------------ the curves
    def learned_plan(self, plan: DPPlan, state: MarketState) -> DPPlan:
        """The supervisor's plan with the learned value after this interval."""
        x = self._gates[int(state.interval_id)].x
        base = plan.value_next_aud if self.config.base == "plan" else None
        return replace(plan, value_next_aud=self.value.values(x, base)[0])

    def _bid(self, plan: DPPlan, state: MarketState, soe_mwh: float) -> Bid:
        """A curve from ``plan``'s value after this interval, from ``soe_mwh``; its intended
        point the best move at the forecast price."""
        sup = self.supervisor
        d0 = float(state.demand_forecast_mw[0])
        f0 = float(state.price_forecast_aud_per_mwh[0])
        point = sup.planner.first_step(
            plan.value_next_aud, soe_mwh, sup.response, d0, state.price_cap_aud_per_mwh,
            state.price_floor_aud_per_mwh, np.array([f0]),
            sup.planner.first_candidates(sup.response, d0, f0))
        tel = Telemetry(agent_id=self.agent_id, interval_id=state.interval_id - 1,
                        soe_mwh=soe_mwh, soe_min_mwh=self.battery.soe_min_mwh,
                        soe_max_mwh=self.battery.energy_capacity_mwh,
                        max_discharge_mw=self.battery.max_discharge_mw,
                        max_charge_mw=self.battery.max_charge_mw)
        pair = Bid(agent_id=self.agent_id, interval_id=state.interval_id,
                   price_aud_per_mwh=sup.price_for(point, state, soe_mwh),
                   power_mw=point.first_power_mw)
        return sup.curve_bid(pair, point, state, tel)

    # ------------------------------------------------------------------ acting
    def decide(self, state: MarketState, telemetry: Telemetry) -> ControllerOutput:
        if state.last_clearing_price_aud_per_mwh is not None and self._day is not None:
            self._day_prices.append(float(state.last_clearing_price_aud_per_mwh))
        self._learn(state, telemetry)
        self._new_day(state, telemetry)
        if self.config.terminal and self.value.theta is not None:
            x = self._gates[int(state.interval_id)].x
            self.supervisor.terminal = lambda grid: self.value.values(x)[0]
        sup_pair, plan = self.supervisor.supervise(state, telemetry)
        assert sup_pair is not None
        if self.config.base == "plan":  # (a sample's base: its gate's plan value)
            self._gates[int(state.interval_id)].v1 = np.array(plan.value_next_aud, float)
        real, other = telemetry.soe_mwh, self._shadow_soe
        assert other is not None
        if self.value.theta is None:  # nothing learned yet: the supervisor, no shadow
            self._pending = None
            bid = self.supervisor.curve_bid(sup_pair, plan, state, telemetry)
            return ControllerOutput(bid, sup_pair,
                                    predicted_price_aud_per_mwh=plan.predicted_price_aud_per_mwh)
        mine = self.learned_plan(plan, state)
        if self.authority:
            out, shadow = self._bid(mine, state, real), self._bid(plan, state, other)
        else:
            out = self.supervisor.curve_bid(sup_pair, plan, state, telemetry)
            shadow = self._bid(mine, state, other)
        self._pending = (int(state.interval_id), self.authority, other)
        self.decisions += 1
        self.with_authority += self.authority
        return ControllerOutput(out, sup_pair, k=1.0 if self.authority else 0.0,
                                shadow=shadow, shadow_soe_mwh=other,
                                predicted_price_aud_per_mwh=plan.predicted_price_aud_per_mwh,
                                trust_score_aud=float(sum(self._advantages)))

    def _new_day(self, state: MarketState, telemetry: Telemetry) -> None:
        """At a trading day's first gate: judge the day that ended, and start both curves
        from the plant's state of energy again."""
        day = trading_day(state.interval_end)
        if day == self._day:
            return
        if self._day is not None and self._day_prices and self._day_valued:
            learner_soe, sup_soe = ((telemetry.soe_mwh, self._shadow_soe) if self.authority
                                    else (self._shadow_soe, telemetry.soe_mwh))
            price = statistics.median(self._day_prices)
            adv = (self._day_revenue[0] - self._day_revenue[1]
                   + (learner_soe - sup_soe) * price)  # type: ignore[operator]
            self._advantages.append(adv)
            self.days_judged += 1
            was = self.authority
            self.authority = self._beats_supervisor()
            if was != self.authority:
                log.info("%s: the value learner %s authority (mean daily advantage %.0f "
                         "AUD over %d days)", day, "takes" if self.authority else "loses",
                         float(np.mean(self._advantages)), len(self._advantages))
        self._day = day
        self._shadow_soe = telemetry.soe_mwh
        self._day_valued = self.value.theta is not None
        self._day_revenue = [0.0, 0.0]
        self._day_prices = []

    def _beats_supervisor(self) -> bool:
        a = np.asarray(self._advantages, float)
        if a.size < 2:
            return False
        se = a.std(ddof=1) / math.sqrt(a.size)
        return bool(a.mean() > self.config.trust_z * se and a.mean() > 0)

    # ------------------------------------------------------------------ learning
    @property
    def awaiting(self) -> int | None:
        return self._pending[0] if self._pending is not None else None

    def observe(self, outcome: Outcome, decision: ShieldDecision) -> None:
        """The day's ledger: the applied bid's revenue for whichever curve went out, the
        shadow bid's for the other, its shadow state following its shadow dispatch."""
        p, self._pending = self._pending, None
        if p is None:
            return
        _, learner_applied, soe = p
        shadow_mw, shadow_aud = outcome.shadow if outcome.shadow is not None else (0.0, 0.0)
        applied, other = (0, 1) if learner_applied else (1, 0)
        self._day_revenue[applied] += outcome.revenue_aud
        self._day_revenue[other] += shadow_aud
        self._shadow_soe = float(soe_after(self.battery, soe, shadow_mw, self.energy_hours))

    def freeze(self) -> None:
        """Held-out evaluation: the value as learned, no more fits (the trust rule still
        judges); the supervisor's response as learned."""
        self.frozen = True
        self.supervisor.freeze()

    def finish(self) -> None:
        self._pending = None

    def learned_curve(self) -> LearnedCurve | None:
        return self.supervisor.learned_curve()

    def summary(self) -> dict[str, object]:
        return {"mpc_failures": self.supervisor.failures, "value_learner": {
            "fits": self.value.fits, "samples": len(self._samples),
            "authority_share": (self.with_authority / self.decisions if self.decisions
                                else 0.0),
            "days_judged": self.days_judged,
            "daily_advantage_aud": [float(a) for a in self._advantages]}}

