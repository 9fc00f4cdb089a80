"""The market's recaps for watchers go out in batches: when a twentieth of a second has
passed since the last batch, when one is full, and at the end; nothing is lost."""

from __future__ import annotations

from gateway.messages import (
    Clearing,
    Dispatch,
    IntervalRecap,
    MarketState,
    MeritOrder,
    RecapBatch,
    Telemetry,
    decode,
    encode,
)
from market_emulator.recap import RecapBatcher


class Wire:
    """What a publisher was given (the batcher's one output)."""

    def __init__(self) -> None:
        self.batches: list[RecapBatch] = []
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)
        self.batches.append(decode(payload, RecapBatch))


def recap(t: int) -> IntervalRecap:
    st = MarketState(market_id="emulated", interval_id=t, interval_end="2018-06-02T02:00:00",
                     interval_hours=0.5, step_of_day=t % 48, steps_per_day=48,
                     price_forecast_aud_per_mwh=(72.0,), demand_forecast_mw=(1300.0,),
                     last_clearing_price_aud_per_mwh=None, price_cap_aud_per_mwh=14200.0,
                     price_floor_aud_per_mwh=-1000.0, epoch="e1")
    d = Dispatch(market_id="emulated", epoch="e1", agent_id="battery", interval_id=t,
                 dispatched_power_mw=0.0, clearing_price_aud_per_mwh=72.0, revenue_aud=0.0,
                 accepted=True)
    tel = Telemetry(agent_id="battery", interval_id=t, soe_mwh=75.0, soe_min_mwh=0.0,
                    soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0, epoch="e1")
    return IntervalRecap(state=st, bid=None, dispatch=d, telemetry=tel)


def clearing(t: int) -> Clearing:
    return Clearing(market_id="emulated", epoch="e1", interval_id=t,
                    interval_end="2018-06-02T02:00:00", clearing_price_aud_per_mwh=72.0,
                    demand_mw=1300.0, dispatched_total_mw=1300.0, unserved_mw=0.0)


def merit(t: int) -> MeritOrder:
    return MeritOrder(market_id="emulated", epoch="e1", interval_id=t,
                      interval_end="2018-06-02T02:00:00", offer_price_aud_per_mwh=(30.0,),
                      offer_mw=(2000.0,), offer_dispatched_mw=(1300.0,), demand_mw=1300.0,
                      clearing_price_aud_per_mwh=30.0)


def test_batches_by_time_by_size_and_at_the_end() -> None:
    clock = [100.0]
    wire = Wire()
    b = RecapBatcher(wire, lambda: clock[0], every_s=0.05, most=4)
    b.add(recap(0), clearing(0), merit(0))  # the first at once
    assert [len(x.recaps) for x in wire.batches] == [1]
    for t in (1, 2):  # within 50 ms: held
        clock[0] += 0.01
        b.add(recap(t), clearing(t), merit(t))
    assert len(wire.batches) == 1
    clock[0] += 0.04  # 50 ms since the last batch: out, with what was held
    b.add(recap(3), clearing(3), merit(3))
    assert [r.state.interval_id for r in wire.batches[1].recaps] == [1, 2, 3]
    assert [c.interval_id for c in wire.batches[1].clearings] == [1, 2, 3]
    assert wire.batches[1].merit_order == merit(3)  # the latest stack only
    for t in range(4, 8):  # full at four, however little time passed
        b.add(recap(t), clearing(t))
    assert [len(x.recaps) for x in wire.batches] == [1, 3, 4]
    assert wire.batches[2].merit_order is None  # none came with those
    b.add(recap(8))
    b.add(None, clearing(9))  # a feed's observed-only interval: a clearing alone
    b.flush()  # the end of a run
    b.flush()  # (nothing more to send)
    assert [len(x.recaps) for x in wire.batches] == [1, 3, 4, 1]
    assert [c.interval_id for c in wire.batches[3].clearings] == [9]
    sent = [r.state.interval_id for x in wire.batches for r in x.recaps]
    assert sent == list(range(9)) and b.sent == 4


def test_a_slow_clock_sends_every_interval_at_once() -> None:
    """Real time (intervals minutes apart): each recap is its own batch, no delay."""
    clock = [0.0]
    wire = Wire()
    b = RecapBatcher(wire, lambda: clock[0])
    for t in range(3):
        b.add(recap(t), clearing(t))
        assert len(wire.batches) == t + 1
        clock[0] += 300.0


def test_a_batch_spliced_from_pieces_is_the_batch_encoded_whole() -> None:
    """Each recap is encoded as it is added; the batch that goes out is byte for byte the
    one encoding the messages together would give."""
    clock = [0.0]
    wire = Wire()
    b = RecapBatcher(wire, lambda: clock[0], every_s=1.0)
    b.add(recap(0), clearing(0))
    for t in (1, 2, 3):
        b.add(recap(t), clearing(t), merit(t))
    b.add(None, clearing(4))
    b.flush()
    assert wire.payloads == [
        encode(RecapBatch(recaps=(recap(0),), clearings=(clearing(0),))),
        encode(RecapBatch(recaps=(recap(1), recap(2), recap(3)),
                          clearings=(clearing(1), clearing(2), clearing(3), clearing(4)),
                          merit_order=merit(3))),
    ]
