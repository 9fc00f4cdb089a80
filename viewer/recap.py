"""What the view reads of a market's :class:`gateway.messages.RecapBatch`: the fields it
draws, checked as msgspec decodes them.

A batch carries each interval's whole state, bid, dispatch and telemetry (a state's two
forecasts alone are a hundred numbers), and :func:`gateway.messages.decode` builds every
field of it: at hundreds of intervals a second that was most of the view's CPU, on a
machine whose cores the loop needs. These types are a projection of the gateway's own
(each field here is one of the message's, with the same name, wire type and default,
tested): the decoder skips the rest without building it, and checks what it keeps as
:func:`~gateway.messages.decode` would (the wire's types, the schema version, a batch's
size, an interval's length). What the view does not draw it does not check; a malformed
batch of what it draws is refused with msgspec's reason, which names the field.
"""

from __future__ import annotations

import sys
from typing import Annotated, Literal

import msgspec

from gateway.messages import (
    MAX_INT,
    RECAP_MOST,
    SCHEMA_VERSION,
    Finite,
    MessageError,
    Text,
    WireInt,
)

__all__ = ["BatchView", "decode_batch"]

Schema = Literal[SCHEMA_VERSION]  # type: ignore[valid-type]


class _Part(msgspec.Struct, frozen=True, kw_only=True):
    schema_version: Schema = SCHEMA_VERSION


class StateView(_Part):
    interval_id: WireInt
    interval_end: Text
    interval_hours: Annotated[float, msgspec.Meta(gt=0.0, le=sys.float_info.max)]
    price_forecast_aud_per_mwh: tuple[Finite, ...]
    demand_forecast_mw: tuple[Finite, ...]
    epoch: Text = ""


class BidInfoView(_Part):
    supervisor_bid_power_mw: Finite | None = None
    shield_fired: bool = False
    controller_failed: bool = False
    actor_bid_power_mw: Finite | None = None
    k: Finite | None = None
    policy_version: WireInt | None = None
    predicted_price_aud_per_mwh: Finite | None = None
    trust_score_aud: Finite | None = None


class BandBidView(_Part):
    """What the offer-curve panel draws of a band bid."""

    generation_price_aud_per_mwh: tuple[Finite, ...]
    generation_mw: tuple[Finite, ...]
    max_generation_mw: Finite
    load_price_aud_per_mwh: tuple[Finite, ...]
    load_mw: tuple[Finite, ...]
    max_load_mw: Finite


class BidView(_Part):
    agent_id: Text
    interval_id: Annotated[int, msgspec.Meta(ge=0, le=MAX_INT)]
    price_aud_per_mwh: Finite
    power_mw: Finite
    epoch: Text = ""
    abstain: bool = False
    info: BidInfoView | None = None
    bands: BandBidView | None = None


class DispatchView(_Part):
    epoch: Text
    agent_id: Text
    interval_id: WireInt
    dispatched_power_mw: Finite
    clearing_price_aud_per_mwh: Finite
    revenue_aud: Finite
    reason: str = ""
    shadow_dispatched_mw: Finite | None = None
    shadow_revenue_aud: Finite | None = None


class TelemetryView(_Part):
    agent_id: Text
    interval_id: WireInt
    soe_mwh: Finite
    soe_min_mwh: Finite
    soe_max_mwh: Finite
    epoch: Text = ""


class ClearingView(_Part):
    epoch: Text
    interval_id: WireInt
    interval_end: Text
    clearing_price_aud_per_mwh: Finite
    demand_mw: Finite
    unserved_mw: Finite
    state_to_bid_ms: Finite | None = None


class RecapView(_Part):
    state: StateView
    bid: BidView | None
    dispatch: DispatchView
    telemetry: TelemetryView


class BatchView(_Part):
    recaps: Annotated[tuple[RecapView, ...], msgspec.Meta(max_length=RECAP_MOST)]
    clearings: Annotated[tuple[ClearingView, ...], msgspec.Meta(max_length=RECAP_MOST)] = ()
    merit_order: msgspec.Raw = msgspec.Raw(b"null")
    """Left as its bytes: the view draws only a flush's last one, decoded then in full
    (:class:`gateway.messages.MeritOrder`)."""


PROJECTIONS = {
    "StateView": "MarketState", "BidInfoView": "BidInfo", "BidView": "Bid",
    "BandBidView": "BandBid",
    "DispatchView": "Dispatch", "TelemetryView": "Telemetry", "ClearingView": "Clearing",
    "RecapView": "IntervalRecap", "BatchView": "RecapBatch",
}
"""Each projection and the gateway message it reads (the tests check the fields)."""

_DECODER = msgspec.json.Decoder(BatchView)


def decode_batch(payload: bytes) -> BatchView:
    """The drawn fields of a RecapBatch payload; :class:`MessageError` says why not."""
    try:
        return _DECODER.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"not a valid RecapBatch: {exc}") from exc
