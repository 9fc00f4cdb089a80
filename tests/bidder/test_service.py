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
