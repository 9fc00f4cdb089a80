"""The wire contract: JSON objects with the schema's field names, strict decoding."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.messages import (
    SCHEMA_VERSION,
    ActionQuery,
    Bid,
    BidInfo,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketState,
    MarketStatus,
    MessageError,
    IntervalRecap,
    PolicyAction,
    PolicyPublished,
    RecapBatch,
    Telemetry,
    TransitionAck,
    decode,
    encode,
)

STATE = MarketState(
    market_id="emulated", interval_id=3, interval_end="2018-06-02T02:00:00", interval_hours=0.5,
    step_of_day=3, steps_per_day=48, price_forecast_aud_per_mwh=(72.0, 74.5, -30.25),
    demand_forecast_mw=(1301.5, 1290.0, 1288.0), last_clearing_price_aud_per_mwh=None,
    price_cap_aud_per_mwh=14200.0, price_floor_aud_per_mwh=-1000.0, epoch="e1",
    gate_closure_unix_s=None)

EXAMPLES = [
    STATE,
    Bid(agent_id="battery", interval_id=3, price_aud_per_mwh=72.0, power_mw=-150.0,
        sequence=3000, epoch="e1", info=BidInfo(supervisor_bid_power_mw=-150.0)),
    Bid(agent_id="battery", interval_id=4, price_aud_per_mwh=0.0, power_mw=0.0, abstain=True),
    Clearing(market_id="emulated", epoch="e1", interval_id=3, interval_end="2018-06-02T02:00:00",
             clearing_price_aud_per_mwh=74.0, demand_mw=1301.5, dispatched_total_mw=1301.5,
             unserved_mw=0.0),
    Dispatch(market_id="emulated", epoch="e1", agent_id="battery", interval_id=3,
             dispatched_power_mw=-150.0, clearing_price_aud_per_mwh=74.0, revenue_aud=-5550.0,
             accepted=True),
    Telemetry(agent_id="battery", interval_id=2, soe_mwh=75.0, soe_min_mwh=0.0, soe_max_mwh=1029.0,
              max_discharge_mw=300.0, max_charge_mw=300.0, epoch="e1"),
    MarketStatus(market_id="emulated", epoch="e1", status="running", next_interval_id=4,
                 intervals=5809),
    ErrorReport(source_key="pm/market/emulated/bid/battery", kind="decode", reason="bad"),
    PolicyAction(agent_id="battery", epoch="e1", interval_id=4, version=4,
                 observation=(72.0, 61.0, 300.0, 14.0, 1250.0), actor_mean=(0.125, -0.5)),
    ActionQuery(agent_id="battery", epoch="e1", interval_id=0,
                observation=(72.0, 61.0, 300.0, 0.0, 1250.0)),
    TransitionAck(agent_id="battery", epoch="e1", interval_ids=(3, 4, 5), policy_version=6),
    PolicyPublished(agent_id="battery", version=40, epoch="e1"),
]


@pytest.mark.parametrize("message", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_and_field_names(message) -> None:
    payload = encode(message)
    obj = json.loads(payload.decode("utf-8"))  # plain JSON any client can read
    assert set(obj) == set(message.__struct_fields__)
    assert obj["schema_version"] == SCHEMA_VERSION
    assert decode(payload, type(message)) == message


def test_unknown_field_is_rejected_with_its_name() -> None:
    obj = json.loads(encode(EXAMPLES[1]))
    obj["power_kw"] = 1.0
    with pytest.raises(MessageError, match="power_kw"):
        decode(json.dumps(obj).encode(), Bid)


@pytest.mark.parametrize("payload, match", [
    (b"\xff\xfe not json", "malformed|invalid"),
    (b'{"agent_id": "battery"}', "missing required field"),
    (b'{"agent_id": "battery", "interval_id": "3", "price_aud_per_mwh": 1, "power_mw": 1}',
     "Expected `int`"),
    (b"[1, 2, 3]", "Expected `object`"),
])
def test_invalid_payloads_say_why(payload, match) -> None:
    with pytest.raises(MessageError, match=match):
        decode(payload, Bid)


def test_other_schema_version_is_rejected() -> None:
    obj = json.loads(encode(EXAMPLES[1]))
    obj["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(MessageError, match="schema_version"):
        decode(json.dumps(obj).encode(), Bid)


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=300),
       st.floats(allow_nan=False, allow_infinity=False))
def test_floats_cross_the_wire_exactly(prices, soe) -> None:
    # The distributed run equals the in-process one bit for bit only if they do.
    state = decode(encode(_with(STATE, price_forecast_aud_per_mwh=tuple(prices))), MarketState)
    assert state.price_forecast_aud_per_mwh == tuple(prices)
    tel = decode(encode(_with(EXAMPLES[5], soe_mwh=soe)), Telemetry)
    assert tel.soe_mwh == soe and math.copysign(1.0, tel.soe_mwh) == math.copysign(1.0, soe)


def _with(msg, **changes):
    import msgspec

    return msgspec.structs.replace(msg, **changes)


BID = b'{"agent_id": "battery", "interval_id": 3, "price_aud_per_mwh": %s, "power_mw": %s, ' \
      b'"sequence": %s, "epoch": "e1"}'


@pytest.mark.parametrize("price, power, sequence, match", [
    (b"1e999", b"10", b"3000", "price_aud_per_mwh"),  # JSON's infinity
    (b"72", b"-1e999", b"3000", "power_mw"),
    (b"72", b"10", b"-1", "sequence -1 is negative"),
    (b"72", b"10", b"1" + b"0" * 30, r"Expected `int` <= 9007199254740992 - at `\$.sequence`"),
    (b"72", b"10", b"9007199254740993", r"Expected `int` <= 9007199254740992 - at `\$.sequence`"),
])
def test_numbers_no_sender_can_mean_are_refused_with_the_field(price, power, sequence,
                                                               match) -> None:
    with pytest.raises(MessageError, match=match):
        decode(BID % (price, power, sequence), Bid)
    assert decode(BID % (b"72", b"10", b"3000"), Bid).sequence == 3000  # the control


def test_a_huge_id_or_a_non_finite_forecast_is_refused() -> None:
    bid = json.loads(encode(EXAMPLES[1]))
    bid["agent_id"] = "x" * 10_000
    with pytest.raises(MessageError, match=r"Expected `str` of length <= 256 - at `\$.agent_id`"):
        decode(json.dumps(bid).encode(), Bid)
    state = encode(STATE).replace(b"-30.25", b"1e999")
    with pytest.raises(MessageError, match="price_forecast_aud_per_mwh"):
        decode(state, MarketState)


def test_payload_size_limits_are_per_type() -> None:
    from gateway.messages import PolicyWeights, too_large

    assert too_large(1_000, Bid) is None
    assert "more than the 16384 a Bid may have" in too_large(10_000_000, Bid)
    assert too_large(10_000_000, PolicyWeights) is None


@pytest.mark.parametrize("fields, match", [
    ({"actor_mean": (0.1, 0.2, 0.3)}, "actor_mean has 3 values"),
    ({"actor_mean": (0.1, float("nan"))}, r"got `null` - at `\$.actor_mean\[1\]`"),
    ({"version": -1}, "version -1 outside"),
    ({"interval_id": -2}, "interval_id -2 is negative"),
])
def test_a_policy_action_no_trainer_could_send_is_refused(fields, match) -> None:
    import msgspec

    good = next(m for m in EXAMPLES if isinstance(m, PolicyAction))
    with pytest.raises(MessageError, match=match):
        decode(encode(msgspec.structs.replace(good, **fields)), PolicyAction)


@pytest.mark.parametrize("message, match", [
    (TransitionAck(agent_id="b", epoch="e", interval_ids=(), policy_version=1),
     "0 interval ids"),
    (TransitionAck(agent_id="b", epoch="e", interval_ids=(1,) * 4097, policy_version=1),
     "4097 interval ids"),
    (ActionQuery(agent_id="b", epoch="e", interval_id=-1, observation=(1.0,)),
     "interval_id -1 is negative"),
    (ActionQuery(agent_id="b", epoch="e", interval_id=0, observation=(1.0,) * 65),
     "observation has 65 values"),
    (PolicyPublished(agent_id="b", version=-1, epoch="e"), "version -1 outside"),
])
def test_an_ack_or_action_query_no_peer_could_send_is_refused(message, match) -> None:
    with pytest.raises(MessageError, match=match):
        decode(encode(message), type(message))


def test_a_recap_batch_is_checked_inside() -> None:
    """The messages a batch carries are held to their own rules: a non-finite number
    deep in one recap's state, or more recaps than a batch may hold, is refused."""
    import msgspec

    from gateway.messages import RECAP_MOST

    d = next(m for m in EXAMPLES if isinstance(m, Dispatch))
    t = next(m for m in EXAMPLES if isinstance(m, Telemetry))
    recap = IntervalRecap(state=STATE, bid=None, dispatch=d, telemetry=t)
    good = RecapBatch(recaps=(recap, recap))
    assert decode(encode(good), RecapBatch) == good
    inf = encode(good).replace(b"-30.25", b"1e999", 1)
    with pytest.raises(MessageError, match=r"recaps\[0\]\.state\.price_forecast_aud_per_mwh"):
        decode(inf, RecapBatch)
    with pytest.raises(MessageError, match=f"more than the {RECAP_MOST}"):
        decode(encode(msgspec.structs.replace(good, recaps=(recap,) * (RECAP_MOST + 1))),
               RecapBatch)
