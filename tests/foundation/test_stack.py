"""The other players from the real fleet, and against history."""

from __future__ import annotations

import csv
from pathlib import Path

import msgspec
import pytest

from foundation.config import ConfigError, FleetConfig, FleetRule, load_config
from foundation.stack import FleetError, fleet_stack, shipped_fleet_path

REPO = Path(__file__).resolve().parents[2]


def test_stack_is_the_regions_units_times_availability_in_bands():
    cfg = FleetConfig(rules=(FleetRule(fuel="wind", availability=0.5, bands=((1.0, -40.0),)),
                             FleetRule(fuel="natural gas", bands=((0.25, 90.0), (0.75, 300.0)))))
    st = fleet_stack(cfg, "SA1")
    rows = [r for r in csv.DictReader(shipped_fleet_path().read_text(encoding="utf-8-sig")
                                      .splitlines())
            if r["Region"] == "SA1" and r["Dispatch Type"] == "Generator"]

    def cap(pred) -> float:
        total = 0.0
        for r in rows:
            if "battery" in r["Technology Type - Descriptor"].lower():
                continue  # storage is not a generator of the stack
            try:
                if pred(r["Fuel Source - Descriptor"].lower()):
                    total += float(r["Reg Cap (MW)"])
            except ValueError:
                pass
        return total

    wind, gas = cap(lambda f: "wind" in f), cap(lambda f: "natural gas" in f)
    assert wind > 1000 and gas > 1000  # SA1 2018: ~1.8 GW of wind, ~2.8 GW of gas
    assert st.offer_mw[st.offer_price_aud_per_mwh == -40.0].sum() == pytest.approx(0.5 * wind)
    assert st.offer_mw[st.offer_price_aud_per_mwh == 90.0].sum() == pytest.approx(0.25 * gas)
    assert st.offer_mw[st.offer_price_aud_per_mwh == 300.0].sum() == pytest.approx(0.75 * gas)
    assert st.unmatched and all("wind" not in u[1].lower() for u in st.unmatched)
    assert st.rows_rejected  # units listed with a "-" capacity: rejected with the reason
    assert all("not a number" in reason for _, reason in st.rows_rejected)


def test_band_shares_must_sum_to_one_and_fleet_needs_rules(tmp_path):
    with pytest.raises(msgspec.ValidationError, match="sum to"):
        msgspec.convert({"fuel": "wind", "bands": [[0.5, 10]]}, FleetRule)
    cfg = msgspec.yaml.decode((REPO / "configs" / "fleet.yaml").read_bytes())
    del cfg["market"]["fleet"]
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(msgspec.yaml.encode(cfg))
    with pytest.raises(ConfigError, match="fleet is missing"):
        load_config(bad)


def test_a_list_without_the_columns_is_refused(tmp_path):
    f = tmp_path / "gens.csv"
    f.write_text("Region,DUID\nSA1,X\n")
    with pytest.raises(FleetError, match="missing columns"):
        fleet_stack(FleetConfig(rules=(FleetRule(fuel="wind", bands=((1.0, 0.0),)),),
                                file=str(f)), "SA1")


def test_fleet_prices_are_closer_to_history_where_the_paper_stack_cannot_serve():
    from pricemaker.players import against_history

    fleet = load_config(REPO / "configs" / "fleet.yaml")
    paper = load_config(REPO / "configs" / "paper.yaml")

    def in_region(cfg, region):
        return msgspec.structs.replace(cfg, data=msgspec.structs.replace(cfg.data, region=region))

    f = against_history(in_region(fleet, "NSW1"))
    p = against_history(in_region(paper, "NSW1"))
    assert p["unserved_share"] == 1.0  # 2.7 GW of offers against NSW's 6-12 GW
    assert f["unserved_share"] == 0.0
    assert f["median_abs_error_aud_per_mwh"] < 30 < p["median_abs_error_aud_per_mwh"]
    assert 0.0 <= f["share_within_10_aud_per_mwh"] <= 1.0 and -1 <= f["correlation"] <= 1
