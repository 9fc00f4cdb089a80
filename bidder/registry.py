"""Every controller by name: what ``--controller`` and ``--controllers`` accept, and the
one place that builds each from a scenario config.

The in-process run, the bidder service, the sweep and the held-out evaluation all build
their controllers here, so a name means the same controller everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from foundation.config import ScenarioConfig

if TYPE_CHECKING:  # (the controllers are imported when one is built: the command line
    # reads the names below in every process, and most processes build none or one)
    from bidder.controller import Controller

__all__ = ["CONTROLLERS", "ControllerInfo", "INFO", "LEARNED_CONTROLLERS", "PAPER_CONTROLLERS",
           "describe", "make_controller", "supervisor_for", "with_supervisors"]

CONTROLLERS = ("mpc", "supervised_ac", "mpc_pm_known", "mpc_pm_learned", "supervised_ac_pm",
               "mpc_dp_known", "mpc_dp_learned", "mpc_dp_bands", "residual_ac")
"""``mpc``: the paper's price-taker MPC. ``supervised_ac``: the paper's learner.
``mpc_pm_known`` / ``mpc_pm_learned``: the price-maker-aware MPC with the emulator's
stack known, or its price response learned online (:mod:`bidder.price_maker`).
``supervised_ac_pm``: the paper's learner supervised by ``mpc_pm_learned``.
``mpc_dp_known`` / ``mpc_dp_learned``: the exact price-maker MPC (dynamic programming on
the merit order's steps, :mod:`bidder.dp_mpc`) on the emulator's stack, or on the stack
it learns online. ``mpc_dp_bands``: ``mpc_dp_learned`` bidding as the NEM takes it, an
offer curve in ten bands priced for the trading day (:mod:`bidder.bands`).
``residual_ac``: a residual learner on ``mpc_dp_learned`` that acts
only while it beats it (:mod:`bidder.residual`)."""
LEARNED_CONTROLLERS = ("supervised_ac", "supervised_ac_pm", "residual_ac")
"""The controllers with a policy learner (a trainer in the distributed run)."""
ACTION_CONTROLLERS = ("supervised_ac", "supervised_ac_pm")
"""The learned controllers whose trainer sends the actor's mean for the bidder's next state
(the paper's learner, :class:`gateway.messages.PolicyAction`): in strict mode their
bidder acts on it and needs the weights only without it."""
PAPER_CONTROLLERS = ("mpc", "supervised_ac")
"""What ``pricemaker run`` runs by default: the paper's experiment."""


@dataclass(frozen=True)
class ControllerInfo:
    """What a controller is, as its outputs say it (``summary.json``, the reports)."""

    learns: Literal["policy", "model", "none"]
    """``policy``: a learned policy acts (with a supervisor); ``model``: a model-based
    controller that learns its model of the market online; ``none``: fixed."""
    supervisor: str = ""
    """The controller it is supervised by ("" for none)."""
    knows_offers: bool = False
    """It is given the other players' offers (an upper-bound baseline: no real market
    tells a bidder that)."""


INFO = {
    "mpc": ControllerInfo("none"),
    "supervised_ac": ControllerInfo("policy", "mpc"),
    "mpc_pm_known": ControllerInfo("none", knows_offers=True),
    "mpc_pm_learned": ControllerInfo("model"),
    "supervised_ac_pm": ControllerInfo("policy", "mpc_pm_learned"),
    "mpc_dp_known": ControllerInfo("none", knows_offers=True),
    "mpc_dp_learned": ControllerInfo("model"),
    "mpc_dp_bands": ControllerInfo("model"),
    "residual_ac": ControllerInfo("policy", "mpc_dp_learned"),
}


def describe(name: str) -> dict[str, str]:
    """``learns`` and ``supervisor`` of a controller, as its outputs carry them."""
    info = INFO[name]
    return {"learns": info.learns, "supervisor": info.supervisor}


def with_supervisors(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``names`` with every learner's supervisor added before it where missing, so that
    each learner can be compared with the controller it learns from."""
    out: list[str] = []
    for n in names:
        sup = INFO[n].supervisor if n in INFO else ""
        if sup and sup not in names and sup not in out:
            out.append(sup)
        if n not in out:
            out.append(n)
    return tuple(out)


def supervisor_for(name: str, cfg: ScenarioConfig) -> Controller | None:
    """The supervisor of a learned controller (None: the paper's price-taker MPC)."""
    return make_controller("mpc_pm_learned", cfg) if name == "supervised_ac_pm" else None


def make_controller(name: str, cfg: ScenarioConfig, *, record: bool = False,
                    stack: tuple[np.ndarray, np.ndarray] | None = None,
                    **learner: object) -> Controller:
    """The controller ``name`` for scenario ``cfg``.

    ``record``: keep every MPC problem (cross-checks). ``stack``: the other players'
    offers (prices $/MWh, MW) for the controllers that know them (``mpc_pm_known``);
    None reads them from the config. ``learner``: passed to a learned controller (its
    policy holder and transition sink in the bidder service)."""
    hours = cfg.energy_hours
    agent = cfg.services.agent_id
    if name == "mpc":
        from bidder.controller import MPCController

        return MPCController(cfg.battery, hours, cfg.mpc, agent_id=agent, record=record)
    if name == "residual_ac":
        from bidder.residual import ResidualController

        supervisor = make_controller("mpc_dp_learned", cfg)
        return ResidualController(cfg.battery, hours, cfg.residual, supervisor,  # type: ignore[arg-type]
                                  seed=cfg.seed, agent_id=agent, name=name, **learner)
    if name in LEARNED_CONTROLLERS:
        from bidder.learned import SupervisedACController

        return SupervisedACController(cfg.battery, hours, cfg.mpc, cfg.supervised_ac,
                                      seed=cfg.seed, agent_id=agent, name=name,
                                      supervisor=supervisor_for(name, cfg), **learner)
    if name in ("mpc_pm_known", "mpc_pm_learned"):
        from bidder.price_maker import KnownCurve, LearnedCurve, PriceMakerMPCController

        if name == "mpc_pm_known":
            if stack is None:
                from market_emulator.scenario import other_offers

                stack = other_offers(cfg)
            price, mw = stack
            shape = None
            if cfg.mpc.response == "anchored":
                from bidder.response import AnchoredStack

                shape = AnchoredStack(np.asarray(price, float), np.asarray(mw, float))
            response = KnownCurve(np.asarray(price, float), np.asarray(mw, float),
                                  window_mw=max(cfg.battery.max_discharge_mw,
                                                cfg.battery.max_charge_mw), shape=shape)
        else:
            response = LearnedCurve()
        return PriceMakerMPCController(cfg.battery, hours, cfg.mpc, agent_id=agent,
                                       record=record, response=response, name=name)
    if name == "mpc_dp_bands":
        from bidder.bands import BandedDPMPC

        inner = make_controller("mpc_dp_learned", cfg, record=record)
        inner.name = name  # type: ignore[attr-defined]
        return BandedDPMPC(inner, name=name,  # type: ignore[arg-type]
                           placement=cfg.mpc.band_placement)
    if name in ("mpc_dp_known", "mpc_dp_learned"):
        from bidder.dp_mpc import DPMPCController
        from bidder.response import AnchoredStack, KnownStack, LearnedImpact, LearnedStack

        anchored = cfg.mpc.response == "anchored"
        if name == "mpc_dp_known":
            if stack is None:
                from market_emulator.scenario import other_offers

                stack = other_offers(cfg)
            known = AnchoredStack if anchored else KnownStack
            model = known(np.asarray(stack[0], float), np.asarray(stack[1], float))
        else:
            model = LearnedImpact() if anchored else LearnedStack()
        m = cfg.mpc
        return DPMPCController(cfg.battery, hours, cfg.interval_hours, model, agent_id=agent,
                               name=name, record=record, cells=m.grid_cells,
                               first_step_mw=m.first_step_mw, offer_pricing=m.offer_pricing,
                               margin_aud_per_mwh=m.offer_margin_aud_per_mwh)
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
