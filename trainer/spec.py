"""The policies' tensors by name, shape and dtype, without torch.

What a bidder checks a weights payload against (:class:`trainer.holder.PolicyHolder`):
the names and shapes that :mod:`trainer.networks` gives its torch modules' state dicts
(tested equal), computed from the config alone, so that a bidder acting on its
trainer's actions never loads torch (about 250 MB of a process's memory).
"""

from __future__ import annotations

import numpy as np

from foundation.config import ResidualConfig, SupervisedACConfig

__all__ = ["ACT_DIM", "OBS_DIM", "RESIDUAL_ACT_DIM", "RESIDUAL_OBS_DIM", "policy_spec"]

OBS_DIM = 5
"""The paper learner's state: price forecast, last price, state of energy, step, demand."""
ACT_DIM = 2
"""Its action: power and price, each normalised."""
RESIDUAL_OBS_DIM = 9
"""The residual learner's features (:mod:`trainer.residual`)."""
RESIDUAL_ACT_DIM = 2

Spec = dict[str, tuple[tuple[int, ...], np.dtype]]


def _mlp(prefix: str, n_in: int, hidden: tuple[int, ...], n_out: int) -> Spec:
    # nn.Sequential of Linear and activation layers: the Linear layers are its even
    # entries (0, 2, ...), each a float32 weight (out, in) and bias (out,).
    out: Spec = {}
    for i, width in enumerate((*hidden, n_out)):
        out[f"{prefix}{2 * i}.weight"] = ((width, n_in), np.dtype(np.float32))
        out[f"{prefix}{2 * i}.bias"] = ((width,), np.dtype(np.float32))
        n_in = width
    return out


def policy_spec(config: SupervisedACConfig | ResidualConfig) -> Spec:
    """Every tensor a bidder needs of the policy: the actor (``actor.*``) and, for the
    paper's learner, its state normaliser (``norm.*``, float64)."""
    if isinstance(config, ResidualConfig):
        return _mlp("actor.", RESIDUAL_OBS_DIM, config.hidden, RESIDUAL_ACT_DIM)
    spec = _mlp("actor.", OBS_DIM, config.actor_hidden, ACT_DIM)
    f64 = np.dtype(np.float64)
    spec.update({"norm.count": ((), f64), "norm.mean": ((OBS_DIM,), f64),
                 "norm.m2": ((OBS_DIM,), f64)})
    return spec
