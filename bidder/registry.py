"""Every controller by name: one table of :class:`ControllerSpec`, what ``--controller``
and ``--controllers`` accept, and the one place that builds each from a scenario config.

The in-process run, the bidder service, the sweep and the held-out evaluation all build
their controllers here, so a name means the same controller everywhere. Adding one is a
:class:`ControllerSpec` in :data:`SPECS` and its module (``docs/controllers.md`` works an
example through); every list of names below is derived from the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from foundation.config import ScenarioConfig

if TYPE_CHECKING:  # (the controllers are imported when one is built: the command line
    # reads the names below in every process, and most processes build none or one)
    from bidder.controller import Controller

__all__ = ["ACTION_CONTROLLERS", "CONTROLLERS", "ControllerSpec", "Factory",
           "LEARNED_CONTROLLERS", "PAPER_CONTROLLERS", "SPECS", "Stack", "controllers_help", "describe",
           "make_controller", "register", "with_supervisors"]

Stack = tuple[np.ndarray, np.ndarray]
"""The other players' offers: (prices $/MWh, MW)."""
Factory = Callable[..., "Controller"]
"""``factory(cfg, *, record, stack, **learner) -> Controller``: ``record`` keeps every MPC
problem (cross-checks); ``stack`` the other players' offers for a controller given them
(None: read from the config); ``learner`` the bidder service's policy holder and
transition sink for a policy learner (empty: the learner lives in the controller)."""


@dataclass(frozen=True)
class ControllerSpec:
    """One controller: its name, what it is (as its outputs say it) and how it is built."""

    name: str
    learns: Literal["policy", "value", "model", "none"]
    """``policy``: a learned policy acts (with a supervisor; a trainer in the distributed
    run); ``value``: a learned value of stored energy is the offer curve (with a
    supervisor; learned in the bidder); ``model``: a model-based controller that learns
    its model of the market online; ``none``: fixed."""
    factory: Factory
    doc: str
    """One line for ``--help`` and the docs."""
    supervisor: str = ""
    """The controller it is supervised by ("" for none)."""
    knows_offers: bool = False
    """It is given the other players' offers (an upper-bound baseline: no real market
    tells a bidder that)."""
    policy: Literal["", "supervised_ac", "residual"] = ""
    """A policy learner's config section and trainer (``supervised_ac``: the paper's,
    whose trainer sends the actor's mean for the bidder's next state, a
    :class:`gateway.messages.PolicyAction`; ``residual``: :mod:`trainer.residual`)."""
    paper: bool = False
    """Part of the paper's experiment (what ``pricemaker run`` runs by default)."""
    bid_forms: tuple[str, ...] = ("pair",)
    """The bid forms it makes (:attr:`foundation.config.MPCConfig.bids`): a controller
    that makes ``pair`` only ignores the setting."""
    uncertainty: tuple[str, ...] = ("none",)
    """The :attr:`foundation.config.MPCConfig.uncertainty` it plans under: one that has
    ``none`` only plans on the point forecast whatever the setting."""


# ---------------------------------------------------------------------------- factories


def _mpc(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
         **_: object) -> Controller:
    from bidder.controller import MPCController

    return MPCController(cfg.battery, cfg.energy_hours, cfg.mpc, agent_id=cfg.services.agent_id,
                         record=record)


def _supervised_ac(name: str, supervisor: str | None) -> Factory:
    def build(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
              **learner: object) -> Controller:
        from bidder.learned import SupervisedACController

        sup = make_controller(supervisor, cfg) if supervisor else None
        return SupervisedACController(cfg.battery, cfg.energy_hours, cfg.mpc, cfg.supervised_ac,
                                      seed=cfg.seed, agent_id=cfg.services.agent_id, name=name,
                                      supervisor=sup, **learner)  # type: ignore[arg-type]
    return build


def _residual_ac(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
                 **learner: object) -> Controller:
    from bidder.residual import ResidualController

    supervisor = make_controller("mpc_dp_learned", cfg)
    return ResidualController(cfg.battery, cfg.energy_hours, cfg.residual, supervisor,  # type: ignore[arg-type]
                              seed=cfg.seed, agent_id=cfg.services.agent_id, name="residual_ac",
                              **learner)  # type: ignore[arg-type]


def _value(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
           **_: object) -> Controller:
    import msgspec

    from bidder.value import ValueController

    # A value is offered as a curve: the supervisor bids one too (bands when told).
    bids = cfg.mpc.bids if cfg.mpc.bids != "pair" else "curve"
    sup_cfg = msgspec.structs.replace(cfg, mpc=msgspec.structs.replace(cfg.mpc, bids=bids))
    supervisor = make_controller("mpc_dp_learned", sup_cfg, record=record)
    return ValueController(cfg.battery, cfg.energy_hours, cfg.value, supervisor,  # type: ignore[arg-type]
                           agent_id=cfg.services.agent_id)


def _given(cfg: ScenarioConfig, stack: Stack | None) -> Stack:
    if stack is None:
        from foundation.stack import other_offers

        stack = other_offers(cfg)
    return np.asarray(stack[0], float), np.asarray(stack[1], float)


def _price_maker(name: str, known: bool) -> Factory:
    def build(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
              **_: object) -> Controller:
        from bidder.price_maker import KnownCurve, LearnedCurve, PriceMakerMPCController

        if known:
            price, mw = _given(cfg, stack)
            shape = None
            if cfg.mpc.response == "anchored":
                from bidder.response import AnchoredStack

                shape = AnchoredStack(price, mw)
            response = KnownCurve(price, mw, window_mw=max(cfg.battery.max_discharge_mw,
                                                           cfg.battery.max_charge_mw),
                                  shape=shape)
        else:
            response = LearnedCurve()
        return PriceMakerMPCController(cfg.battery, cfg.energy_hours, cfg.mpc,
                                       agent_id=cfg.services.agent_id, record=record,
                                       response=response, name=name)
    return build


def _dp(name: str, known: bool) -> Factory:
    def build(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
              **_: object) -> Controller:
        from bidder.dp_mpc import DPMPCController
        from bidder.response import AnchoredStack, KnownStack, LearnedImpact, LearnedStack

        anchored = cfg.mpc.response == "anchored"
        if known:
            model = (AnchoredStack if anchored else KnownStack)(*_given(cfg, stack))
        else:
            model = LearnedImpact() if anchored else LearnedStack()
        m = cfg.mpc
        return DPMPCController(cfg.battery, cfg.energy_hours, cfg.interval_hours, model,
                               agent_id=cfg.services.agent_id, name=name, record=record,
                               cells=m.grid_cells, first_step_mw=m.first_step_mw,
                               offer_pricing=m.offer_pricing,
                               margin_aud_per_mwh=m.offer_margin_aud_per_mwh, bids=m.bids,
                               curve=m.curve, curve_purchase_limit=m.curve_purchase_limit,
                               uncertainty=m.uncertainty,
                               scenario_days=m.scenario_days,
                               persistence=m.scenario_persistence, horizon=m.horizon)
    return build


def _dp_bands(cfg: ScenarioConfig, *, record: bool = False, stack: Stack | None = None,
              **_: object) -> Controller:
    from bidder.bands import BandedDPMPC

    inner = make_controller("mpc_dp_learned", cfg, record=record)
    inner.name = "mpc_dp_bands"
    return BandedDPMPC(inner, name="mpc_dp_bands",  # type: ignore[arg-type]
                       placement=cfg.mpc.band_placement)


# ---------------------------------------------------------------------------- the table

_UNCERTAINTY = ("none", "error_scenarios")
"""What the exact MPC plans under (:class:`bidder.dp_mpc.DPMPCController`)."""

SPECS: dict[str, ControllerSpec] = {}
"""Every controller by name, in the order ``--help`` lists them."""


def register(spec: ControllerSpec) -> ControllerSpec:
    """Add ``spec`` to :data:`SPECS` (a name taken twice is an error)."""
    if spec.name in SPECS:
        raise ValueError(f"controller {spec.name!r} is registered twice")
    if spec.supervisor and spec.supervisor not in SPECS:
        raise ValueError(f"controller {spec.name!r}: its supervisor {spec.supervisor!r} is "
                         "not registered (register it first)")
    SPECS[spec.name] = spec
    return spec


for _spec in (
    ControllerSpec("mpc", "none", _mpc, "the paper's price-taker MPC", paper=True),
    ControllerSpec("supervised_ac", "policy", _supervised_ac("supervised_ac", None),
                   "the paper's learner (Supervised Actor-Critic) on mpc", supervisor="mpc",
                   policy="supervised_ac", paper=True),
    ControllerSpec("mpc_pm_known", "none", _price_maker("mpc_pm_known", True),
                   "the price-maker-aware (secant) MPC, given the other players' offers",
                   knows_offers=True),
    ControllerSpec("mpc_pm_learned", "model", _price_maker("mpc_pm_learned", False),
                   "the price-maker-aware (secant) MPC, its price response learned online"),
    ControllerSpec("supervised_ac_pm", "policy",
                   _supervised_ac("supervised_ac_pm", "mpc_pm_learned"),
                   "the paper's learner supervised by mpc_pm_learned",
                   supervisor="mpc_pm_learned", policy="supervised_ac"),
    ControllerSpec("mpc_dp_known", "none", _dp("mpc_dp_known", True),
                   "the exact price-maker MPC (dynamic programming on the merit order's "
                   "steps), given the other players' offers", knows_offers=True,
                   bid_forms=("pair", "curve", "bands"), uncertainty=_UNCERTAINTY),
    ControllerSpec("mpc_dp_learned", "model", _dp("mpc_dp_learned", False),
                   "the exact price-maker MPC on the stack it learns online",
                   bid_forms=("pair", "curve", "bands"), uncertainty=_UNCERTAINTY),
    ControllerSpec("mpc_dp_bands", "model", _dp_bands,
                   "mpc_dp_learned bidding as the NEM takes it: an offer curve in ten bands "
                   "priced for the trading day"),
    ControllerSpec("residual_ac", "policy", _residual_ac,
                   "a residual learner on mpc_dp_learned that acts only while it beats it",
                   supervisor="mpc_dp_learned", policy="residual"),
    ControllerSpec("mpc_dp_value", "value", _value,
                   "a learned value of stored energy offered as the curve of mpc_dp_learned, "
                   "while that curve beats the plan's", supervisor="mpc_dp_learned",
                   bid_forms=("curve", "bands"), uncertainty=_UNCERTAINTY),
):
    register(_spec)
del _spec

CONTROLLERS = tuple(SPECS)
"""Every controller's name (``--controller`` and ``--controllers`` accept these)."""
LEARNED_CONTROLLERS = tuple(n for n, s in SPECS.items() if s.policy)
"""The controllers with a policy learner (a trainer in the distributed run)."""
ACTION_CONTROLLERS = tuple(n for n, s in SPECS.items() if s.policy == "supervised_ac")
"""The learned controllers whose trainer sends the actor's mean for the bidder's next state
(the paper's learner, :class:`gateway.messages.PolicyAction`): in strict mode their
bidder acts on it and needs the weights only without it."""
FEED_CONTROLLERS = tuple(n for n, s in SPECS.items() if not s.knows_offers)
"""The controllers a real market's feed runs: not those given the other players' offers
(a real market publishes no one's offers at bid time)."""
RECOMMENDED_ON_FEED = "mpc_dp_learned"
"""The controller ``pricemaker live`` runs unless told: the best or near it in every
setting measured on the 2018 replay (docs/feed.md has the table)."""
PAPER_CONTROLLERS = tuple(n for n, s in SPECS.items() if s.paper)
"""What ``pricemaker run`` runs by default: the paper's experiment."""


def controllers_help() -> str:
    """Every controller with its one line (the epilog of ``simulate --help`` and ``run
    --help``)."""
    width = max(map(len, SPECS))
    return "controllers:\n" + "\n".join(f"  {n:<{width}}  {s.doc}" for n, s in SPECS.items())


def describe(name: str) -> dict[str, str]:
    """``learns`` and ``supervisor`` of a controller, as its outputs carry them."""
    spec = SPECS[name]
    return {"learns": spec.learns, "supervisor": spec.supervisor}


def with_supervisors(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``names`` with every learner's supervisor added before it where missing, so that
    each learner can be compared with the controller it learns from."""
    out: list[str] = []
    for n in names:
        sup = SPECS[n].supervisor if n in SPECS else ""
        if sup and sup not in names and sup not in out:
            out.append(sup)
        if n not in out:
            out.append(n)
    return tuple(out)


def make_controller(name: str, cfg: ScenarioConfig, *, record: bool = False,
                    stack: Stack | None = None, **learner: object) -> Controller:
    """The controller ``name`` for scenario ``cfg`` (see :data:`Factory` for the rest)."""
    try:
        spec = SPECS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r} (known: {', '.join(SPECS)})") from None
    return spec.factory(cfg, record=record, stack=stack, **learner)
