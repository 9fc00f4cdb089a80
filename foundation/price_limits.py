"""The market price cap and floor in force on a date, from a table kept as data.

The table (``data/nem_price_limits.csv``) lists each change with the date it takes
effect. A value applies to every trading interval that *starts* on or after that date
(NEM time): the interval ending 2018-07-01 00:00 started on 30 June and is under the
2017-18 cap, the one ending 00:30 is under the 2018-19 cap.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["PriceLimits", "PriceLimitsError", "nem_price_limits"]


class PriceLimitsError(ValueError):
    """A date outside the table, or a malformed table."""


@dataclass(frozen=True)
class PriceLimits:
    """A step table of (effective from, market price cap, market floor)."""

    effective_from: np.ndarray
    """``datetime64[m]`` dates (midnight, NEM time), strictly increasing."""
    cap_aud_per_mwh: np.ndarray
    floor_aud_per_mwh: np.ndarray

    @classmethod
    def from_csv(cls, path: str | Path) -> PriceLimits:
        text = Path(path).read_text()
        rows = [line for line in text.splitlines() if line and not line.startswith("#")]
        reader = csv.DictReader(rows)
        dates, caps, floors = [], [], []
        for i, row in enumerate(reader, start=2):
            try:
                dates.append(np.datetime64(row["effective_from"], "m"))
                caps.append(float(row["market_price_cap_aud_per_mwh"]))
                floors.append(float(row["market_floor_aud_per_mwh"]))
            except (KeyError, ValueError, TypeError) as exc:
                raise PriceLimitsError(f"{path}: row {i} is malformed: {row} ({exc})") from exc
        eff = np.array(dates, dtype="datetime64[m]")
        if len(eff) == 0 or np.any(np.diff(eff) <= np.timedelta64(0, "m")):
            raise PriceLimitsError(f"{path}: effective_from dates must be strictly increasing")
        cap = np.array(caps)
        floor = np.array(floors)
        if np.any(floor >= cap):
            raise PriceLimitsError(f"{path}: every floor must be below its cap")
        return cls(eff, cap, floor)

    def _index(self, interval_start: np.ndarray) -> np.ndarray:
        starts = np.asarray(interval_start, dtype="datetime64[m]")
        idx = np.searchsorted(self.effective_from, starts, side="right") - 1
        if np.any(idx < 0):
            first = starts[idx < 0].min() if starts.ndim else starts
            raise PriceLimitsError(
                f"no market price cap is known for {first}: the table starts "
                f"{self.effective_from[0]}"
            )
        return idx

    def cap_for(self, interval_start: np.ndarray | np.datetime64) -> np.ndarray:
        """Market price cap ($/MWh) for intervals starting at ``interval_start``."""
        return self.cap_aud_per_mwh[self._index(interval_start)]

    def floor_for(self, interval_start: np.ndarray | np.datetime64) -> np.ndarray:
        """Market floor price ($/MWh) for intervals starting at ``interval_start``."""
        return self.floor_aud_per_mwh[self._index(interval_start)]


def nem_price_limits() -> PriceLimits:
    """The NEM's table, shipped with the package."""
    path = resources.files("foundation") / "data" / "nem_price_limits.csv"
    with resources.as_file(path) as p:
        return PriceLimits.from_csv(p)
