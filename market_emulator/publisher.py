"""The market's side of a Zenoh session, shared by the emulator and the feed adapter.

To a bidder the emulator and the feed are one market: the same keys, the same messages,
the same queryables for a bidder that missed a sample, the same bid gate
(:mod:`market_emulator.gate`). This module is that common part, composed into each
service (neither inherits from the other):

- :func:`market_zenoh`: the session's configuration (a market takes in bids and
  liveliness only, so a large payload is dropped before it is reassembled);
- :func:`open_market_session`: the session, on Zenoh's own pools of threads;
- :class:`MarketPublisher`: a publisher per market key, the gate's subscriptions, the
  queryables answering the latest of each key, the liveliness token, the status and the
  recaps for watchers. Used as a context manager: it undeclares all on exit.

Ports (the key table is :class:`gateway.keys.Keys`):

========================  ==============  ==================================================
key                       message         who
========================  ==============  ==================================================
``state``                 MarketState     out, queryable
``status``                MarketStatus    out, queryable
``clearing``              Clearing        out
``dispatch/<agent>``      Dispatch        out, queryable
``telemetry`` (asset)     Telemetry       out, queryable
``merit_order``           MeritOrder      out (the emulator's: the feed has no stack)
``recap``                 RecapBatch      out, best effort (watchers)
``bid/*``                 Bid             in: the gate
``alive/bidder/<m>/*``    liveliness      in: the gate
``alive/emulator/<m>``    liveliness      out (the token)
========================  ==============  ==================================================
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import msgspec

from gateway.keys import Keys
from gateway.messages import (
    Bid,
    Clearing,
    Dispatch,
    IntervalRecap,
    MarketState,
    MarketStatus,
    MeritOrder,
    Telemetry,
    encode,
)
from gateway.session import QOS, ZenohConfig, direct, open_session
from market_emulator.gate import BidGate
from market_emulator.recap import RecapBatcher

__all__ = ["MAX_RX_BYTES", "MarketPublisher", "market_zenoh", "open_market_session"]

MAX_RX_BYTES = 64 * 1024
"""The largest message the market's Zenoh session reassembles (its inputs are bids)."""


def market_zenoh(zenoh: ZenohConfig) -> ZenohConfig:
    """``zenoh`` with the market's receive limit, unless it sets its own: it takes in bids
    and liveliness only, so a flood of large payloads is dropped by Zenoh before it is
    reassembled (from 16 KiB to this, counted as oversize)."""
    if zenoh.max_message_bytes is None:
        return msgspec.structs.replace(zenoh, max_message_bytes=MAX_RX_BYTES)
    return zenoh


def open_market_session(zenoh: ZenohConfig):  # -> zenoh.Session
    """The market's Zenoh session, on Zenoh's own pools of threads: the market takes in
    what anyone publishes on its keys (``gateway.session.open_session`` says why)."""
    return open_session(zenoh, runtime="zenoh-default")


class MarketPublisher:
    """One market's ports on an open session (see the module's table)."""

    def __init__(self, session, keys: Keys, agent_id: str, epoch: str, gate: BidGate,
                 now: Callable[[], float], *, merit_order: bool = True):
        self.keys = keys
        self.agent_id = agent_id
        self.epoch = epoch
        self._latest: dict[str, bytes] = {}
        self._latest_lock = threading.Lock()
        k, agent = keys, agent_id
        market = QOS["market"].publisher_kwargs()
        self._pubs = {name: session.declare_publisher(key, **market) for name, key in (
            ("state", k.state), ("status", k.status), ("clearing", k.clearing),
            ("dispatch", k.dispatch(agent)), ("telemetry", k.telemetry(agent)))}
        self._keys = {"state": k.state, "status": k.status, "clearing": k.clearing,
                      "dispatch": k.dispatch(agent), "telemetry": k.telemetry(agent)}
        view = QOS["view"].publisher_kwargs()
        self._pubs["recap"] = session.declare_publisher(k.recap, **view)
        self.recaps = RecapBatcher(self._pubs["recap"], now)
        subs = [session.declare_subscriber(k.bids, direct(gate.on_bid)),
                session.liveliness().declare_subscriber(k.alive_all("bidder"), gate.on_alive,
                                                        history=True)]
        queryables = [session.declare_queryable(key, self._on_query)
                      for key in (k.state, k.telemetry(agent), k.status, k.dispatch(agent))]
        token = session.liveliness().declare_token(k.alive("emulator", k.market_id))
        self._declared = [token, *queryables, *subs]
        if merit_order:
            self._pubs["merit_order"] = session.declare_publisher(k.merit_order, **view)
            self._keys["merit_order"] = k.merit_order

    def __enter__(self) -> MarketPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare the token, the queryables and the subscriptions."""
        for d in self._declared:
            d.undeclare()
        self._declared = []

    # ------------------------------------------------------------ zenoh callback
    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        with self._latest_lock:
            payload = self._latest.get(key)
        if payload is not None:
            query.reply(key, payload)

    # ------------------------------------------------------------ out
    def publish(self, port: str, message) -> None:
        """``message`` on ``port`` (a name of the module's table), kept as the latest for
        that key's queryable."""
        payload = encode(message)
        key = self._keys[port]
        with self._latest_lock:
            self._latest[key] = payload
        self._pubs[port].put(payload)

    def status(self, status: str, next_interval_id: int, intervals: int, *,
               open_ended: bool = False) -> None:
        self.publish("status", MarketStatus(
            market_id=self.keys.market_id, epoch=self.epoch, status=status,  # type: ignore[arg-type]
            next_interval_id=next_interval_id, intervals=intervals, open_ended=open_ended))

    def recap(self, state: MarketState, bid: Bid | None, dispatch: Dispatch,
              telemetry_after: Telemetry, clearing: Clearing | None = None,
              merit_order: MeritOrder | None = None) -> None:
        """A recorded interval's IntervalRecap (with its Clearing and MeritOrder), for
        watchers, into the next RecapBatch (best effort, not kept for queries)."""
        self.recaps.add(IntervalRecap(state=state, bid=bid, dispatch=dispatch,
                                      telemetry=telemetry_after), clearing, merit_order)
