"""The bidder's pure core: controller, then shield, then the bid that goes out; and, once
the interval has cleared, its outcome back to a controller that learns.

The same object runs in one process (``pricemaker simulate``) and in the bidder service,
so the two make the same bid from the same state, bit for bit, and tell a learner the
same outcome. It keeps no state of energy: each decision takes it from the plant's
telemetry.
"""

from __future__ import annotations

import msgspec

from bidder.controller import Controller, ControllerOutput, Learner, Outcome
from bidder.shield import Shield, ShieldDecision
from gateway.messages import Bid, BidInfo, MarketState, Telemetry

__all__ = ["BidderCore"]


class BidderCore:
    """Turns (market state, telemetry) into the one bid of an interval."""

    def __init__(self, controller: Controller, shield: Shield, agent_id: str):
        self.controller = controller
        self.shield = shield
        self.agent_id = agent_id
        self.last_decision: ShieldDecision | None = None
        self.last_output: ControllerOutput | None = None
        """The shield's verdict on the last bid (its violations feed a learner's penalty),
        and what the controller proposed."""
        self.learner: Learner | None = controller if isinstance(controller, Learner) else None
        """The controller, when it learns online (:class:`bidder.controller.Learner`)."""

    @property
    def awaiting(self) -> int | None:
        """The interval whose outcome the controller waits for before its next decision."""
        if self.learner is None or self.last_decision is None:
            return None
        return self.learner.awaiting

    def observe(self, outcome: Outcome) -> None:
        """The outcome of the last bid, for a controller that learns (before the next act)."""
        if self.learner is not None and self.last_decision is not None:
            self.learner.observe(outcome, self.last_decision)

    def finish(self) -> None:
        """The run has ended."""
        if self.learner is not None:
            self.learner.finish()

    def summary(self) -> dict[str, object]:
        """The controller's figures for the run's ``summary.json``: its own
        (:meth:`~bidder.controller.Controller.summary`) and the merit order it learned."""
        out = dict(self.controller.summary())
        got = self.controller.learned_curve()
        if got is not None:
            out["learned_stack"] = {"points": got[3], "steps": int(len(got[0]))}
        return out

    def act(self, state: MarketState, telemetry: Telemetry, *, sequence: int = 0) -> Bid:
        """The bid for ``state.interval_id`` (``abstain=True`` when there is none), with
        what the shield found in :attr:`Bid.info`."""
        out = self.controller.decide(state, telemetry)
        decision = self.shield.apply(out.proposed, out.supervisor, state, telemetry)
        info = BidInfo(
            supervisor_bid_power_mw=out.supervisor.power_mw if out.supervisor else None,
            shield_fired=decision.fired,
            violations_before_shield=decision.proposed.kinds,
            controller_failed=out.proposed is None and out.supervisor is None,
            actor_bid_power_mw=out.actor_bid_power_mw, k=out.k, policy_version=out.policy_version,
            shadow_power_mw=out.shadow.power_mw if out.shadow is not None else None,
            shadow_price_aud_per_mwh=(out.shadow.price_aud_per_mwh if out.shadow is not None
                                      else None),
            shadow_bands=out.shadow.bands if out.shadow is not None else None,
            shadow_soe_mwh=out.shadow_soe_mwh,
            predicted_price_aud_per_mwh=out.predicted_price_aud_per_mwh,
            trust_score_aud=out.trust_score_aud,
            controller=self.controller.name,
        )
        self.last_decision = decision
        self.last_output = out
        common = {"agent_id": self.agent_id, "interval_id": state.interval_id,
                  "sequence": sequence, "epoch": state.epoch, "info": info}
        if decision.bid is None:
            return Bid(price_aud_per_mwh=0.0, power_mw=0.0, abstain=True, **common)
        return msgspec.structs.replace(decision.bid, **common)
