"""The bidder service's inbox without the network: which samples wake its main loop."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from bidder.service import BidderService
from foundation.config import load_config

REPO = Path(__file__).resolve().parents[2]


@dataclass
class _Payload:
    data: bytes

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    """What a Zenoh subscriber's callback is handed (its payload), nothing else."""

    payload: _Payload


@pytest.fixture()
def bidder() -> BidderService:
    return BidderService(load_config(REPO / "configs" / "paper.yaml"))


def test_telemetry_and_dispatch_wait_quietly_for_the_state(bidder: BidderService) -> None:
    # The market sends an interval's telemetry just before its state: a loop waiting for
    # the state is not woken for it; the state wakes it, and both are in the inbox, in order.
    for stream in ("telemetry", "dispatch"):
        bidder._cb(stream)(_Sample(_Payload(b"{}")))
        assert not bidder._wake.is_set(), stream
    bidder._cb("state")(_Sample(_Payload(b"{}")))
    assert bidder._wake.is_set()
    assert [s for s, _, _ in bidder._inbox] == ["telemetry", "dispatch", "state"]


@pytest.mark.parametrize("stream", ["telemetry", "dispatch"])
def test_a_quiet_stream_wakes_the_loop_that_awaits_it(bidder: BidderService, stream: str) -> None:
    bidder._awaiting = stream
    other = "dispatch" if stream == "telemetry" else "telemetry"
    bidder._cb(other)(_Sample(_Payload(b"{}")))
    assert not bidder._wake.is_set()
    bidder._cb(stream)(_Sample(_Payload(b"{}")))
    assert bidder._wake.is_set()


@pytest.mark.parametrize("stream", ["state", "status", "error", "policy", "ack", "action"])
def test_every_other_stream_wakes_it(bidder: BidderService, stream: str) -> None:
    bidder._cb(stream)(_Sample(_Payload(b"{}")))
    assert bidder._wake.is_set()


def test_a_quiet_sample_is_handled_with_the_next_one(bidder: BidderService) -> None:
    # Nothing is lost by not waking: the drain that the state's wake-up starts handles the
    # telemetry before it (here both undecodable, so both are counted as such).
    bidder._cb("telemetry")(_Sample(_Payload(b"not json")))
    bidder._cb("state")(_Sample(_Payload(b"not json")))
    bidder._drain(0.0)
    assert not bidder._inbox
    assert bidder.stats.bad_input == {"telemetry_undecodable": 1, "state_undecodable": 1}


def test_what_is_in_the_inbox_at_exit_is_counted_not_lost(bidder: BidderService) -> None:
    """Once the subscriptions are gone, the samples still waiting are handled (weights
    refused or taken, counted as ever); a state or a status is not acted on, and counted
    as come after the end."""
    for stream in ("policy", "state", "status", "telemetry"):
        bidder._cb(stream)(_Sample(_Payload(b"not json")))
    bidder._drain_at_exit()
    assert not bidder._inbox
    assert bidder.stats.bad_input == {"policy_undecodable": 1, "state_after_end": 1,
                                      "status_after_end": 1, "telemetry_undecodable": 1}


def _state(epoch: str, t: int, end: str) -> bytes:
    from gateway.messages import MarketState, encode

    return encode(MarketState(
        market_id="emulated", interval_id=t, interval_end=end, interval_hours=0.5,
        step_of_day=t % 48, steps_per_day=48, price_forecast_aud_per_mwh=(50.0,) * 48,
        demand_forecast_mw=(1300.0,) * 48, last_clearing_price_aud_per_mwh=None,
        price_cap_aud_per_mwh=14200.0, price_floor_aud_per_mwh=-1000.0, epoch=epoch))


def _status(epoch: str, status: str = "running", **kw) -> bytes:
    from gateway.messages import MarketStatus, encode

    fields = {"next_interval_id": 0, "intervals": 97, **kw}
    return encode(MarketStatus(market_id="emulated", epoch=epoch, status=status, **fields))


def _telemetry(epoch: str, t: int) -> bytes:
    from gateway.messages import Telemetry, encode

    return encode(Telemetry(agent_id="battery", interval_id=t, soe_mwh=0.0, soe_min_mwh=0.0,
                            soe_max_mwh=1029.0, max_discharge_mw=300.0, max_charge_mw=300.0,
                            epoch=epoch))


def test_an_epoch_is_taken_up_only_from_a_status_and_a_state_in_its_span(
        bidder: BidderService) -> None:
    """Statuses alone change nothing; a state of an epoch no status announced is
    refused; the announced epoch's state within its span is taken up; out of the span,
    or not where the first state puts it, refused; another span for the epoch refused;
    "finished" before the last interval's telemetry refused, after it believed."""
    bidder._session = None  # (no network: a query for what is missing finds nothing)
    h = bidder._handle
    for i in range(20):
        h("status", _status(f"made-up-{i}"), 0.0)
    assert bidder._epoch is None and len(bidder._candidates) == 8
    h("state", _state("real", 0, "2018-06-02T00:00:00"), 0.0)
    assert bidder._epoch is None and bidder.stats.bad_input["state_unknown_epoch"] == 1
    h("status", _status("real"), 0.0)
    h("telemetry", _telemetry("real", -1), 0.0)
    h("telemetry", _telemetry("real", 2**53), 0.0)
    h("state", _state("real", 0, "2018-06-02T00:00:00"), 0.0)
    assert bidder._epoch == "real" and bidder.stats.epochs == ["real"]
    assert bidder._pending is not None and bidder._pending.interval_id == 0
    assert ("real", -1) in bidder._telemetry
    h("state", _state("real", 2**53 - 1, "2018-06-02T00:00:00"), 0.0)
    h("state", _state("real", 5, "2018-06-02T00:00:00"), 0.0)  # 5 ends 02:30, not 00:00
    h("state", _state("real", 3, "2018-06-02T01:30:00"), 0.0)
    assert bidder._pending.interval_id == 3
    h("status", _status("real", "finished", next_interval_id=97), 0.0)
    h("status", _status("real", intervals=5), 0.0)  # another span for the same epoch
    assert not bidder.stats.finished
    h("telemetry", _telemetry("real", 96), 0.0)
    h("status", _status("real", "finished", next_interval_id=97), 0.0)
    assert bidder.stats.finished and bidder._epoch == "real"
    assert {k: v for k, v in bidder.stats.bad_input.items() if v} == {
        "state_unknown_epoch": 1, "telemetry_out_of_span": 1, "state_out_of_span": 1,
        "state_inconsistent": 1, "status_finished_early": 1, "status_span_mismatch": 1}


def test_an_action_out_of_bounds_for_the_awaited_act_is_refused() -> None:
    """Exactly the act awaited (its interval, version, observation) but a mean no
    learner of this scenario could give: refused for its bounds; the same action with
    a real mean is the one acted on."""
    from bidder.service import _Awaited
    from gateway.messages import PolicyAction, encode

    b = BidderService(load_config(REPO / "configs" / "paper.yaml"), "supervised_ac")
    b._epoch = "e"
    obs = (80.0, 72.0, 450.0, 15.0, 1300.0)
    for mean, used in (((3e38, 0.0), False), ((0.4, -0.1), True)):
        b._awaited, b._action = _Awaited(8, 2, obs), None
        b._handle("action", encode(PolicyAction(agent_id="battery", epoch="e", interval_id=8,
                                                version=2, observation=obs,
                                                actor_mean=mean)), 0.0)
        assert (b._action is not None) == used
    assert b.stats.actions_refused == {"out_of_bounds": 1}
