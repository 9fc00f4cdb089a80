"""Which learner a learned controller has, and one transition learned by it: the same
two calls for the trainer service and for a controller learning in one process."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Union

import numpy as np

from foundation.config import ResidualConfig, ScenarioConfig, SupervisedACConfig
from gateway.messages import Transition
from trainer.networks import ACT_DIM, OBS_DIM, RESIDUAL_ACT_DIM, RESIDUAL_OBS_DIM
from trainer.supervised_ac import SupervisedAC, transition_tensors

if TYPE_CHECKING:  # imported when used: its replay buffer is torchrl's, the paper's is not
    from trainer.residual import ResidualLearner

__all__ = ["Learner", "TransitionError", "action_for", "check_transition", "learn", "learner_for",
           "make_learner", "next_action"]

Learner = Union[SupervisedAC, "ResidualLearner"]


def learner_for(section: SupervisedACConfig | ResidualConfig, seed: int) -> Learner:
    """The learner a config section describes (the paper's, or the residual one)."""
    if isinstance(section, ResidualConfig):
        from trainer.residual import ResidualLearner

        return ResidualLearner(section, seed=seed)
    return SupervisedAC(section, seed=seed)


def make_learner(controller: str, config: ScenarioConfig) -> Learner:
    """The learner behind a learned controller: the residual learner for ``residual_ac``,
    the paper's Supervised Actor-Critic otherwise."""
    section = config.residual if controller == "residual_ac" else config.supervised_ac
    return learner_for(section, config.seed)


class TransitionError(ValueError):
    """A transition this learner cannot take in (the reason is the text)."""


def check_transition(learner: Learner, msg: Transition) -> None:
    """:class:`TransitionError` unless ``msg``'s vectors have this learner's sizes (a
    decoded Transition can still carry any number of values)."""
    if isinstance(learner, SupervisedAC):
        want = {"observation": OBS_DIM, "supervisor_action": ACT_DIM,
                "actor_action": ACT_DIM, "next_observation": OBS_DIM}
    else:
        want = {"observation": RESIDUAL_OBS_DIM, "actor_action": RESIDUAL_ACT_DIM}
    for name, n in want.items():
        got = len(getattr(msg, name))
        if got != n:
            raise TransitionError(f"{name} has {got} values, this learner takes {n}")


def learn(learner: Learner, msg: Transition, *,
          policy_ready: Callable[[], None] | None = None) -> dict[str, float | None]:
    """One transition learned; the training metrics it gives (TrainingMetrics fields).
    ``policy_ready`` is called as soon as the policy a bidder acts on is final (for the
    paper's learner before its critic step, otherwise at the end)."""
    if not isinstance(learner, SupervisedAC):  # the residual learner
        r = learner.learn(msg.observation, msg.actor_action, msg.reward)
        if policy_ready is not None:
            policy_ready()
        return {"supervised_loss": None, "critic_loss": r.critic_loss, "delta": None,
                "value": None, "actor_loss": r.actor_loss or 0.0, "advantage": r.advantage}
    u = learner.learn_tensors(*transition_tensors(msg), policy_ready=policy_ready)
    return {"supervised_loss": u.supervised_loss, "critic_loss": u.critic_loss,
            "delta": u.delta, "value": u.value, "actor_loss": -u.delta * u.log_prob}


def action_for(learner: Learner, observation: tuple[float, ...]) -> tuple[float, ...] | None:
    """The actor's mean for a raw ``observation`` from the policy as it is now, what a
    bidder holding these weights computes (the same function). None for the residual
    learner (its bidder's features are its own); :class:`TransitionError` for an
    observation of the wrong size."""
    if not isinstance(learner, SupervisedAC):
        return None
    if len(observation) != OBS_DIM:
        raise TransitionError(f"observation has {len(observation)} values, not {OBS_DIM}")
    return tuple(learner.actor_mean(np.array(observation, dtype=np.float64)).tolist())


def next_action(learner: Learner, msg: Transition) -> tuple[float, ...] | None:
    """Inside ``policy_ready`` of ``learn(learner, msg)``: the actor's mean for ``msg``'s
    next state from the policy as it is now, what a bidder acting on that state computes
    from these weights (:meth:`SupervisedAC.next_actor_mean`: the same numbers). None for
    the residual learner (its bidder's features are its own) and after a terminal
    transition."""
    if not isinstance(learner, SupervisedAC) or msg.terminal:
        return None
    return tuple(learner.next_actor_mean().tolist())
