"""The gap to the oracle by band of the no-battery price, spikes apart: hand-computed."""

from __future__ import annotations

import numpy as np
import pytest

from pricemaker.diagnostics import SPIKE_AUD_PER_MWH, band_names, gap_by_price_band, oracle_gap
from pricemaker.report import gap_table


def test_gap_by_band_by_hand() -> None:
    # Five intervals over half a day; prices in the bands < 0, 0-30, 90-300, >= 300, >= 300.
    price = np.array([-10.0, 20.0, 100.0, 300.0, 14_000.0])
    oracle = np.array([1.0, 2.0, 3.0, 40.0, 500.0])
    mine = np.array([0.0, 2.0, 5.0, 10.0, -20.0])
    got = gap_by_price_band(oracle, mine, price, days=0.5)
    assert list(got) == ["< 0", "0-30", "90-300", ">= 300"]  # empty bands left out
    assert got["< 0"] == {"intervals": 1, "oracle_aud_per_day": 2.0,
                          "controller_aud_per_day": 0.0, "gap_aud_per_day": 2.0}
    assert got["0-30"]["gap_aud_per_day"] == 0.0
    assert got["90-300"]["gap_aud_per_day"] == -4.0  # it earned more than the oracle there
    # $300 itself is a spike (the band's lower edge belongs to it).
    assert SPIKE_AUD_PER_MWH == 300.0 and band_names()[-1] == ">= 300"
    assert got[">= 300"] == {"intervals": 2, "oracle_aud_per_day": 1080.0,
                             "controller_aud_per_day": -20.0, "gap_aud_per_day": 1100.0}
    total = sum(g["gap_aud_per_day"] for g in got.values())
    assert total == pytest.approx((oracle - mine).sum() / 0.5)


def _rows(revenue: list[float], price: list[float]) -> list[dict[str, str]]:
    ends = ["2018-06-02T00:30:00", "2018-06-02T01:00:00", "2018-06-02T01:30:00",
            "2018-06-02T02:00:00"]
    return [{"interval_end": e, "revenue_aud": str(r), "no_battery_price_aud_per_mwh": str(p),
             "forecast_price_aud_per_mwh": "0"} for e, r, p in zip(ends, revenue, price,
                                                                   strict=True)]


def test_the_reports_table_puts_the_spikes_apart_and_adds_up() -> None:
    price = [50.0, 60.0, 400.0, -5.0]
    oracle = np.array([10.0, 10.0, 100.0, 5.0])
    runs = {"pair": _rows([10.0, 5.0, 0.0, 0.0], price),
            "curve": _rows([8.0, 8.0, 90.0, 5.0], price)}
    rows = oracle_gap(oracle, runs, interval_hours=6.0)  # four intervals: one day
    table = gap_table(rows, ["pair", "curve"])
    assert table[0] == ("| no-battery price ($/MWh) | intervals | oracle (AUD/day) | "
                        "pair loses | curve loses |")
    assert table[2:] == ["| < 0 | 1 | 5 | 5 | 0 |", "| 50-70 | 2 | 20 | 5 | 4 |",
                         "| **>= 300 (spikes)** | 1 | 100 | 100 | 10 |",
                         "| all | 4 | 125 | 110 | 14 |"]
    # Each controller's shares of its gap add up to one.
    for c in runs:
        share = sum(r["share_of_gap"] for r in rows
                    if r["controller"] == c and r["grouping"] == "price_band")
        assert share == pytest.approx(1.0)
