"""Every controller by name: what ``--controller`` and ``--controllers`` accept, and the
one place that builds each from a scenario config.

The in-process run, the bidder service, the sweep and the held-out evaluation all build
their controllers here, so a name means the same controller everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from bidder.controller import Controller, MPCController
from foundation.config import ScenarioConfig

__all__ = ["CONTROLLERS", "ControllerInfo", "INFO", "LEARNED_CONTROLLERS", "PAPER_CONTROLLERS",
           "make_controller", "supervisor_for"]

CONTROLLERS = ("mpc", "supervised_ac", "mpc_pm_known", "mpc_pm_learned", "supervised_ac_pm")
"""``mpc``: the paper's price-taker MPC. ``supervised_ac``: the paper's learner.
``mpc_pm_known`` / ``mpc_pm_learned``: the price-maker-aware MPC with the emulator's
stack known, or its price response learned online (:mod:`bidder.price_maker`).
``supervised_ac_pm``: the paper's learner supervised by ``mpc_pm_learned``."""
LEARNED_CONTROLLERS = ("supervised_ac", "supervised_ac_pm")
"""The controllers with a policy learner (a trainer in the distributed run)."""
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


INFO = {
    "mpc": ControllerInfo("none"),
    "supervised_ac": ControllerInfo("policy", "mpc"),
    "mpc_pm_known": ControllerInfo("none"),
    "mpc_pm_learned": ControllerInfo("model"),
    "supervised_ac_pm": ControllerInfo("policy", "mpc_pm_learned"),
}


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
        return MPCController(cfg.battery, hours, cfg.mpc, agent_id=agent, record=record)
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
            response = KnownCurve(np.asarray(price, float), np.asarray(mw, float),
                                  window_mw=max(cfg.battery.max_discharge_mw,
                                                cfg.battery.max_charge_mw))
        else:
            response = LearnedCurve()
        return PriceMakerMPCController(cfg.battery, hours, cfg.mpc, agent_id=agent,
                                       record=record, response=response, name=name)
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
