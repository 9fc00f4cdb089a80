"""Typed scenario configuration, validated at start.

A scenario YAML (``configs/paper.yaml`` is the paper's) decodes into :class:`ScenarioConfig`.
Every section is a frozen struct that rejects unknown keys, naming the key and where it
is (``Object contains unknown field `foo` - at `$.battery```), checks types and ranges,
and checks cross-field rules in ``__post_init__``. Each field's docstring says what it is
and its unit.
"""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from gateway.session import ZenohConfig

__all__ = [
    "BatteryConfig",
    "ConfigError",
    "DataConfig",
    "MarketConfig",
    "MPCConfig",
    "Offer",
    "ResidualConfig",
    "ScenarioConfig",
    "ServicesConfig",
    "SupervisedACConfig",
    "ValueConfig",
    "ZenohConfig",
    "load_config",
]

PositiveFloat = Annotated[float, Meta(gt=0)]
NonNegativeFloat = Annotated[float, Meta(ge=0)]
Efficiency = Annotated[float, Meta(gt=0, le=1)]


class ConfigError(ValueError):
    """A configuration that cannot be used, with the file and the reason."""


NEM_FLOOR_AUD_PER_MWH = -1000.0
"""The NEM's market floor price (unchanged since 2001): no offer is priced below it."""
OFFER_PRICE_MAX_AUD_PER_MWH = 100_000.0
"""No offer price above this (the NEM's cap has never reached a quarter of it): a number
beyond it is a typo, not a price."""


def _finite(value: object) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, tuple):
        return all(_finite(v) for v in value)
    return True


class _Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    def __post_init__(self) -> None:
        """Every number finite (``.nan`` and ``.inf`` are YAML floats that would pass
        every range and fail far later): sections with their own rules call this first."""
        for name in self.__struct_fields__:
            if not _finite(getattr(self, name)):
                raise ValueError(f"{type(self).__name__}.{name} must be a finite number, not "
                                 f"{getattr(self, name)!r}")


class Offer(_Section):
    """One fixed offer of another player: the same every interval."""

    power_mw: PositiveFloat
    """Offered quantity, MW."""
    price_aud_per_mwh: Annotated[float, Meta(ge=NEM_FLOOR_AUD_PER_MWH,
                                             le=OFFER_PRICE_MAX_AUD_PER_MWH)]
    """Offer price, $/MWh (within the market floor and cap)."""


class DataConfig(_Section):
    """Which demand (and historical price) series drives the market."""

    region: Literal["NSW1", "QLD1", "SA1", "TAS1", "VIC1"]
    """NEM region whose AEMO TOTALDEMAND is the market's demand."""
    resolution_min: Literal[5, 30]
    """Interval length in minutes: 5 (DREGION dispatch) or 30 (TREGION trading)."""
    start: datetime
    """End of the first simulated interval, NEM time (inclusive)."""
    end: datetime
    """End of the last simulated interval, NEM time (inclusive)."""
    dataset: str | None = None
    """Path of a dataset built by ``pricemaker data build`` (or ``data monthly``); a bare
    name is one shipped with the package (``aemo_prices_2021_01``: January 2021, prices
    without demand, with AEMO's pre-dispatch forecasts beside it); None = the shipped
    2018 one."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.start.tzinfo is not None or self.end.tzinfo is not None:
            raise ValueError("data.start and data.end are NEM time (UTC+10, no daylight "
                             "saving): give them without a zone, e.g. 2018-06-02T00:00:00")
        if self.end < self.start:
            raise ValueError(f"data.end ({self.end}) is before data.start ({self.start})")


class FleetRule(_Section):
    """How the units of one fuel and technology offer: a share of their registered
    capacity, in price bands."""

    fuel: str
    """Matched (case-insensitive substring) against the unit's "Fuel Source - Descriptor"."""
    bands: tuple[tuple[Annotated[float, Meta(gt=0, le=1)], float], ...]
    """(share of the offered MW, price $/MWh) pairs; the shares sum to 1."""
    technology: str = ""
    """Matched against "Technology Type - Descriptor" ("" matches any)."""
    availability: Annotated[float, Meta(gt=0, le=1)] = 1.0
    """The share of registered capacity offered (wind and solar: their average output)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for _, price in self.bands:
            if not NEM_FLOOR_AUD_PER_MWH <= price <= OFFER_PRICE_MAX_AUD_PER_MWH:
                raise ValueError(f"fleet rule {self.fuel!r}: band price {price} outside "
                                 f"[{NEM_FLOOR_AUD_PER_MWH}, {OFFER_PRICE_MAX_AUD_PER_MWH}]")
        total = sum(share for share, _ in self.bands)
        if not self.bands or abs(total - 1.0) > 1e-6:
            raise ValueError(f"fleet rule {self.fuel!r}: band shares sum to {total}, not 1")


class FleetConfig(_Section):
    """The other players built from the real 2018-era fleet of the scenario's region."""

    rules: tuple[FleetRule, ...]
    """First matching rule wins; a unit no rule matches is left out and reported."""
    file: str | None = None
    """The generator list (AEMO's "Generators and Scheduled Loads" columns); None: the one
    shipped in the package (``foundation/data/generators_2018.csv``)."""


class MarketConfig(_Section):
    """The other players and the clearing rules."""

    offers: tuple[Offer, ...] = ()
    """The other players' offers (``other_players: fixed``); the battery's generation
    offer joins this stack."""
    other_players: Literal["fixed", "fleet", "history"] = "fixed"
    """``fixed``: ``offers`` (the paper's 32). ``fleet``: built from the region's real
    generators with ``fleet``'s price bands (:func:`foundation.stack.fleet_stack`). ``history``:
    the no-battery price is AEMO's real price, and the battery moves it along the fleet's
    shape anchored on it every interval (:mod:`foundation.stack`; needs ``fleet``)."""
    fleet: FleetConfig | None = None
    battery_load_rule: Literal["add_to_demand", "demand_bid"] = "add_to_demand"
    """How a charging bid enters the market: ``add_to_demand`` (the paper: its MW are added
    to the demand, always served) or ``demand_bid`` (a price-responsive bid: served only
    where the clearing price is at or below its price)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.other_players == "fixed" and not self.offers:
            raise ValueError("market.offers is empty: the market needs at least one offer")
        if self.other_players in ("fleet", "history") and self.fleet is None:
            raise ValueError(f"market.other_players is {self.other_players} but market.fleet "
                             "is missing (the history-anchored market takes its shape)")


class BatteryConfig(_Section):
    """The storage unit (the plant's physics and the bidder's model of it)."""

    energy_capacity_mwh: Annotated[float, Meta(gt=0, le=1e6)]
    """Maximum state of energy, MWh (at most 1 TWh: a larger number is a typo)."""
    max_discharge_mw: Annotated[float, Meta(gt=0, le=1e5)]
    """Largest generation (discharge) power, MW (at most 100 GW, twice the NEM's demand)."""
    max_charge_mw: Annotated[float, Meta(gt=0, le=1e5)]
    """Largest consumption (charge) power, MW (a positive number)."""
    soe_min_mwh: NonNegativeFloat = 0.0
    """Minimum state of energy, MWh."""
    charge_efficiency: Efficiency = 1.0
    """Share of the energy drawn from the grid that is stored."""
    discharge_efficiency: Efficiency = 1.0
    """Share of the stored energy withdrawn that reaches the grid."""
    initial_soe_mwh: NonNegativeFloat = 0.0
    """State of energy at the start of the run, MWh."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.soe_min_mwh >= self.energy_capacity_mwh:
            raise ValueError(f"battery.soe_min_mwh ({self.soe_min_mwh}) must be below "
                             f"battery.energy_capacity_mwh ({self.energy_capacity_mwh})")
        if not self.soe_min_mwh <= self.initial_soe_mwh <= self.energy_capacity_mwh:
            raise ValueError(f"battery.initial_soe_mwh ({self.initial_soe_mwh}) must lie in "
                             f"[{self.soe_min_mwh}, {self.energy_capacity_mwh}]")


class MPCConfig(_Section):
    """The price-taker MPC supervisor (paper eqs. 4-9)."""

    horizon: Annotated[int, Meta(ge=1, le=2016)] = 48
    """Intervals planned ahead, the current one included (48 x 30 min = 24 h)."""
    forecast: Literal["no_battery_clearing_price", "persistence", "seasonal_day",
                      "seasonal_week", "learned", "predispatch",
                      "predispatch_corrected"] = "no_battery_clearing_price"
    """The price and demand forecast the market publishes, over the horizon:
    ``no_battery_clearing_price``, the paper's perfect foresight of the no-battery price
    and of the demand; or one known at bid time, from the intervals before only
    (:mod:`market_emulator.forecast`): ``persistence``, ``seasonal_day`` /
    ``seasonal_week`` (the same time a day / a week earlier), ``learned`` (gradient-boosted
    trees refitted weekly on the past); or ``predispatch``, AEMO's own: the latest
    pre-dispatch run published before the interval's gate (a dataset with its pre-dispatch
    table beside it, 30-minute intervals; its horizon the run's own periods);
    ``predispatch_corrected``, the same runs with pre-dispatch's error learned by price
    level from the intervals already cleared (it over-forecasts spikes)."""
    regularization: Annotated[float, Meta(ge=0, le=0.1)] = 1e-3
    """Weight of the quadratic term that makes each QP strictly convex, in scaled units
    (power / max power, price / max |price| of the window); small enough that the plan's
    revenue stays within 1e-5 (relative) of the exact MILP optimum on the paper run
    (measured: at most 2.5e-6; ``make bench``)."""
    solver: Literal["proxsuite", "piqp"] = "proxsuite"
    """The price-taker MPC's QP solver (:mod:`bidder.mpc`): ``proxsuite``, dense and
    warm-started on the condensed form (the paper's runs; O(H^3) per factorisation: fine
    at H = 48, slow at H = 288); ``piqp``, PIQP's sparse interior point on the banded form
    (O(H) per iteration; the five-minute configs). Their plan times are measured in
    ``docs/benchmarks.md``.
    Both agree with the exact MILP within 1e-5; their plans differ in the last digits,
    so a run's figures depend on the choice (``make bench`` prints both)."""
    tolerance: Annotated[float, Meta(gt=0, le=1e-3)] = 1e-6
    """proxsuite's absolute residual tolerance, in the same scaled units (PIQP's is fixed
    tighter, :data:`bidder.mpc._PIQP_EPS`)."""
    grid_cells: Annotated[int, Meta(ge=10, le=5000)] = 200
    """The exact price-maker MPC (``mpc_dp_*``): cells of its state-of-energy grid over
    the battery's range (200: 5.1 MWh for the paper's 1,029 MWh)."""
    first_step_mw: Annotated[float, Meta(gt=0)] = 0.5
    """The exact MPC's first step is chosen among powers this far apart, and every
    breakpoint of its price response (MW)."""
    offer_pricing: Literal["step", "margin", "floor", "value"] = "step"
    """How the exact MPC prices its offer (:mod:`bidder.dp_mpc`): ``step`` (just below the
    predicted price by ``offer_margin_aud_per_mwh`` when selling, above when buying),
    ``margin`` ($1 away), ``floor`` (sell at the floor, buy at the cap), ``value`` (at the
    value of the energy moved, by the plan's value of the state of energy: it clears
    whenever the price pays for the energy, whatever the forecast said)."""
    offer_margin_aud_per_mwh: Annotated[float, Meta(gt=0)] = 0.01
    """``step`` pricing's distance from the predicted price."""
    band_placement: Literal["value", "nearest"] = "value"
    """``mpc_dp_bands`` (:mod:`bidder.bands`): where a slice of the offer goes among the
    trading day's bands. ``value``: the cheapest band at or above the slice's value (a
    sale; the dearest at or below it for a purchase): energy moves only where the price
    pays for it. ``nearest``: a band that clears at the predicted price when one is worth
    it, else the one nearest the predicted price that clears (possibly the floor's or the
    cap's, which clear whatever the price)."""
    bids: Literal["pair", "curve", "bands"] = "pair"
    """The exact MPC's bid form (``mpc_dp_known``, ``mpc_dp_learned``; :mod:`bidder.curve`):
    ``pair``, one price and MW, the plan's first step (priced by ``offer_pricing``);
    ``curve``, the plan's value of stored energy as an offer curve, q(p) = the dispatch
    that maximises p q h + V1(state after q) at every price p, so that the realised price
    chooses the dispatch (up to ``foundation.bands.MAX_CURVE_STEPS`` steps a side, no NEM
    rule; needs ``market.battery_load_rule: demand_bid``); ``bands``, the same curve as the
    NEM takes it: ten band prices a side fixed for the trading day (where the day's prices
    and the energy's value fall, and at the spike levels), availabilities rebid every
    interval from the curve (``bidder.curve.nem_bands``)."""
    curve: Literal["value", "supply"] = "value"
    """How ``bids: curve`` is built (:mod:`bidder.curve`): ``value``, the price-taker's
    best dispatch at each price (the marginal value of stored energy; the market clears it
    in its stack); ``supply``, a price-maker's supply function through its best (price,
    MW) point against its modelled response at each price level the market may turn out
    at (needs ``response: anchored``, whose anchor is that level)."""
    curve_purchase_limit: Annotated[float, Meta(gt=0, le=1)] | None = None
    """A risk limit on a curve's (or bands') purchase side, as a share of the market's
    price cap: never buy at a price above it (0.1: a tenth of the cap, the threshold of
    the report's risk row ``bought_above_tenth_cap_share``). A curve at a value of stored
    energy that expects a spike buys up to that spike's price, and a 300 MW purchase is
    then the marginal bid of a steep merit order: it pays its own bid. None: no limit."""
    uncertainty: Literal["none", "error_scenarios"] = "none"
    """What the exact MPC (``mpc_dp_*``) takes of the forecast's uncertainty: ``none``, the
    point forecast is the future; ``error_scenarios``, its value of stored energy is the
    expectation over price scenarios, the forecast plus its own errors on each of the
    last ``scenario_days`` days at the same time of day and lead (:mod:`bidder.scenarios`,
    :meth:`bidder.planner.DPPlanner.plan`): the option value of energy kept for a spike
    a point forecast cannot see. Needs ``response: anchored`` (the scenario is the
    response's anchor)."""
    scenario_days: Annotated[int, Meta(ge=1, le=365)] = 32
    """``uncertainty: error_scenarios``: past days of errors, one scenario each."""
    scenario_persistence: Annotated[float, Meta(ge=0.0, le=1.0)] = 1.0
    """``uncertainty: error_scenarios``: how much of a scenario's future its recourse
    knows. 1, a two-stage program (each scenario's rest of the horizon planned on its own
    path); 0, each step's price independent of the path so far (the next step's value
    the mean over scenarios); between, the mix (:meth:`bidder.planner.DPPlanner.plan`)."""
    response: Literal["stack", "anchored"] = "stack"
    """How the price-maker MPCs model the market's response to their MW: ``stack``, one
    merit order in the MW the others serve (a market whose other players keep their offers:
    ``fixed``, ``fleet``); ``anchored``, the merit order's shape anchored each interval on
    the price forecast (a market whose offers move with the price level: ``history``).
    Known: the market's own stack or shape; learned: a stack in MW, or the price change the
    battery causes per band of the forecast (:mod:`bidder.response`)."""


class SupervisedACConfig(_Section):
    """The paper's Supervised Actor-Critic (``supervised_ac``; not torchrl's Soft
    Actor-Critic). Defaults: the paper's architecture and the authors' code's rates."""

    actor_hidden: tuple[Annotated[int, Meta(ge=1)], ...] = (20, 40, 50, 30, 12)
    """Hidden layer widths of the actor (its output: normalised MW and price)."""
    critic_hidden: tuple[Annotated[int, Meta(ge=1)], ...] = (20, 40, 30, 8)
    """Hidden layer widths of the critic (its output: the state value)."""
    activation: Literal["leaky_relu", "relu", "tanh"] = "leaky_relu"
    gamma: Annotated[float, Meta(ge=0, le=1)] = 0.98
    """Discount factor of the TD(0) target."""
    supervised_lr: PositiveFloat = 5e-3
    """beta_1: Adagrad step of the supervised actor update on 1/2 |a_A - a_S|^2."""
    policy_gradient_lr: PositiveFloat = 5e-3
    """beta_2: Adagrad step of the policy-gradient update, theta += beta_2 delta grad ln pi."""
    critic_lr: PositiveFloat = 1e-3
    """alpha: Adagrad step of the critic update on 1/2 delta^2."""
    exploration_sigma: NonNegativeFloat = 1.0
    """sigma of the exploration a_E ~ N(0, sigma), in normalised action units (the
    paper: 1)."""
    power_scale_mw: PositiveFloat | None = None
    """MW of one normalised power unit (None: the battery's largest power)."""
    price_scale_aud_per_mwh: PositiveFloat = 100.0
    """$/MWh of one normalised price unit."""
    k_schedule: Literal["paper", "adaptive"] = "paper"
    """``paper``: k = 0 for ``k_hold_intervals``, then + ``k_step`` every ``k_every``
    intervals up to ``k_max``. ``adaptive``: the same steps, taken only while the
    learner's recent realised revenue beats the supervisor's counterfactual."""
    k_hold_intervals: Annotated[int, Meta(ge=0)] = 400
    k_step: Annotated[float, Meta(ge=0, le=1)] = 0.005
    k_every: Annotated[int, Meta(ge=1)] = 10
    k_max: Annotated[float, Meta(ge=0, le=1)] = 0.5
    penalty_aud_per_mw: NonNegativeFloat = 50.0
    """mu for the power limits (eqs. 7-8): AUD per MW beyond the limit."""
    penalty_aud_per_mwh: NonNegativeFloat = 50.0
    """mu for the energy limits (eqs. 5, 9): AUD per MWh outside them if fully dispatched."""
    penalty_aud_per_aud_per_mwh: NonNegativeFloat = 1.0
    """mu for the price range: AUD per $/MWh beyond the cap or below the floor."""
    penalty_non_finite_aud: NonNegativeFloat = 10_000.0
    """Penalty for a bid that is not a finite number."""
    reward_scale: PositiveFloat = 1e-3
    """Reward fed to the learner = (revenue AUD - penalty AUD) x this (1e-3: thousands)."""
    normaliser_clip: PositiveFloat = 5.0
    """The running normaliser's output is clipped to +- this many standard deviations
    (its first statistics rest on a sample or two)."""


class ResidualConfig(_Section):
    """The residual learner (``residual_ac``): corrections to its supervisor's bid (the
    exact price-maker MPC on its learned stack), learned off-policy, acting only while it
    has earned the authority. Every quantity is relative to the battery or the market, so
    one setting serves any scenario."""

    hidden: tuple[Annotated[int, Meta(ge=1)], ...] = (64, 64)
    """Hidden layer widths of the actor and of the critic (ReLU)."""
    max_power_share: Annotated[float, Meta(gt=0, le=1)] = 0.1
    """Largest MW correction, as a share of the battery's largest power."""
    max_price_aud_per_mwh: PositiveFloat = 5.0
    """Largest correction of the offer price, $/MWh."""
    exploration_sigma: Annotated[float, Meta(ge=0, le=1)] = 0.3
    """Gaussian exploration of the proposed correction, in units of its largest size."""
    actor_lr: PositiveFloat = 3e-4
    """Adam step of the actor (it climbs the critic's estimate of its advantage)."""
    critic_lr: PositiveFloat = 1e-3
    """Adam step of the critic (regression of the advantage a correction earned)."""
    batch_size: Annotated[int, Meta(ge=1)] = 64
    """Transitions per update, sampled from the replay buffer."""
    buffer_size: Annotated[int, Meta(ge=1)] = 20_000
    """Transitions the replay buffer keeps (the oldest go first)."""
    warmup: Annotated[int, Meta(ge=1)] = 256
    """Transitions in the buffer before the first update."""
    updates_per_transition: Annotated[int, Meta(ge=0)] = 1
    """Gradient steps (critic, then actor) per transition once warm."""
    reward_scale: PositiveFloat = 1e-3
    """The learner is given the advantage in AUD times this."""
    trust_window: Annotated[int, Meta(ge=1)] = 192
    """Evaluations (every other interval without authority: about eight days) over which
    the learner's advantage over its supervisor is summed."""
    trust_min: Annotated[int, Meta(ge=1)] = 192
    """Evaluations the learner needs (after its warm-up) before it may take over."""
    trust_margin_aud: NonNegativeFloat = 0.0
    """The windowed advantage must exceed this (AUD) for the learner to act..."""
    trust_z: NonNegativeFloat = 3.0
    """... and be this many standard errors above zero (a one-sided test on the window's
    evaluations: a lucky streak does not hand over the battery)."""
    price_scale_aud_per_mwh: PositiveFloat = 100.0
    """$/MWh of one unit of the learner's price features."""


class ValueConfig(_Section):
    """The learner of the value of stored energy (``mpc_dp_value``, :mod:`bidder.value`):
    a value function of the state of energy and the features known at bid time, fitted
    by value iteration on the prices the market actually cleared at, offered as the curve
    in place of its supervisor's plan value while its curve beats the supervisor's in
    shadow. Every quantity is relative to the battery or the market."""

    gamma: Annotated[float, Meta(gt=0, lt=1)] = 0.998
    """Discount per interval of the value (0.998 at 30 minutes: a horizon of about ten
    days; chosen on June 2018 among 0.98 to 0.999)."""
    lam: Annotated[float, Meta(ge=0, le=1)] = 0.9
    """TD(lambda) along the replayed days: 0, each interval's target is the next
    interval's cleared price and the fitted value after it (fitted value iteration, no
    hindsight); 1, the best path through the cleared prices that followed (perfect
    hindsight, which overvalues flexibility). 0.9 chosen on June 2018 (0, 0.5, 0.9, 1)."""
    knots: Annotated[int, Meta(ge=1, le=20)] = 6
    """Pieces of the value's piecewise-linear shape in the state of energy."""
    ridge: NonNegativeFloat = 1e-4
    """Ridge penalty of the fit, relative to the scale of the features."""
    replay_days: Annotated[int, Meta(ge=1)] = 28
    """Days of settled intervals the fit uses (the oldest go first)."""
    warmup_days: Annotated[int, Meta(ge=1)] = 7
    """Days of settled intervals before the first fit."""
    refit_every: Annotated[int, Meta(ge=1)] = 48
    """Intervals between fits."""
    sweeps: Annotated[int, Meta(ge=1)] = 20
    """Value-iteration sweeps per fit (each starts from the last fit's values)."""
    trust_days: Annotated[int, Meta(ge=1)] = 7
    """Days over which the learner's curve is compared with its supervisor's (each day
    both start from the plant's state of energy, one applied and one cleared in shadow)."""
    trust_z: NonNegativeFloat = 1.0
    """The learner acts while its daily advantage over the last ``trust_days`` is above
    zero by this many standard errors."""
    price_scale_aud_per_mwh: PositiveFloat = 100.0
    """$/MWh of one unit of the forecast features (their asinh of price / this)."""
    terminal: bool = False
    """Also give the supervisor's planner the learned value as the value of the energy
    left at its horizon's end (the features of this gate standing in for the horizon's
    end, a day later at the same time of day); the supervisor the learner is judged
    against then plans with it too."""
    base: Literal["none", "plan"] = "none"
    """What the learned function is: ``none``, the value itself (V = b(s)ᵀ Θ x);
    ``plan``, a correction to the supervisor's plan value at the same gate (V = V1 of
    its plan + b(s)ᵀ Θ x): the plan keeps what the forecast's whole shape says, the fit
    learns what the plan gets wrong (its horizon's end, how often the forecast misses).
    Measured on June 2018 (curve): 0.91 x ``none`` with the learned forecast, 1.03 x with
    yesterday's prices; ``none`` kept (docs/history.md)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.terminal and self.base == "plan":
            raise ValueError("value.terminal with value.base: plan would value the plan's "
                             "horizon's end by the plan itself: choose one")


class ClockConfig(_Section):
    """How the emulator service paces the intervals."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    """``lockstep``: each interval's gate closes as soon as every live bidder has bid (or
    at ``gate_timeout_s``), then the next interval starts at once. ``realtime``: intervals
    follow the wall clock, ``interval length / speed`` each; late bids miss the gate."""
    speed: PositiveFloat = 1.0
    """Real time only: how many times faster than the market's own clock."""
    gate_timeout_s: PositiveFloat = 2.0
    """Lockstep: longest wait for the live bidders' bids, seconds (with no bidder alive,
    each interval waits this long, then clears with no bid). Real time ignores it: the
    gate closes when the interval's wall-clock window (length / ``speed``) ends."""
    start_timeout_s: NonNegativeFloat = 60.0
    """Longest wait for the scenario's bidder to come alive before the first interval
    (0: start at once); after it the run starts anyway and records no bids."""


class FeedConfig(_Section):
    """The real-market feed adapter (``pricemaker feed``): where the reports come from,
    how robustly they are fetched, and how the bidder's offers are settled in shadow."""

    base_url: str = "https://nemweb.com.au"
    """NEMWEB's address (live source); a test points it at a loopback server."""
    report: Literal["PUBLIC_DISPATCHIS_", "PUBLIC_PRICES_", "PUBLIC_TRADINGIS_"] = \
        "PUBLIC_DISPATCHIS_"
    """Which report to follow live: DISPATCHIS (one 5-minute interval per file), the
    daily PUBLIC_PRICES (5-minute DREGION and 30-minute TREGION), or TRADINGIS (the
    trading price: 30-minute before five-minute settlement; no demand, so with
    ``demand: shape``)."""
    poll_s: PositiveFloat = 15.0
    """Live: how often the listing is polled when nothing new came."""
    timeout_s: PositiveFloat = 10.0
    """One HTTP request's timeout (a stalled server counts as a failed attempt)."""
    attempts: Annotated[int, Meta(ge=1)] = 5
    """Tries per file (and per listing) before giving it up, with exponential backoff."""
    backoff_s: PositiveFloat = 0.5
    """First retry delay; doubles each retry (with jitter), up to 30 s."""
    max_fill_intervals: Annotated[int, Meta(ge=0)] = 0
    """A gap of at most this many intervals is filled by carrying the last price forward
    (marked estimated); a longer gap is reported and skipped. 0: never invent a price."""
    impact_aud_per_mwh_per_mw: NonNegativeFloat = 0.0
    """Shadow settlement's estimated price impact: each MW sold lowers (bought raises) the
    settlement price by this much. 0: price-taker at the published price."""
    live_gate_s: PositiveFloat = 600.0
    """Live: longest wait for the next interval's report after its state is published
    (the gate stays open for bids until that report arrives)."""
    aemo_bids: bool = True
    """Also write every bid that counted in AEMO's layout (BIDDAYOFFER_D, BIDPEROFFER_D in
    ``OUT/aemo_bids/``; :mod:`market_emulator.aemo_bids`)."""
    duid_generation: Annotated[str, Meta(pattern=r"^[A-Z0-9_]{1,10}$")] = "PMKRG1"
    """The battery's generating unit in those tables (its discharge; an MMS DUID)."""
    duid_load: Annotated[str, Meta(pattern=r"^[A-Z0-9_]{1,10}$")] = "PMKRL1"
    """The battery's load unit (its charge)."""
    participant_id: Annotated[str, Meta(pattern=r"^[A-Z0-9_]{1,10}$")] = "PRICEMKR"
    """The participant the units belong to."""
    uncleared_warning_hours: PositiveFloat = 12.0
    """Warn (and count, ``summary.json`` ``uncleared``) when the bids' MW clear nothing for
    this long in a row although a price-taker offering the same MW at the floor (buying
    at the cap) would have cleared: bids priced where the market never goes, or planned
    for another load rule."""
    forecast: Literal["persistence", "seasonal_day", "seasonal_week", "learned",
                      "predispatch"] = "seasonal_day"
    """The price and demand forecast the adapter publishes: made from the stream itself by
    the emulator's forecasters known at bid time (:mod:`market_emulator.forecast`; never
    from an interval not yet reported), or ``predispatch``, AEMO's own, read from its
    PUBLIC_PREDISPATCHIS reports (:mod:`market_emulator.predispatch`: the latest run
    published at or before the interval's gate, as the emulator's ``mpc.forecast:
    predispatch``; 30-minute intervals only). The paper's perfect forecast has no meaning
    here."""
    forecast_fallback: Literal["persistence", "seasonal_day", "seasonal_week", "learned"] = \
        "seasonal_day"
    """``forecast: predispatch``: what is published for an interval no pre-dispatch run
    forecasts (none received, or the newest too old); ``forecast_source`` says so."""
    predispatch_max_age_min: PositiveFloat = 90.0
    """``forecast: predispatch``: a run published longer than this before the gate is
    too old to use (AEMO publishes one every 30 minutes: 90 lets two go missing)."""
    demand: Literal["reported", "shape"] = "reported"
    """The demand the adapter publishes: ``reported``, AEMO's TOTALDEMAND (a report
    without it yields no interval); ``shape``, the MW the config's other players' offers
    (sorted, as the history-anchored market's shape) serve at the published price, that
    market's convention for prices without demand: price-only reports (TRADINGIS) then
    yield intervals, as AEMO's monthly price tables drive the emulator."""


class ServicesConfig(_Section):
    """The distributed run: names on the network, how to reach it, and the clock."""

    prefix: str = "pm"
    """First chunk(s) of every key."""
    market_id: str = "emulated"
    agent_id: str = "battery"
    """The battery's agent id (its bid, dispatch and telemetry keys)."""
    zenoh: ZenohConfig = ZenohConfig()
    """The network: peer on loopback by default. ``pricemaker run`` fills in endpoints."""
    clock: ClockConfig = ClockConfig()

    def __post_init__(self) -> None:
        super().__post_init__()
        from gateway.keys import Keys, validate_id

        Keys(self.prefix, self.market_id)
        validate_id("agent id", self.agent_id)


class ScenarioConfig(_Section):
    """One scenario: data, market, battery, supervisor and accounting."""

    name: str
    """Scenario name, copied into every output."""
    data: DataConfig
    market: MarketConfig
    battery: BatteryConfig
    mpc: MPCConfig = MPCConfig()
    seed: Annotated[int, Meta(ge=0, le=2**32 - 1)] = 0
    """The one seeding point of a run (0 to 2^32 - 1: what numpy and gymnasium take)."""
    accounting: Literal["corrected", "faithful"] = "corrected"
    """``corrected``: the model as it should be. ``faithful``: the authors' code's
    accounting, to compare with their recorded figures (each step moves MW x 1 h of energy
    whatever the interval length; the battery's offer replaces the last of the other
    players' offers; the state of energy is clipped to its limits)."""
    supervised_ac: SupervisedACConfig = SupervisedACConfig()
    """The paper's learner (``--controller supervised_ac``, ``supervised_ac_pm``)."""
    residual: ResidualConfig = ResidualConfig()
    """The residual learner (``--controller residual_ac``)."""
    value: ValueConfig = ValueConfig()
    """The learner of the value of stored energy (``--controller mpc_dp_value``)."""
    services: ServicesConfig = ServicesConfig()
    """The services' names, network and clock (only the distributed run reads it)."""
    feed: FeedConfig = FeedConfig()
    """The real-market feed adapter (only ``pricemaker feed`` reads it)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mpc.bids != "pair" and (self.market.battery_load_rule != "demand_bid"
                                         or self.accounting == "faithful"):
            raise ValueError(f"mpc.bids: {self.mpc.bids} needs market.battery_load_rule: demand_bid and "
                             "the corrected accounting (a curve buys only where the price "
                             "is at or below each step's price)")
        if self.mpc.uncertainty != "none" and self.mpc.response != "anchored":
            raise ValueError(f"mpc.uncertainty: {self.mpc.uncertainty} needs mpc.response: "
                             "anchored (each price scenario is the anchor of the response)")
        if self.feed.forecast == "predispatch" and self.data.resolution_min != 30:
            raise ValueError("feed.forecast: predispatch forecasts half-hours: it needs "
                             "data.resolution_min: 30 (P5MIN, the five-minute pre-dispatch, "
                             "is not read)")
        if self.mpc.bids != "pair" and self.mpc.curve == "supply" and \
                self.mpc.response != "anchored":
            raise ValueError("mpc.curve: supply needs mpc.response: anchored (its price "
                             "levels are the anchor of the response)")

    @property
    def interval_hours(self) -> float:
        """Length of one interval, hours."""
        return self.data.resolution_min / 60.0

    @property
    def participant(self) -> str:
        """Who a bidder is to the market: its battery, readable, and a fingerprint of what
        the market and the bidder must agree on (data, market, battery, accounting)."""
        import hashlib

        b = self.battery
        shared = msgspec.json.encode([self.data, self.market, self.battery, self.accounting])
        return (f"{b.energy_capacity_mwh:g}MWh/{b.max_discharge_mw:g}MW/{b.max_charge_mw:g}MW/"
                f"{hashlib.sha256(shared).hexdigest()[:8]}")

    def fingerprints(self) -> dict[str, str]:
        """A fingerprint of each part a run's records depend on (``data``, ``market``,
        ``battery``, ``accounting``): what a journal must share with the run resuming it,
        each named so that a refusal can say which part differs."""
        import hashlib

        return {name: hashlib.sha256(msgspec.json.encode(getattr(self, name))).hexdigest()[:12]
                for name in ("data", "market", "battery", "accounting")}

    @property
    def energy_hours(self) -> float:
        """Hours of energy one interval's MW move: the interval length, or 1 h under the
        ``faithful`` accounting (the authors' code). From the config alone: a bidder
        needs no market data."""
        return 1.0 if self.accounting == "faithful" else self.interval_hours


def duplicate_keys(text: str) -> list[str]:
    """Every key given twice in one mapping of a YAML document, with both lines (YAML
    parsers keep the last silently: a second ``battery:`` section would replace the
    first). Empty for a document that does not parse (the decoder then says why)."""
    import yaml

    try:  # (libyaml's parser where it is there: a tenth of the pure one's time at start-up)
        root = yaml.compose(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError:
        return []
    from collections import deque

    found: list[str] = []
    queue = deque([(root, "")])  # in document order: an aliased node is named where it is
    visited: set[int] = set()
    while queue:
        node, where = queue.popleft()
        if id(node) in visited:  # an alias: its node was looked at (no blow-up on nested ones)
            continue
        visited.add(id(node))
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            for key, value in node.value:
                name = str(key.value)
                line = key.start_mark.line + 1
                if name in seen:
                    found.append(f"`{where}{name}` is given twice (lines {seen[name]} and "
                                 f"{line}): one of them would be ignored")
                seen.setdefault(name, line)
                queue.append((value, f"{where}{name}."))
        elif isinstance(node, yaml.SequenceNode):
            queue.extend((v, f"{where}[{i}].") for i, v in enumerate(node.value))
    return sorted(found)


def load_config(path: str | Path, **overrides: object) -> ScenarioConfig:
    """Read, decode and validate a scenario YAML; ``overrides`` replace top-level fields (a
    mapping given for a section replaces only the fields it names).
    A key given twice in one section (or a section given twice) is an error naming both
    lines."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    twice = duplicate_keys(raw.decode("utf-8", errors="replace"))
    if twice:
        raise ConfigError(f"{path}: " + "; ".join(twice))
    try:
        config = msgspec.yaml.decode(raw, type=ScenarioConfig)
        if overrides:
            # Through builtins, so that overrides are checked like the file; a mapping for a
            # section updates its fields (the rest of the section stays as the file says).
            fields = msgspec.to_builtins(config)
            for key, value in overrides.items():
                value = msgspec.to_builtins(value)
                if isinstance(value, dict) and isinstance(fields.get(key), dict):
                    value = {**fields[key], **value}
                fields[key] = value
            config = msgspec.convert(fields, ScenarioConfig)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    except ValueError as exc:  # an override a section's own rules refuse (replace() runs them)
        raise ConfigError(f"{path}: {exc}") from exc
    except TypeError as exc:  # an override naming no field
        raise ConfigError(f"{path}: {exc}") from exc
    return config
