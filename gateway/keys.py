"""The key expressions of the gateway protocol (``../shared/DESIGN.md``), built in one place.

| key                                    | message         | from            |
|----------------------------------------|-----------------|-----------------|
| ``<p>/market/<m>/state``               | MarketState     | emulator / feed |
| ``<p>/market/<m>/status``              | MarketStatus    | emulator / feed |
| ``<p>/market/<m>/bid/<agent>``         | Bid             | bidder          |
| ``<p>/market/<m>/clearing``            | Clearing        | emulator / feed |
| ``<p>/market/<m>/dispatch/<agent>``    | Dispatch        | emulator / feed |
| ``<p>/market/<m>/merit_order``         | MeritOrder      | emulator        |
| ``<p>/market/<m>/recap``               | RecapBatch      | emulator / feed |
| ``<p>/asset/<agent>/telemetry``        | Telemetry       | plant           |
| ``<p>/agent/<agent>/transition``       | Transition      | bidder          |
| ``<p>/agent/<agent>/transition_ack``   | TransitionAck   | trainer         |
| ``<p>/agent/<agent>/policy``           | PolicyWeights   | trainer         |
| ``<p>/agent/<agent>/policy_published`` | PolicyPublished | trainer         |
| ``<p>/agent/<agent>/action``           | PolicyAction    | trainer         |
| ``<p>/agent/<agent>/metrics``          | metrics         | trainer         |
| ``<p>/agent/<agent>/response``         | ResponseCurve   | bidder          |
| ``<p>/market/<m>/error/<agent>``       | ErrorReport     | emulator / feed |
| ``<p>/alive/<role>/<m>/<agent>``       | liveliness      | every process   |

``<p>`` is the configurable prefix (``pm``). Ids are single key chunks: no ``/``, no
wildcards.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Keys", "validate_id"]

_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")


def validate_id(kind: str, value: str) -> str:
    """An id usable as one key chunk, or ValueError naming it."""
    if not _ID.match(value):
        raise ValueError(f"{kind} {value!r} must be letters, digits, '_', '.' or '-' "
                         "(it becomes one chunk of a Zenoh key)")
    return value


@dataclass(frozen=True)
class Keys:
    """The keys of one market (and its agents) under one prefix."""

    prefix: str = "pm"
    market_id: str = "emulated"

    def __post_init__(self) -> None:
        for chunk in self.prefix.split("/"):
            validate_id("prefix chunk", chunk)
        validate_id("market id", self.market_id)

    @property
    def _m(self) -> str:
        return f"{self.prefix}/market/{self.market_id}"

    @property
    def state(self) -> str:
        return f"{self._m}/state"

    @property
    def status(self) -> str:
        return f"{self._m}/status"

    def bid(self, agent_id: str) -> str:
        return f"{self._m}/bid/{validate_id('agent id', agent_id)}"

    @property
    def bids(self) -> str:
        """Every agent's bid key (subscription)."""
        return f"{self._m}/bid/*"

    def agent_of_bid_key(self, key: str) -> str | None:
        head = f"{self._m}/bid/"
        rest = key[len(head):] if key.startswith(head) else ""
        return rest if rest and "/" not in rest else None

    @property
    def clearing(self) -> str:
        return f"{self._m}/clearing"

    @property
    def merit_order(self) -> str:
        return f"{self._m}/merit_order"

    @property
    def recap(self) -> str:
        """The cleared intervals for watchers, in batches (:class:`gateway.messages.RecapBatch`)."""
        return f"{self._m}/recap"

    def dispatch(self, agent_id: str) -> str:
        return f"{self._m}/dispatch/{validate_id('agent id', agent_id)}"

    def error(self, agent_id: str) -> str:
        """The error key of a sender (``_unknown`` when the sender cannot be told)."""
        return f"{self._m}/error/{agent_id if _ID.match(agent_id) else '_unknown'}"

    @property
    def errors(self) -> str:
        return f"{self.prefix}/**/error/**"

    def telemetry(self, agent_id: str) -> str:
        return f"{self.prefix}/asset/{validate_id('agent id', agent_id)}/telemetry"

    def transition(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/transition"

    def transition_ack(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/transition_ack"

    def policy(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/policy"

    def policy_published(self, agent_id: str) -> str:
        """The version the trainer has just published on :meth:`policy` (for watchers)."""
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/policy_published"

    def action(self, agent_id: str) -> str:
        """The trainer's actor mean for the bidder's next state (strict mode)."""
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/action"

    def metrics(self, agent_id: str) -> str:
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/metrics"

    def response(self, agent_id: str) -> str:
        """The bidder's learned price response (for the live view)."""
        return f"{self.prefix}/agent/{validate_id('agent id', agent_id)}/response"

    def alive(self, role: str, agent_id: str) -> str:
        """Liveliness token of a running process."""
        return f"{self.prefix}/alive/{validate_id('role', role)}/{self.market_id}/" \
               f"{validate_id('agent id', agent_id)}"

    def alive_all(self, role: str) -> str:
        return f"{self.prefix}/alive/{validate_id('role', role)}/{self.market_id}/*"
