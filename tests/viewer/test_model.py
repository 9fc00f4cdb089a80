"""The view's model on hand-made messages: what becomes which series, counted losses."""

from __future__ import annotations

import math
from datetime import datetime, timezone

import pytest

from gateway.keys import Keys
from gateway.messages import (
    Bid,
    BidInfo,
    Clearing,
    Dispatch,
    ErrorReport,
    MarketState,
    MarketStatus,
    MeritOrder,
    PolicyPublished,
    Telemetry,
    TrainingMetrics,
    encode,
)
from viewer.model import ViewModel, nem_time_ns, signed_log10

K = Keys()
M = "pm/market/emulated"


def state(t: int, epoch: str = "e1") -> bytes:
    return encode(MarketState(market_id="emulated", interval_id=t, interval_end=end(t),
                              interval_hours=0.5, step_of_day=t, steps_per_day=48,
                              price_forecast_aud_per_mwh=(50.0 + t, 60.0),
                              demand_forecast_mw=(1500.0 + t, 1400.0),
                              last_clearing_price_aud_per_mwh=None, price_cap_aud_per_mwh=14200,
                              price_floor_aud_per_mwh=-1000, epoch=epoch))


def end(t: int) -> str:
    return f"2018-06-02T{t // 2:02d}:{30 * (t % 2):02d}:00"


def clearing(t: int, price: float, epoch: str = "e1", interval_end: str | None = None) -> bytes:
    return encode(Clearing(market_id="emulated", epoch=epoch, interval_id=t,
                           interval_end=interval_end or end(t),
                           clearing_price_aud_per_mwh=price, demand_mw=1500.0 + t,
                           dispatched_total_mw=1500.0, unserved_mw=0.0, state_to_bid_ms=1.5))


def dispatch(t: int, revenue: float, epoch: str = "e1", reason: str = "") -> bytes:
    return encode(Dispatch(market_id="emulated", epoch=epoch, agent_id="battery", interval_id=t,
                           dispatched_power_mw=100.0, clearing_price_aud_per_mwh=80.0,
                           revenue_aud=revenue, accepted=not reason, reason=reason))


def model_with(*samples: tuple[str, bytes]) -> ViewModel:
    m = ViewModel(K, label="mpc")
    for key, payload in samples:
        m.ingest(key, payload)
    return m


def values(rows, path):
    return rows[path].rows()


def test_nem_time_shows_the_nem_clock():
    # Rerun shows timestamps in UTC: the NEM's midnight is written as 00:00 "UTC".
    ns = nem_time_ns("2018-06-02T00:00:00")  # NEM time (UTC+10, no daylight saving)
    assert ns == int(datetime(2018, 6, 2, 0, tzinfo=timezone.utc).timestamp()) * 10**9
    # An instant given with its offset is put on the NEM's clock first.
    assert nem_time_ns("2018-06-01T14:00:00+00:00") == ns
    assert nem_time_ns("2018-06-02T00:30:00") - ns == 1800 * 10**9


def test_signed_log_keeps_sign_and_order():
    assert signed_log10(0.0) == 0.0
    assert signed_log10(9.0) == pytest.approx(1.0)
    assert signed_log10(-1e11) == pytest.approx(-11.0)
    xs = [-1e9, -5.0, -0.1, 0.0, 0.1, 5.0, 1e9]
    assert [signed_log10(x) for x in xs] == sorted(signed_log10(x) for x in xs)


def test_each_field_becomes_the_entity_under_its_key():
    m = model_with((K.state, state(0)), (K.clearing, clearing(0, 72.0)),
                   (K.dispatch("battery"), dispatch(0, 3600.0)),
                   (K.telemetry("battery"), encode(Telemetry(
                       agent_id="battery", interval_id=0, soe_mwh=50.0, soe_min_mwh=0.0,
                       soe_max_mwh=1029.0, max_discharge_mw=300, max_charge_mw=300, epoch="e1"))))
    rows, _, _ = m.take()
    assert values(rows, f"{M}/state/price_forecast_aud_per_mwh") == [(0, 50.0)]
    assert values(rows, f"{M}/state/demand_forecast_mw") == [(0, 1500.0)]
    assert values(rows, f"{M}/clearing/clearing_price_aud_per_mwh") == [(0, 72.0)]
    # The first clearing's latency times the start-up, not the loop: left out.
    assert f"{M}/clearing/state_to_bid_ms" not in rows
    assert values(rows, f"{M}/dispatch/battery/cumulative_revenue_aud/mpc") == [(0, 3600.0)]
    assert values(rows, "pm/asset/battery/telemetry/soe_mwh") == [(0, 50.0)]
    assert values(rows, "pm/asset/battery/telemetry/soe_max_mwh") == [(0, 1029.0)]
    # Taken once: the next take has only what came after.
    m.ingest(K.clearing, clearing(1, 10.0))
    rows, _, _ = m.take()
    assert values(rows, f"{M}/clearing/state_to_bid_ms") == [(1, 1.5)]
    assert list(rows) == [f"{M}/clearing/{f}" for f in (
        "clearing_price_aud_per_mwh", "demand_mw", "unserved_mw", "state_to_bid_ms")] + [
        "pm/view/mpc/samples_missed", "pm/view/mpc/samples_rejected"]


def test_rows_wait_for_the_market_clock_and_times_follow_the_state():
    m = model_with((K.clearing, clearing(3, 72.0)))
    assert m.take()[0] == {}  # no state yet: the rows cannot be put on market time
    m.ingest(K.state, state(2))
    rows, _, _ = m.take()
    assert values(rows, f"{M}/clearing/clearing_price_aud_per_mwh") == [(3, 72.0)]
    assert m.time_ns(2) == nem_time_ns("2018-06-02T01:00:00")
    assert m.time_ns(3) - m.time_ns(2) == 1800 * 10**9  # one 30-minute interval on


def test_cumulative_revenue_and_gate_misses_and_a_new_epoch_restarts_them():
    m = model_with((K.state, state(0)), (K.dispatch("battery"), dispatch(0, 100.0)),
                   (K.dispatch("battery"), dispatch(1, -40.0, reason="no bid")),
                   (K.dispatch("battery"), dispatch(2, 10.0)))
    rows, _, _ = m.take()
    d = f"{M}/dispatch/battery"
    assert values(rows, f"{d}/cumulative_revenue_aud/mpc") == [(0, 100.0), (1, 60.0), (2, 70.0)]
    assert values(rows, f"{d}/intervals_without_bid") == [(0, 0.0), (1, 1.0), (2, 1.0)]
    m.ingest(K.dispatch("battery"), dispatch(0, 5.0, epoch="e2"))  # the emulator restarted
    rows, text, _ = m.take()
    assert values(rows, f"{d}/cumulative_revenue_aud/mpc") == [(0, 5.0)]
    assert any("new market epoch e2" in t.text for t in text)
    assert m.stats.epochs == 2


def test_bids_learning_and_shield_events():
    info = BidInfo(supervisor_bid_power_mw=-300.0, shield_fired=True,
                   violations_before_shield=("soe_max",), actor_bid_power_mw=-350.0, k=0.25,
                   policy_version=7)
    m = model_with((K.state, state(4)), (K.bid("battery"), encode(Bid(
        agent_id="battery", interval_id=4, price_aud_per_mwh=55.0, power_mw=-200.0,
        epoch="e1", info=info))), (K.bid("battery"), encode(Bid(
            agent_id="battery", interval_id=5, price_aud_per_mwh=0.0, power_mw=0.0, epoch="e1",
            abstain=True))),
        (K.metrics("battery"), encode(TrainingMetrics(
            agent_id="battery", version=8, supervised_loss=0.5, critic_loss=2.0, delta=-1.0,
            value=3.0, updates_per_s=100.0, k=0.25, actor_loss=0.7, interval_id=4))))
    rows, _, _ = m.take()
    b = f"{M}/bid/battery"
    assert values(rows, f"{b}/price_aud_per_mwh") == [(4, 55.0)]  # an abstention has no price
    assert values(rows, f"{b}/power_mw") == [(4, -200.0), (5, 0.0)]
    assert values(rows, f"{b}/supervisor_bid_power_mw") == [(4, -300.0)]
    assert values(rows, f"{b}/k") == [(4, 0.25)]
    assert values(rows, f"{b}/policy_version") == [(4, 7.0)]
    assert values(rows, f"{b}/shield_fired") == [(4, -200.0)]
    assert m.kinds[f"{b}/shield_fired"] == "points"
    assert values(rows, "pm/agent/battery/metrics/actor_loss") == [(4, 0.7)]
    assert values(rows, "pm/agent/battery/metrics/signed_log10/delta") == [(4, -math.log10(2.0))]
    assert values(rows, "pm/agent/battery/metrics/version") == [(4, 8.0)]


def test_lost_and_bad_samples_are_counted_not_shown():
    m = model_with((K.state, state(0)), (K.state, state(1)), (K.state, state(4)),
                   (K.clearing, b"{not json"), (K.clearing, b'{"market_id": 3}'),
                   (K.clearing, clearing(4, 1.0, interval_end="yesterday")),
                   ("pm/agent/battery/policy_published", b'{"agent_id": "battery"}'),
                   ("pm/somewhere/else", b"{}"))
    assert m.stats.missed == {"state": 2}  # intervals 2 and 3 never reached the view
    assert m.stats.rejected == {"clearing": 3, "policy_published": 1,
                                "unknown_key": 1}
    rows, _, _ = m.take()
    assert f"{M}/clearing/clearing_price_aud_per_mwh" not in rows
    assert values(rows, "pm/view/mpc/samples_missed") == [(4, 2.0)]
    assert values(rows, "pm/view/mpc/samples_rejected") == [(4, 5.0)]


def test_errors_status_liveliness_policy_and_merit_order():
    order = MeritOrder(market_id="emulated", epoch="e1", interval_id=0, interval_end="x",
                       offer_price_aud_per_mwh=(10.0, 50.0), offer_mw=(1000.0, 800.0),
                       offer_dispatched_mw=(1000.0, 500.0), demand_mw=1500.0,
                       clearing_price_aud_per_mwh=50.0)
    m = model_with(
        (K.state, state(0)), (K.merit_order, encode(order)),
        (K.error("battery"), encode(ErrorReport(source_key=K.bid("battery"),
                                                kind="wrong_epoch", reason="old", interval_id=0))),
        (K.error("battery"), encode(ErrorReport(source_key=K.bid("battery"),
                                                kind="wrong_epoch", reason="old"))),
        (K.policy_published("battery"),
         encode(PolicyPublished(agent_id="battery", version=12, epoch="e1"))),
        # The weights themselves are not the view's: a key it does not read.
        (K.policy("battery"), b'{"agent_id": "battery", "version": 13, "safetensors": "x"}'),
        (K.status, encode(MarketStatus(market_id="emulated", epoch="e1", status="finished",
                                       next_interval_id=1, intervals=1))))
    m.alive(K.alive("bidder", "battery"), True)
    m.alive(K.alive("trainer", "battery"), True)
    m.alive(K.alive("bidder", "battery"), False)
    rows, text, snap = m.take()
    assert values(rows, f"{M}/error/battery/wrong_epoch") == [(0, 1.0), (0, 2.0)]
    assert values(rows, "pm/agent/battery/policy_published/version") == [(0, 12.0)]
    # (points, beside the in-use line)
    assert m.kinds["pm/agent/battery/policy_published/version"] == "points"
    assert m.stats.rejected == {"unknown_key": 1}
    # One state per service, named by its role: not two "battery" lines.
    assert values(rows, "pm/alive/bidder") == [(0, "alive"), (0, "gone")]
    assert values(rows, "pm/alive/trainer") == [(0, "alive")]
    assert m.kinds["pm/alive/bidder"] == "state"
    assert m.running("trainer") and not m.running("bidder") and not m.running("emulator")
    assert snap is not None and snap.order == order and snap.path == K.merit_order
    assert m.finished
    assert [t.level for t in text if "wrong_epoch" in t.text] == ["WARN", "WARN"]
    assert any("finished" in t.text for t in text)


def test_baseline_is_a_cumulative_series_beside_the_running_one():
    m = ViewModel(K, label="supervised_ac")
    m.baseline("mpc", [1.0, 2.0, -0.5])
    m.ingest(K.state, state(0))
    rows, _, _ = m.take()
    assert values(rows, f"{M}/dispatch/battery/cumulative_revenue_aud/mpc") == [
        (0, 1.0), (1, 3.0), (2, 2.5)]


@pytest.mark.parametrize("words", [["save"], ["spawn", "x"], ["connect"], ["show"]])
def test_bad_rerun_targets_are_refused(words, tmp_path):
    from viewer.sink import RerunTarget, TargetError

    with pytest.raises(TargetError):
        RerunTarget.parse(words, tmp_path / "r.rrd")


def test_the_learners_model_and_trust_become_series_and_a_curve():
    from gateway.messages import ResponseCurve

    info = BidInfo(supervisor_bid_power_mw=100.0, predicted_price_aud_per_mwh=61.0,
                   trust_score_aud=-12.5, k=0.0, policy_version=3)
    curve = ResponseCurve(agent_id="battery", epoch="e1", interval_id=4,
                          served_mw=(0.0, 200.0, 300.0), price_aud_per_mwh=(5.0, 9.0, 11.0),
                          served_max_mw=2500.0, points=123)
    m = model_with((K.state, state(4)), (K.bid("battery"), encode(Bid(
        agent_id="battery", interval_id=4, price_aud_per_mwh=60.0, power_mw=100.0,
        epoch="e1", info=info))), (K.response("battery"), encode(curve)))
    rows, _, _ = m.take()
    b = f"{M}/bid/battery"
    assert values(rows, f"{b}/predicted_price_aud_per_mwh") == [(4, 61.0)]
    assert values(rows, f"{b}/trust_score_aud") == [(4, -12.5)]
    assert values(rows, "pm/agent/battery/response/points") == [(4, 123.0)]
    snap = m.take_curve()
    assert snap is not None and snap.curve == curve and m.take_curve() is None


def test_a_recap_batch_draws_what_its_messages_draw_on_their_keys():
    """The view reads the market's batches of recaps instead of the loop's keys and the
    clearing: every row must be the one each interval's state, bid, dispatch, telemetry
    and clearing would have made on its key, and the batch's merit order the stack's."""
    import msgspec

    from gateway.messages import (
        Bid,
        BidInfo,
        Clearing,
        Dispatch,
        IntervalRecap,
        MarketState,
        MeritOrder,
        RecapBatch,
        decode,
    )

    def parts(t: int):
        tel = Telemetry(agent_id="battery", interval_id=t, soe_mwh=50.0 + t, soe_min_mwh=0.0,
                        soe_max_mwh=1029.0, max_discharge_mw=300, max_charge_mw=300, epoch="e1")
        bid = Bid(agent_id="battery", interval_id=t, price_aud_per_mwh=61.0 + t,
                  power_mw=-20.0 * t, sequence=t * 1000, epoch="e1",
                  info=BidInfo(supervisor_bid_power_mw=-10.0, k=0.5, policy_version=t,
                               shield_fired=t == 1))
        return (decode(state(t), MarketState), bid, decode(dispatch(t, 100.0 * t), Dispatch),
                tel, decode(clearing(t, 70.0 + t), Clearing))

    merit = MeritOrder(market_id="emulated", epoch="e1", interval_id=2, interval_end=end(2),
                       offer_price_aud_per_mwh=(30.0, 90.0), offer_mw=(800.0, 900.0),
                       offer_dispatched_mw=(800.0, 700.0), demand_mw=1500.0,
                       clearing_price_aud_per_mwh=90.0)
    direct = ViewModel(K, label="mpc")
    via_recap = ViewModel(K, label="mpc")
    recaps, clearings = [], []
    for t in range(3):
        st, bid, d, tel, c = parts(t)
        for key, msg in ((K.state, st), (K.bid("battery"), bid), (K.dispatch("battery"), d),
                         (K.telemetry("battery"), tel), (K.clearing, c)):
            direct.ingest(key, encode(msg))
        recaps.append(IntervalRecap(state=st, bid=bid, dispatch=d, telemetry=tel))
        clearings.append(c)
    direct.ingest(K.merit_order, encode(merit))
    via_recap.ingest(K.recap, encode(RecapBatch(recaps=tuple(recaps), clearings=tuple(clearings),
                                                merit_order=merit)))
    a, _, snap_a = direct.take()
    b, _, snap_b = via_recap.take()
    assert a.keys() == b.keys() and all(a[p] == b[p] for p in a)
    assert snap_a == snap_b and snap_b is not None and snap_b.order == merit
    assert f"{M}/bid/battery/shield_fired" in b and len(b[f"{M}/dispatch/battery/revenue_aud"]) == 3
    assert len(b[f"{M}/clearing/clearing_price_aud_per_mwh"]) == 3
    assert via_recap.stats.samples == 1 and not via_recap.stats.missed
    # A recap without a bid (none counted) draws the rest; a malformed batch is counted.
    st, _, d, tel, _ = parts(3)
    via_recap.ingest(K.recap, encode(RecapBatch(recaps=(IntervalRecap(
        state=st, bid=None, dispatch=d, telemetry=tel),))))
    rows, _, _ = via_recap.take()
    assert f"{M}/bid/battery/power_mw" not in rows and f"{M}/dispatch/battery/revenue_aud" in rows
    bad = msgspec.json.encode({"recaps": [{"state": {}, "bid": None}]})
    via_recap.ingest(K.recap, bad)
    assert via_recap.stats.rejected["recap"] == 1


def test_a_spike_beyond_the_price_panel_is_marked_at_its_edge_and_told():
    """SA1's 8,823.81 $/MWh of 9 July 2018 beside ordinary prices: the panel keeps its
    range; the spike is a marker at the top edge and an event with its value."""
    m = ViewModel(K, label="mpc", price_range=(-100.0, 500.0))
    for t, price in enumerate((80.0, 8823.81, 95.0, -250.0)):
        m.ingest(K.state, state(t))
        m.ingest(K.clearing, clearing(t, price))
    rows, text, _ = m.take()
    assert values(rows, f"{M}/clearing/clearing_price_aud_per_mwh") == [
        (0, 80.0), (1, 8823.81), (2, 95.0), (3, -250.0)]  # the true values stay
    assert values(rows, f"{M}/clearing/beyond_panel_aud_per_mwh") == [(1, 500.0), (3, -100.0)]
    assert m.kinds[f"{M}/clearing/beyond_panel_aud_per_mwh"] == "points"
    told = [r.text for r in text if r.path.endswith("/spikes")]
    assert told == ["clearing price 8,823.81 $/MWh, beyond the price panel's [-100, 500]",
                    "clearing price -250.00 $/MWh, beyond the price panel's [-100, 500]"]


def test_a_learners_supervisor_gets_its_revenue_line():
    """The residual learner: where it had no authority (k = 0) its supervisor's bid was
    applied, and the supervisor earned the applied revenue; where it had authority, the
    supervisor's bid was cleared in shadow. The line is the sum of both, named."""
    m = ViewModel(K, label="residual_ac", supervisor="mpc_dp_learned")
    plan = [(0.0, 100.0, None), (0.0, 50.0, 20.0), (1.0, 70.0, 40.0), (1.0, -10.0, 5.0)]
    for t, (k, revenue, shadow) in enumerate(plan):
        m.ingest(K.state, state(t))
        m.ingest(K.bid("battery"), encode(Bid(
            agent_id="battery", interval_id=t, price_aud_per_mwh=50.0, power_mw=100.0,
            epoch="e1", info=BidInfo(k=k, supervisor_bid_power_mw=90.0))))
        m.ingest(K.dispatch("battery"), encode(Dispatch(
            market_id="emulated", epoch="e1", agent_id="battery", interval_id=t,
            dispatched_power_mw=100.0, clearing_price_aud_per_mwh=80.0, revenue_aud=revenue,
            accepted=True, shadow_dispatched_mw=None if shadow is None else 90.0,
            shadow_revenue_aud=shadow)))
    rows, _, _ = m.take()
    line = f"{M}/dispatch/battery/cumulative_revenue_aud/supervisor_mpc_dp_learned"
    # (the first interval counts, though no shadow had come yet: the line starts with it)
    assert values(rows, line) == [(1, 150.0), (2, 190.0), (3, 195.0)]
    assert values(rows, f"{M}/dispatch/battery/cumulative_revenue_aud/residual_ac")[-1] == \
        (3, 210.0)
    plain = model_with((K.state, state(0)), (K.dispatch("battery"), dispatch(0, 5.0)))
    assert not any("supervisor" in p for p in plain.take()[0])  # no learner: no line


def test_the_price_panel_range_fits_the_market():
    """Real prices: -100 to 500 $/MWh; the paper's 32 fixed offers (5 to 97 $/MWh): 0 to a
    tenth above the dearest, so the paper's prices fill the panel."""
    from foundation.config import load_config
    from tests.conftest import REPO
    from viewer.model import PRICE_RANGE, price_range_for

    paper = load_config(REPO / "configs" / "paper.yaml")
    lo, hi = price_range_for(o.price_aud_per_mwh for o in paper.market.offers)
    assert (lo, hi) == (0.0, pytest.approx(97.0 * 1.1))
    assert price_range_for([]) == PRICE_RANGE == (-100.0, 500.0)
    assert price_range_for([-40.0, 300.0]) == (-40.0, pytest.approx(334.0))


def test_a_curve_bid_in_a_recap_batch_is_drawn_once_dispatched():
    """The live view reads bids from the market's recap batches: a curve bid's bands come
    through the view's projection and pair with that interval's dispatch."""
    from gateway.messages import BandBid, IntervalRecap, RecapBatch

    bands = BandBid(trading_day="2018-06-01", generation_price_aud_per_mwh=(40.0, 120.0),
                    generation_mw=(50.0, 100.0), max_generation_mw=150.0,
                    load_price_aud_per_mwh=(20.0,), load_mw=(80.0,), max_load_mw=80.0,
                    kind="curve")
    st = MarketState(market_id="emulated", interval_id=0, interval_end=end(0),
                     interval_hours=0.5, step_of_day=0, steps_per_day=48,
                     price_forecast_aud_per_mwh=(50.0,), demand_forecast_mw=(1500.0,),
                     last_clearing_price_aud_per_mwh=None, price_cap_aud_per_mwh=14200,
                     price_floor_aud_per_mwh=-1000, epoch="e1")
    bid = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=40.0, power_mw=50.0,
              epoch="e1", bands=bands)
    d = Dispatch(market_id="emulated", epoch="e1", agent_id="battery", interval_id=0,
                 dispatched_power_mw=150.0, clearing_price_aud_per_mwh=130.0,
                 revenue_aud=9750.0, accepted=True)
    tel = Telemetry(agent_id="battery", interval_id=0, soe_mwh=10.0, soe_min_mwh=0.0,
                    soe_max_mwh=100.0, max_discharge_mw=300.0, max_charge_mw=300.0, epoch="e1")
    m = ViewModel(K, label="mpc")
    m.ingest(K.recap, encode(RecapBatch(recaps=(IntervalRecap(state=st, bid=bid, dispatch=d,
                                                              telemetry=tel),))))
    offer = m.take_offer()
    assert offer is not None and offer.interval_id == 0
    assert offer.path == f"{K.bid('battery')}/offer_curve"
    assert tuple(offer.bands.generation_mw) == (50.0, 100.0) and offer.bands.max_load_mw == 80.0
    assert (offer.dispatched_power_mw, offer.clearing_price_aud_per_mwh) == (150.0, 130.0)
    assert m.take_offer() is None  # drawn once
