"""The market's recaps for watchers (the view, a recorder): each recorded interval's
IntervalRecap, Clearing and MeritOrder, gathered into RecapBatch messages, best effort."""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec

from gateway.messages import (
    RECAP_EVERY_S,
    RECAP_MOST,
    Clearing,
    IntervalRecap,
    MeritOrder,
    RecapBatch,
    encode,
)

__all__ = ["RecapBatcher"]


class RecapBatcher:
    """A market's recaps for watchers, gathered into :class:`RecapBatch` messages: a
    batch goes out once ``every_s`` have passed since the last one (so the first interval,
    and every interval of a slow clock, at once), when it holds ``most``, and on
    :meth:`flush` (the end of a run).

    Each recap and clearing is encoded as it is added and a batch is spliced from those
    pieces (``msgspec.Raw``) when it goes out: encoding a whole batch at once took the
    market's loop 0.8 ms every twentieth of a second (about one interval's time at a
    thousand a second, on the critical path whenever the bidder was quicker), where one
    interval's recap takes a fiftieth of that, while the bidder decides."""

    def __init__(self, pub, now: Callable[[], float], every_s: float = RECAP_EVERY_S,
                 most: int = RECAP_MOST):
        self.pub = pub
        self.now = now
        self.every_s = every_s
        self.most = most
        self.sent = 0
        """Batches sent."""
        self._recaps: list[msgspec.Raw] = []
        self._clearings: list[msgspec.Raw] = []
        self._merit: MeritOrder | None = None
        self._sent_at = -math.inf

    def add(self, recap: IntervalRecap | None, clearing: Clearing | None = None,
            merit_order: MeritOrder | None = None) -> None:
        """An interval's recap, Clearing and MeritOrder (a feed's observed-only first
        interval has a Clearing alone)."""
        if recap is not None:
            self._recaps.append(msgspec.Raw(encode(recap)))
        if clearing is not None:
            self._clearings.append(msgspec.Raw(encode(clearing)))
        if merit_order is not None:
            self._merit = merit_order  # (only the latest goes out: encoded then)
        if max(len(self._recaps), len(self._clearings)) >= self.most or \
                self.now() - self._sent_at >= self.every_s:
            self.flush()

    def flush(self) -> None:
        if self._recaps or self._clearings:
            # The pieces stand where the typed fields would: the same JSON as encoding the
            # messages themselves (tests/market_emulator/test_recap_batcher.py checks it).
            self.pub.put(encode(RecapBatch(recaps=tuple(self._recaps),  # type: ignore[arg-type]
                                           clearings=tuple(self._clearings),  # type: ignore[arg-type]
                                           merit_order=self._merit)))
            self.sent += 1
        self._recaps, self._clearings, self._merit = [], [], None
        self._sent_at = self.now()
