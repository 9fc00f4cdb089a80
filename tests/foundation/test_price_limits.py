from __future__ import annotations

import numpy as np
import pytest

from foundation.price_limits import PriceLimits, PriceLimitsError, nem_price_limits


def test_cap_changes_on_1_july_2018_by_interval_start():
    limits = nem_price_limits()
    starts = np.array(["2018-06-30T23:30", "2018-07-01T00:00", "2018-06-01T04:00"],
                      dtype="datetime64[m]")
    assert limits.cap_for(starts).tolist() == [14200.0, 14500.0, 14200.0]
    assert limits.floor_for(starts).tolist() == [-1000.0, -1000.0, -1000.0]
    assert float(limits.cap_for(np.datetime64("2025-12-27T00:00"))) == 20300.0


def test_date_before_the_table_is_an_error():
    with pytest.raises(PriceLimitsError, match="no market price cap is known"):
        nem_price_limits().cap_for(np.datetime64("2010-01-01T00:00"))


def test_malformed_table_rejected(tmp_path):
    f = tmp_path / "limits.csv"
    f.write_text("effective_from,market_price_cap_aud_per_mwh,market_floor_aud_per_mwh\n"
                 "2018-07-01,14500,-1000\n2017-07-01,14200,-1000\n")
    with pytest.raises(PriceLimitsError, match="strictly increasing"):
        PriceLimits.from_csv(f)
    f.write_text("effective_from,market_price_cap_aud_per_mwh,market_floor_aud_per_mwh\n"
                 "2018-07-01,abc,-1000\n")
    with pytest.raises(PriceLimitsError, match="row 2"):
        PriceLimits.from_csv(f)
