"""Typed messages between the processes, declared once.

In one process (``pricemaker simulate``) they are passed as objects; the services put
them on the Zenoh keys of :mod:`gateway.keys` as UTF-8 JSON objects whose field names
are these (any Zenoh client in any language can read them). :func:`encode` and
:func:`decode` are the only way on and off the wire; a payload that fails validation
raises :class:`MessageError` with the reason.

Sign convention, stated once for the whole project: ``power_mw`` > 0 generates
(discharges), < 0 consumes (charges).

Every market-side message carries the emulator's ``epoch`` (a new one each time an
emulator starts): with ``interval_id`` it orders the stream, so a bidder notices a
restarted market and a gap in what it received.
"""

from __future__ import annotations

import sys
from typing import Annotated, Literal, TypeVar

import msgspec

__all__ = [
    "ACK_MOST",
    "DEFAULT_MAX_PAYLOAD_BYTES",
    "MAX_INT",
    "MAX_PAYLOAD_BYTES",
    "MAX_TEXT_CHARS",
    "MAX_VERSION",
    "SCHEMA_VERSION",
    "RECAP_EVERY_S",
    "RECAP_MOST",
    "SEQUENCE_PER_INTERVAL",
    "ActionQuery",
    "BandBid",
    "Bid",
    "BidInfo",
    "Clearing",
    "Dispatch",
    "ErrorReport",
    "IntervalRecap",
    "MarketState",
    "MarketStatus",
    "MeritOrder",
    "MessageError",
    "PolicyAction",
    "PolicyPublished",
    "PolicyWeights",
    "RecapBatch",
    "ResponseCurve",
    "Telemetry",
    "TrainingMetrics",
    "Transition",
    "TransitionAck",
    "decode",
    "Finite",
    "Text",
    "WireInt",
    "encode",
    "too_large",
]

SCHEMA_VERSION = 1

MAX_INT = 2 ** 53
"""The largest integer magnitude on the wire: what every JSON client holds exactly."""
MAX_TEXT_CHARS = 256
"""The longest identifier or name a message may carry (ids, epochs, times, sources);
the free texts are plain ``str``, bounded by their senders (a reason, which its sender
shortens, the shield's violation kinds, a status, a digest)."""

# The wire's types: what :func:`decode` accepts of each field, declared with the field and
# checked by msgspec as it parses (in C: a Python walk over every field after decoding
# was most of a message's decode time, and a state carries a hundred numbers).
Finite = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
"""A float that is not infinite (JSON has no NaN; ``1e999`` parses as infinity)."""
WireInt = Annotated[int, msgspec.Meta(ge=-MAX_INT, le=MAX_INT)]
"""An integer every JSON client holds exactly."""
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT_CHARS)]
"""An identifier or a name."""

M = TypeVar("M", bound="_Message")


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type (the reason is the text)."""


class _Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    schema_version: int = SCHEMA_VERSION


class MarketState(_Message):
    """What the market publishes before gate closure of ``interval_id``."""

    market_id: Text
    interval_id: WireInt
    """0-based index of the interval within the run."""
    interval_end: Text
    """End of the interval, ISO 8601, NEM time (UTC+10, no DST)."""
    interval_hours: Finite
    """Length of the interval in hours (0.5 for a 30-minute trading interval)."""
    step_of_day: WireInt
    """Index of the interval within its day (0 = the interval ending 00:00 + length)."""
    steps_per_day: WireInt
    price_forecast_aud_per_mwh: tuple[Finite, ...]
    """Forecast clearing price from this interval over the horizon (index 0 = this one)."""
    demand_forecast_mw: tuple[Finite, ...]
    """Forecast demand over the same horizon."""
    last_clearing_price_aud_per_mwh: Finite | None
    """Clearing price of the previous interval (None before the first)."""
    price_cap_aud_per_mwh: Finite
    price_floor_aud_per_mwh: Finite
    epoch: Text = ""
    """The publishing emulator's run (empty in one process)."""
    gate_closure_unix_s: Finite | None = None
    """Wall-clock deadline for bids (Unix seconds; None in lockstep, where the gate
    closes when every live bidder has bid, or at the gate-closure timeout)."""
    forecast_source: Text = ""
    """Where the price forecast comes from: ``no_battery_price`` (the emulator: perfect
    foresight of the price without the battery, as in the paper), or a forecaster known at
    bid time, from the intervals before only (the emulator or the feed adapter):
    ``persistence``, ``seasonal_day``, ``seasonal_week``, ``learned``, or a mix while it
    warms up (``seasonal_day+persistence``, ``... (learned: warming up)``)."""


class BidInfo(_Message):
    """What the bidder knows of how it made a bid: diagnostics for the run's records.

    The market does not use it to clear; it is carried so that the distributed run
    writes the same ``intervals.csv`` as the in-process one."""

    supervisor_bid_power_mw: Finite | None = None
    """The supervisor's bid MW (None: the supervisor produced none)."""
    shield_fired: bool = False
    violations_before_shield: tuple[str, ...] = ()
    """Kinds of violation of the proposed bid (see :mod:`bidder.shield`)."""
    controller_failed: bool = False
    """The controller could not produce a bid this interval (e.g. the MPC failed)."""
    actor_bid_power_mw: Finite | None = None
    """A learned controller: the actor's own MW (its mean plus exploration), before the
    blend with the supervisor (None for other controllers)."""
    k: Finite | None = None
    """A learned controller: the risk factor of the blend a = k (a_A + a_E) + (1 - k) a_S."""
    policy_version: WireInt | None = None
    """A learned controller: the version of the weights that acted."""
    shadow_power_mw: Finite | None = None
    """A second bid the market is asked to clear *in shadow*, without applying it (its
    result comes back in :class:`Dispatch`): the counterfactual a learner's trust rule
    compares with. None: no such request."""
    shadow_price_aud_per_mwh: Finite | None = None
    shadow_bands: BandBid | None = None
    """The shadow request is this curve or band bid (its price and MW above are its
    intended point, as :attr:`Bid.bands`): a value learner's or its supervisor's curve."""
    shadow_soe_mwh: Finite | None = None
    """The state of energy the shadow request is made from (None: the plant's): the
    market checks it against the battery's limits from there (a learner's shadow
    trajectory)."""
    predicted_price_aud_per_mwh: Finite | None = None
    """A model-based controller: the clearing price its model predicts for the bid."""
    trust_score_aud: Finite | None = None
    """The residual learner: its advantage over its supervisor, summed over the trust
    window (AUD; it acts while this is positive)."""
    controller: Text = ""
    """The controller's name (``mpc_dp_learned``, ...): a feed's record says who bid."""


class BandBid(_Message):
    """A battery's energy bid as the NEM takes it (:mod:`foundation.bands` has the rules):
    for each side, generation and load, ten band prices fixed for the trading day and an
    availability per band for this interval, with a maximum availability. A later bid of
    the same trading day is a rebid: it may change availabilities, never prices, and must
    say why.

    A generation band of price p sells its MW when the price is at or above p; a load
    band buys its MW when the price is at or below p (under the market's ``demand_bid``
    rule; under ``add_to_demand``, the paper's, load is added to the demand whatever its
    price)."""

    trading_day: Text
    """The NEM trading day the bid is for (ISO date; it runs 04:00 to 04:00)."""
    generation_price_aud_per_mwh: tuple[Finite, ...]
    generation_mw: tuple[Finite, ...]
    """Availability of each generation band this interval (MW, >= 0)."""
    max_generation_mw: Finite
    """The most the battery will generate this interval, whatever the bands add up to."""
    load_price_aud_per_mwh: tuple[Finite, ...]
    load_mw: tuple[Finite, ...]
    """Availability of each load band this interval (MW, >= 0)."""
    max_load_mw: Finite
    rebid_reason: str = ""
    """Why availabilities changed from the bid before, as the NEM requires of a rebid."""
    kind: Literal["nem", "curve"] = "nem"
    """``nem``: the NEM's bid (ten bands per side, prices fixed for the trading day, rebids
    with a reason). ``curve``: an offer curve of up to ``foundation.bands.MAX_CURVE_STEPS``
    steps per side at any increasing prices, its prices free every interval: no NEM rule
    (the research upper bound of what a curve is worth; the other rules hold)."""


class Bid(_Message):
    """One battery's offer for one interval: a price and a signed quantity.

    ``abstain`` is an explicit "no offer this interval": it counts as no bid and lets a
    lockstep gate close without waiting for its timeout."""

    agent_id: Text
    interval_id: WireInt
    price_aud_per_mwh: Finite
    power_mw: Finite
    """+ offer to generate (discharge), - bid to consume (charge)."""
    sequence: WireInt = 0
    """Strictly increasing per agent within an epoch; a repeated number is rejected."""
    epoch: Text = ""
    """The epoch of the MarketState this bid answers."""
    abstain: bool = False
    info: BidInfo | None = None
    participant: Text = ""
    """The bidder's battery and scenario (:attr:`foundation.config.ScenarioConfig.participant`,
    e.g. ``1029MWh/300MW/300MW/3f2a9c1e``): the market refuses a bid whose battery or
    scenario differs from its own (``participant_mismatch``). Empty: not stated (a
    scripted client), not checked."""
    instance: Text = ""
    """The bidding process (random at its start): two processes bidding for one agent's
    interval are reported."""
    bands: BandBid | None = None
    """A NEM band bid: the market clears these bands, and ``price_aud_per_mwh`` /
    ``power_mw`` are the controller's intended point (recorded, not cleared). None: the
    single pair is the bid, the one-band case."""


class Clearing(_Message):
    """The market's result for one interval."""

    market_id: Text
    epoch: Text
    interval_id: WireInt
    interval_end: Text
    clearing_price_aud_per_mwh: Finite
    demand_mw: Finite
    dispatched_total_mw: Finite
    """Sum of all generation dispatched (the other players and the battery)."""
    unserved_mw: Finite
    state_to_bid_ms: Finite | None = None
    """From publishing the state to receiving the bid that was cleared, on the market's
    clock (None: no valid bid, or a source that cannot tell)."""


class MeritOrder(_Message):
    """The interval's offer stack as cleared (best effort: for the live view).

    Offers in the stack's order (the other players'); the battery's offer apart. A
    source without the other players' offers (a real market feed) publishes none."""

    market_id: Text
    epoch: Text
    interval_id: WireInt
    interval_end: Text
    offer_price_aud_per_mwh: tuple[Finite, ...]
    offer_mw: tuple[Finite, ...]
    offer_dispatched_mw: tuple[Finite, ...]
    demand_mw: Finite
    clearing_price_aud_per_mwh: Finite
    battery_price_aud_per_mwh: Finite | None = None
    """The battery's offer or bid price (None: it did not bid)."""
    battery_power_mw: Finite = 0.0
    """+ offer to generate, - bid to consume (0: no bid)."""
    battery_dispatched_mw: Finite = 0.0


class Dispatch(_Message):
    """One agent's result for one interval."""

    market_id: Text
    epoch: Text
    agent_id: Text
    interval_id: WireInt
    dispatched_power_mw: Finite
    """+ generated, - consumed."""
    clearing_price_aud_per_mwh: Finite
    revenue_aud: Finite
    """clearing price x dispatched MW x interval hours."""
    accepted: bool
    """A bid of this agent was cleared this interval."""
    reason: str = ""
    """Why not, when ``accepted`` is false ("no bid", or the rejection)."""
    shadow_dispatched_mw: Finite | None = None
    """The bid's shadow request (``BidInfo.shadow_*``), cleared alone on the same
    interval without being applied: its MW (None: no request)..."""
    shadow_revenue_aud: Finite | None = None
    """... and its revenue (AUD)."""


class Telemetry(_Message):
    """The plant's state after an interval: the bidder's only source of state of energy."""

    agent_id: Text
    interval_id: WireInt
    """The last interval applied (-1 before the first)."""
    soe_mwh: Finite
    soe_min_mwh: Finite
    soe_max_mwh: Finite
    max_discharge_mw: Finite
    max_charge_mw: Finite
    epoch: Text = ""


class MarketStatus(_Message):
    """The emulator's run status (``running`` while it clears, then ``finished``)."""

    market_id: Text
    epoch: Text
    status: Literal["waiting", "running", "finished", "failed"]
    next_interval_id: WireInt
    intervals: WireInt
    """Intervals in the run (open-ended: those settled so far)."""
    open_ended: bool = False
    """A feed: the run has no known end, ``intervals`` does not bound its ids."""


class Transition(_Message):
    """One interval as the learner sees it (published by the bidder once the interval's
    outcome and the next state are known). Actions are normalised [power, price]."""

    agent_id: Text
    epoch: Text
    """The market epoch the interval belongs to."""
    interval_id: WireInt
    observation: tuple[Finite, ...]
    """The paper's state at the interval (raw: $/MWh, $/MWh, MWh, step, MW)."""
    supervisor_action: tuple[Finite, ...]
    actor_action: tuple[Finite, ...]
    """The actor's own action: its mean plus the exploration."""
    applied_action: tuple[Finite, ...]
    """What went to the market after the shield ([0, 0] for no bid)."""
    k: Finite
    shield_fired: bool
    violations_before_shield: tuple[str, ...]
    penalty_aud: Finite
    revenue_aud: Finite
    """Realised: clearing price x dispatched MW x interval hours."""
    reward: Finite
    """(revenue - penalty) x reward scale: what the learner is given."""
    next_observation: tuple[Finite, ...]
    policy_version: WireInt
    """The version of the weights that acted (staleness is visible in async mode)."""
    terminal: bool = False
    participant: Text = ""
    """The bidder's battery and scenario fingerprint (:attr:`ScenarioConfig.participant`):
    a trainer learns only from the bidder of its own scenario."""


class TransitionAck(_Message):
    """The trainer holds these transitions of one agent and epoch durably (learned from
    them and checkpointed, or already had them): the bidder may forget them. One message
    for a checkpoint's worth (up to :data:`ACK_MOST`), not one per transition: a burst
    of hundreds of messages a second on both ends of the loop."""

    agent_id: Text
    epoch: Text
    interval_ids: tuple[WireInt, ...]
    policy_version: WireInt
    """The trainer's version when it sent this."""


ACK_MOST = 4096
"""A TransitionAck names at most this many intervals."""


class PolicyWeights(_Message):
    """A policy: safetensors bytes (base64 in the JSON) and their SHA-256."""

    agent_id: Text
    version: WireInt
    """Transitions learned from; the bidder only ever moves to a newer version."""
    epoch: Text
    """The market epoch the learner last learned from ("" before any)."""
    safetensors: bytes
    sha256: str
    """SHA-256 of the agent id, version, epoch, ``sharing_agents`` and the safetensors
    bytes (:func:`trainer.weights.weights_digest`): a replayed payload with another
    version fails it."""
    sharing_agents: WireInt = 1
    """How many agents' transitions this policy learns from (its version moves by at most
    this per transition of any one of them)."""


class PolicyPublished(_Message):
    """The trainer has just published ``version`` of an agent's policy (its weights, on
    ``policy``): for watchers that want the version, not the weights (best effort). The
    weights travel with congestion control "block" because a strict bidder waits for
    them, so any subscriber of theirs that stops reading holds their publisher once its
    socket buffers are full; this notice is small and may be dropped."""

    agent_id: Text
    version: WireInt
    epoch: Text
    """The market epoch the learner last learned from ("" before any)."""


class PolicyAction(_Message):
    """The actor's mean for the bidder's next state, computed by the trainer with the
    weights of ``version`` the moment they are final (strict mode's fast path).

    In strict mode the bidder's next act waits for the weights that include the
    transition it just sent, and acts on the actor's mean for the state in that
    transition (its ``next_observation``). The trainer holds both, so it sends that
    mean: a few numbers where the weights are tens of kilobytes to encode, send, check
    and load before the bidder's own forward pass. The same function of the same
    weights, so the same numbers bit for bit; the weights still follow, and a bidder
    that gets no usable action waits for them as before."""

    agent_id: Text
    epoch: Text
    """The market epoch of the transition it answers."""
    interval_id: WireInt
    """The interval the action is for (the transition's interval + 1)."""
    version: WireInt
    """The policy version that computed it (transitions learned from)."""
    observation: tuple[Finite, ...]
    """The raw observation it was computed for: the bidder uses the action only if it is
    exactly the one it acts on."""
    actor_mean: tuple[Finite, ...]
    """a_A: the actor's mean (normalised [power, price]), float32 values."""


class ActionQuery(_Message):
    """A strict bidder's question to its trainer (a query on ``pm/agent/<a>/action``):
    the actor's mean for this observation, with the weights of now. Asked for an act no
    transition precedes (an epoch's first), where no PolicyAction can come by itself; the
    answer is a :class:`PolicyAction`, checked as any other. Without one the bidder runs
    the actor on the weights it holds."""

    agent_id: Text
    epoch: Text
    interval_id: WireInt
    """The interval the bidder is about to bid for."""
    observation: tuple[Finite, ...]
    """The raw observation it acts on."""


class TrainingMetrics(_Message):
    """The trainer after one update (best effort: for the live view)."""

    agent_id: Text
    version: WireInt
    supervised_loss: Finite | None
    critic_loss: Finite | None
    delta: Finite | None
    value: Finite | None
    updates_per_s: Finite
    k: Finite = 0.0
    """The risk factor of the interval just learned from."""
    reward: Finite = 0.0
    actor_loss: Finite = 0.0
    """The policy-gradient surrogate -delta ln pi(x | s), whose gradient is the actor step."""
    interval_id: WireInt | None = None
    """The interval of the transition just learned from."""
    advantage: Finite | None = None
    """The residual learner: the advantage of the transition just learned from (AUD x
    reward scale)."""


class ResponseCurve(_Message):
    """A bidder's learned merit order (its model of the other players' price response):
    a step function of the MW the others serve. Best effort, for the live view."""

    agent_id: Text
    epoch: Text
    interval_id: WireInt
    """The interval after which it was taken."""
    served_mw: tuple[Finite, ...]
    """Where each step starts (MW served by the others, ascending)."""
    price_aud_per_mwh: tuple[Finite, ...]
    """The step's price."""
    served_max_mw: Finite
    """The largest MW observed (the last step ends there)."""
    points: WireInt
    """Observations the curve is fitted to."""


class IntervalRecap(_Message):
    """One cleared interval, for watchers (the live view): the state its gate opened with,
    the bid that counted (None: none did), its Dispatch and the plant's Telemetry after it
    (what the next gate reports). The market sends it once the interval is recorded, on a
    key no bidder reads, best effort: a watcher of it adds nothing to the loop's own keys
    (each subscriber of those is one more copy of every message on the loop's critical
    path)."""

    state: MarketState
    bid: Bid | None
    dispatch: Dispatch
    telemetry: Telemetry


class RecapBatch(_Message):
    """The intervals a market cleared since its last batch, for watchers (the live view):
    each one's IntervalRecap and Clearing, and the last one's MeritOrder (a watcher draws
    the latest stack; a real feed has none).

    One message, and one wake-up of each watcher, per batch (at most every
    ``RECAP_EVERY_S`` of wall time; at once when intervals are further apart, as in real
    time; and at the end of a run), where one interval's three messages travelled each
    on its own: at hundreds of intervals a second they were most of what a watcher cost
    the loop."""

    recaps: tuple[IntervalRecap, ...]
    clearings: tuple[Clearing, ...] = ()
    """The recapped intervals' Clearing (a feed's interval with no report has none)."""
    merit_order: MeritOrder | None = None


RECAP_EVERY_S = 0.05
"""How long a market gathers recaps before sending a batch (seconds of wall time)."""
RECAP_MOST = 64
"""A batch holds at most this many intervals."""


class ErrorReport(_Message):
    """An input that was rejected, with its reason (published on an error key)."""

    source_key: Text
    """The key the rejected input arrived on."""
    kind: Text
    """A short, stable name for the reason (e.g. ``decode``, ``repeated_sequence``)."""
    reason: str
    interval_id: WireInt | None = None
    epoch: Text = ""


_ENCODER = msgspec.json.Encoder()
_DECODERS: dict[type, msgspec.json.Decoder] = {}


def encode(message: _Message) -> bytes:
    """UTF-8 JSON of ``message`` (floats round-trip exactly)."""
    return _ENCODER.encode(message)


MAX_PAYLOAD_BYTES: dict[type, int] = {
    Bid: 16 * 1024,  # a bid with its diagnostics is under 1 KiB
    Transition: 64 * 1024,
    ActionQuery: 16 * 1024,
    MeritOrder: 4 * 1024 * 1024,  # a history market's fleet has thousands of steps
    PolicyWeights: 64 * 1024 * 1024,
    IntervalRecap: 512 * 1024,  # a market state with its forecasts, and the rest
    RecapBatch: 64 * 1024 * 1024,  # RECAP_MOST recaps and a merit order
}
"""The largest payload of each type a receiver decodes (larger ones are shed unread:
:func:`too_large`); a type not named here: :data:`DEFAULT_MAX_PAYLOAD_BYTES`."""
DEFAULT_MAX_PAYLOAD_BYTES = 256 * 1024
MAX_VERSION = 10 ** 8
"""The largest policy version: transitions learned from (a century of 30-second
intervals); a larger one cannot come from a trainer."""
SEQUENCE_PER_INTERVAL = 1000
"""A bid's sequence number is ``interval_id x this + revision`` (revision 0-999): it
increases within an epoch, a restarted bidder recomputes it, and the market refuses a
number its interval cannot have (``sequence_out_of_range``), so that no single message
can make every later real bid look stale."""

def too_large(payload_bytes: int, type_: type) -> str | None:
    """Why a payload of this size is not decoded as ``type_`` (None: it may be)."""
    limit = MAX_PAYLOAD_BYTES.get(type_, DEFAULT_MAX_PAYLOAD_BYTES)
    if payload_bytes > limit:
        return f"{payload_bytes} bytes, more than the {limit} a {type_.__name__} may have"
    return None


def _check_version(version: int) -> None:
    """A policy version a trainer could have reached (weights, actions, notices)."""
    if not 0 <= version <= MAX_VERSION:
        raise MessageError(f"version {version} outside [0, {MAX_VERSION}]")


def _check_ranges(msg: _Message) -> None:
    """What each type's fields may be beyond finite: one place per message type."""
    if isinstance(msg, RecapBatch):
        if len(msg.recaps) > RECAP_MOST or len(msg.clearings) > RECAP_MOST:
            raise MessageError(f"{len(msg.recaps)} recaps and {len(msg.clearings)} "
                               f"clearings, more than the {RECAP_MOST} a batch may hold")
        _check_parts((*msg.recaps, *msg.clearings, msg.merit_order))
    elif isinstance(msg, IntervalRecap):
        _check_parts((msg.state, msg.bid, msg.dispatch, msg.telemetry))
    elif isinstance(msg, Bid):
        if msg.interval_id < 0:
            raise MessageError(f"interval_id {msg.interval_id} is negative")
        if msg.sequence < 0:
            raise MessageError(f"sequence {msg.sequence} is negative")
    elif isinstance(msg, PolicyWeights):
        _check_version(msg.version)
        if msg.sharing_agents < 1:
            raise MessageError(f"sharing_agents {msg.sharing_agents} is below 1")
    elif isinstance(msg, PolicyPublished):
        _check_version(msg.version)
    elif isinstance(msg, PolicyAction):
        _check_version(msg.version)
        if msg.interval_id < 0:
            raise MessageError(f"interval_id {msg.interval_id} is negative")
        if len(msg.actor_mean) != 2 or len(msg.observation) > 64:
            raise MessageError(f"actor_mean has {len(msg.actor_mean)} values (2: power, "
                               f"price), observation {len(msg.observation)}")
    elif isinstance(msg, TransitionAck):
        if not 1 <= len(msg.interval_ids) <= ACK_MOST:
            raise MessageError(f"{len(msg.interval_ids)} interval ids (1 to {ACK_MOST})")
    elif isinstance(msg, ActionQuery):
        if msg.interval_id < 0:
            raise MessageError(f"interval_id {msg.interval_id} is negative")
        if len(msg.observation) > 64:
            raise MessageError(f"observation has {len(msg.observation)} values (at most 64)")
    elif isinstance(msg, Telemetry):
        if msg.max_discharge_mw < 0 or msg.max_charge_mw < 0 or msg.soe_min_mwh > msg.soe_max_mwh:
            raise MessageError("telemetry limits are inconsistent (negative power limits, "
                               "or minimum above maximum state of energy)")
    elif isinstance(msg, MarketState):
        if msg.interval_hours <= 0 or msg.steps_per_day <= 0 or \
                msg.price_floor_aud_per_mwh > msg.price_cap_aud_per_mwh:
            raise MessageError("market state is inconsistent (interval length or steps per "
                               "day not positive, or floor above cap)")


def _check_parts(parts: tuple[_Message | None, ...]) -> None:
    """The messages another carries, each by its own rules (None: an absent one)."""
    for part in parts:
        if part is None:
            continue
        if part.schema_version != SCHEMA_VERSION:
            raise MessageError(f"{type(part).__name__} schema_version "
                               f"{part.schema_version}, this build speaks {SCHEMA_VERSION}")
        _check_ranges(part)


def decode(payload: bytes | bytearray | memoryview, type_: type[M]) -> M:
    """Decode and validate a payload as ``type_``; :class:`MessageError` says why not.

    The schema's types say more than JSON's (:data:`Finite`, :data:`WireInt`,
    :data:`Text`: every number finite and within range, every id bounded), and each
    type's own rules hold (:func:`_check_ranges`): a peer cannot hand a service an
    infinity (JSON's ``1e999``), a number no sender could have produced or a megabyte
    of id. The reason names the field (msgspec's ``at `$.field```)."""
    dec = _DECODERS.get(type_)
    if dec is None:
        dec = _DECODERS[type_] = msgspec.json.Decoder(type_)
    try:
        msg = dec.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"not a valid {type_.__name__}: {exc}") from exc
    if msg.schema_version != SCHEMA_VERSION:
        raise MessageError(f"{type_.__name__} schema_version {msg.schema_version}, "
                           f"this build speaks {SCHEMA_VERSION}")
    _check_ranges(msg)
    return msg
