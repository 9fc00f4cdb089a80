from __future__ import annotations

import pytest

from gateway.keys import Keys


def test_keys_of_the_design() -> None:
    k = Keys()
    assert k.state == "pm/market/emulated/state"
    assert k.bid("battery") == "pm/market/emulated/bid/battery"
    assert k.bids == "pm/market/emulated/bid/*"
    assert k.clearing == "pm/market/emulated/clearing"
    assert k.dispatch("battery") == "pm/market/emulated/dispatch/battery"
    assert k.telemetry("battery") == "pm/asset/battery/telemetry"
    assert k.transition("battery") == "pm/agent/battery/transition"
    assert k.policy("battery") == "pm/agent/battery/policy"
    assert k.action("battery") == "pm/agent/battery/action"
    assert k.metrics("battery") == "pm/agent/battery/metrics"
    assert k.error("battery") == "pm/market/emulated/error/battery"
    assert k.alive("bidder", "battery") == "pm/alive/bidder/emulated/battery"


def test_prefix_and_market_are_configurable() -> None:
    k = Keys(prefix="lab/pm", market_id="SA1")
    assert k.bid("b2") == "lab/pm/market/SA1/bid/b2"
    assert k.agent_of_bid_key("lab/pm/market/SA1/bid/b2") == "b2"
    assert k.agent_of_bid_key("lab/pm/market/SA1/bid/b2/x") is None
    assert k.agent_of_bid_key("pm/market/SA1/bid/b2") is None


@pytest.mark.parametrize("bad", ["a/b", "*", "**", "", "a b", "$x"])
def test_ids_that_would_break_a_key_are_rejected(bad) -> None:
    with pytest.raises(ValueError, match="chunk of a Zenoh key"):
        Keys(market_id=bad)
    with pytest.raises(ValueError, match="agent id"):
        Keys().bid(bad)
    assert Keys().error(bad) == "pm/market/emulated/error/_unknown"
