"""The view's projection of a RecapBatch: the gateway's fields, checked as the gateway
checks them, the rest skipped."""

from __future__ import annotations

import types
import typing

import msgspec
import pytest

from gateway import messages
from gateway.messages import (
    RECAP_MOST,
    Bid,
    BidInfo,
    Clearing,
    Dispatch,
    IntervalRecap,
    MarketState,
    MessageError,
    MeritOrder,
    RecapBatch,
    Telemetry,
    encode,
)
from viewer import recap
from viewer.recap import PROJECTIONS, decode_batch


def _canonical(t: object) -> object:
    """A type with its constraints stripped, unions as sets and each projection as the
    name of the message it reads: equal for the same field type in both."""
    args = typing.get_args(t)
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        return frozenset(map(_canonical, args))
    if typing.get_origin(t) is typing.Annotated:  # the wire's types: same constraints
        return ("Annotated", _canonical(args[0]), tuple(map(repr, t.__metadata__)))
    if args:
        return (typing.get_origin(t), tuple(map(_canonical, args)))
    if isinstance(t, type):
        return PROJECTIONS.get(t.__name__, t.__name__) if t.__module__ == recap.__name__ \
            else t.__name__
    return t


def _hint(cls: type, name: str, *, constraints: bool = True) -> object:
    return _canonical(typing.get_type_hints(cls, include_extras=constraints)[name])


# Where the view's type says what the gateway checks in its per-type rules instead
# (gateway.messages._check_ranges): the same values refused, earlier.
_STRICTER = {("StateView", "interval_hours"), ("BidView", "interval_id"),
             ("BatchView", "recaps"), ("BatchView", "clearings")}


@pytest.mark.parametrize("name", sorted(PROJECTIONS))
def test_each_field_is_the_gateways_own(name: str) -> None:
    mine, theirs = getattr(recap, name), getattr(messages, PROJECTIONS[name])
    for field in mine.__struct_fields__:
        assert field in theirs.__struct_fields__, f"{name}.{field} is not a {theirs.__name__} field"
        if field == "schema_version":  # the one version this build speaks, where theirs is int
            continue
        want = _hint(theirs, field)
        if field == "merit_order":  # kept as its bytes, decoded when drawn
            assert want == frozenset({"MeritOrder", "NoneType"})
            continue
        if (name, field) in _STRICTER:
            assert _hint(mine, field, constraints=False) == \
                _hint(theirs, field, constraints=False), field
        else:
            assert _hint(mine, field) == want, field
        # A field the gateway requires the view does not default (nor the reverse).
        i, j = mine.__struct_fields__.index(field), theirs.__struct_fields__.index(field)
        mine_default = mine.__struct_defaults__[i - len(mine.__struct_fields__)] \
            if i >= len(mine.__struct_fields__) - len(mine.__struct_defaults__) else None
        theirs_default = theirs.__struct_defaults__[j - len(theirs.__struct_fields__)] \
            if j >= len(theirs.__struct_fields__) - len(theirs.__struct_defaults__) else None
        assert mine_default == theirs_default, field


def _batch(t: int = 3, soe_mwh: float = 50.0) -> RecapBatch:
    st = MarketState(market_id="emulated", interval_id=t, interval_end="2018-06-02T02:00:00",
                     interval_hours=0.5, step_of_day=t, steps_per_day=48,
                     price_forecast_aud_per_mwh=(72.0, 80.0), demand_forecast_mw=(1300.0, 1250.0),
                     last_clearing_price_aud_per_mwh=70.0, price_cap_aud_per_mwh=14200.0,
                     price_floor_aud_per_mwh=-1000.0, epoch="e1")
    bid = Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=72.0, power_mw=-20.0,
              sequence=t * 1000, epoch="e1", info=BidInfo(k=0.5, policy_version=4,
                                                          violations_before_shield=("soe",)))
    d = Dispatch(market_id="emulated", epoch="e1", agent_id="battery", interval_id=t,
                 dispatched_power_mw=-20.0, clearing_price_aud_per_mwh=72.0, revenue_aud=-720.0,
                 accepted=True)
    tel = Telemetry(agent_id="battery", interval_id=t, soe_mwh=soe_mwh, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0, epoch="e1")
    c = Clearing(market_id="emulated", epoch="e1", interval_id=t, interval_end=st.interval_end,
                 clearing_price_aud_per_mwh=72.0, demand_mw=1300.0, dispatched_total_mw=1280.0,
                 unserved_mw=0.0, state_to_bid_ms=1.25)
    merit = MeritOrder(market_id="emulated", epoch="e1", interval_id=t,
                       interval_end=st.interval_end, offer_price_aud_per_mwh=(30.0,),
                       offer_mw=(1300.0,), offer_dispatched_mw=(1280.0,), demand_mw=1300.0,
                       clearing_price_aud_per_mwh=72.0)
    return RecapBatch(recaps=(IntervalRecap(state=st, bid=bid, dispatch=d, telemetry=tel),),
                      clearings=(c,), merit_order=merit)


def test_it_reads_what_the_gateway_sent() -> None:
    sent = _batch()
    got = decode_batch(encode(sent))
    r, s = got.recaps[0], sent.recaps[0]
    for mine, theirs in ((r.state, s.state), (r.bid, s.bid), (r.bid.info, s.bid.info),
                         (r.dispatch, s.dispatch), (r.telemetry, s.telemetry),
                         (got.clearings[0], sent.clearings[0])):
        for field in mine.__struct_fields__:
            if not isinstance(getattr(mine, field), msgspec.Struct):  # (compared above)
                assert getattr(mine, field) == getattr(theirs, field), field
    assert msgspec.json.decode(got.merit_order, type=MeritOrder) == sent.merit_order


def test_what_it_draws_is_checked_as_the_gateway_checks_it() -> None:
    good = encode(_batch())
    # Infinity (JSON's 1e999) in a drawn field, named by its path.
    with pytest.raises(MessageError, match=r"recaps\[0\]\.telemetry\.soe_mwh"):
        decode_batch(good.replace(b'"soe_mwh":50.0', b'"soe_mwh":1e999'))
    with pytest.raises(MessageError, match=r"price_forecast_aud_per_mwh\[1\]"):
        decode_batch(good.replace(b"80.0", b"-1e999"))
    with pytest.raises(MessageError, match=r"interval_id"):  # beyond what JSON clients hold
        decode_batch(good.replace(b'"interval_id":3', b'"interval_id":9007199254740993', 1))
    with pytest.raises(MessageError, match=r"agent_id"):
        decode_batch(good.replace(b'"agent_id":"battery"', b'"agent_id":"' + b"b" * 300 + b'"', 1))
    with pytest.raises(MessageError, match=r"interval_hours"):
        decode_batch(good.replace(b'"interval_hours":0.5', b'"interval_hours":0.0'))
    with pytest.raises(MessageError, match=r"schema_version"):
        decode_batch(good.replace(b'"schema_version":1}', b'"schema_version":2}', 1))
    with pytest.raises(MessageError, match=r"not a valid RecapBatch"):
        decode_batch(good[:-5])
    many = encode(RecapBatch(recaps=_batch().recaps * (RECAP_MOST + 1)))
    with pytest.raises(MessageError, match=r"recaps"):
        decode_batch(many)
    # The gateway refuses these too.
    for bad in (good.replace(b'"soe_mwh":50.0', b'"soe_mwh":1e999'), many):
        with pytest.raises(MessageError):
            messages.decode(bad, RecapBatch)


def test_what_it_does_not_draw_is_skipped_unbuilt() -> None:
    payload = encode(_batch())
    # A field the view does not read may hold anything the JSON allows.
    odd = payload.replace(b'"price_cap_aud_per_mwh":14200.0', b'"price_cap_aud_per_mwh":1e999')
    assert decode_batch(odd).recaps[0].state.interval_id == 3
    assert not hasattr(decode_batch(payload).recaps[0].state, "price_cap_aud_per_mwh")
