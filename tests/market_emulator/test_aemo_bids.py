"""The feed's bids in AEMO's layout (BIDDAYOFFER_D, BIDPEROFFER_D): hand-made bids
written, read back by the project's MMS reader, and checked column by column against
AEMO's real May 2018 tables (tests/data/mmsdm_bids)."""

from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path

import pytest

from gateway.messages import BandBid, Bid
from market_emulator.aemo_bids import AemoBidWriter, BidUnits
from market_emulator.mms import read_report

REAL = Path(__file__).resolve().parents[1] / "data" / "mmsdm_bids"
UNITS = BidUnits("PMKRG1", "PMKRL1", "PRICEMKR")
GEN = (-1000.0, 0.0, 30.0, 50.0, 70.0, 90.0, 120.0, 300.0, 1000.0, 14000.0)
LOAD = (-500.0, -10.0, 0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 200.0, 300.0)


def band_bid(day: str, gen_mw, load_mw, reason: str = "", gen=GEN) -> Bid:
    z = (0.0,) * 10
    bands = BandBid(trading_day=day, generation_price_aud_per_mwh=gen,
                    generation_mw=tuple(gen_mw) + z[len(gen_mw):],
                    max_generation_mw=sum(gen_mw), load_price_aud_per_mwh=LOAD,
                    load_mw=tuple(load_mw) + z[len(load_mw):], max_load_mw=sum(load_mw),
                    rebid_reason=reason)
    return Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=0.0,
               power_mw=sum(gen_mw) - sum(load_mw), bands=bands)


def table(path: Path, key: str):
    r = read_report(path)
    (t,) = [t for t in r.tables if t.key == key]
    return r, t


def rows(t) -> list[dict[str, str]]:
    return [dict(zip(t.columns, r, strict=True)) for r in t.rows]


def write(tmp_path: Path, bids: list[tuple[Bid, datetime]], resolution_min: int = 30):
    w = AemoBidWriter(tmp_path, UNITS, max_power_mw=300.0, resolution_min=resolution_min)
    for bid, end in bids:
        w.add(bid, end, floor_aud_per_mwh=-1000.0, cap_aud_per_mwh=14200.0)
    return w, w.finish()


def test_a_trading_day_of_band_bids_in_aemos_tables(tmp_path) -> None:
    day = "2018-06-02"
    w, (days, pers) = write(tmp_path, [
        (band_bid(day, [100, 50], []), datetime(2018, 6, 2, 4, 30)),          # the day's first
        (band_bid(day, [100, 50], []), datetime(2018, 6, 2, 5, 0)),           # unchanged
        (band_bid(day, [], [300], "plan: charge"), datetime(2018, 6, 2, 5, 30)),  # rebid
        (band_bid("2018-06-03", [20], []), datetime(2018, 6, 3, 4, 30)),      # next day
    ])
    rep, t = table(days, "BID.BIDDAYOFFER_D")
    assert rep.complete and rep.problems == [] and t.version == 2
    d = rows(t)
    # Each unit: the day's offer, one rebid (availabilities changed), the next day's offer.
    assert [(r["DUID"], r["ENTRYTYPE"], r["OFFERDATE"]) for r in d] == [
        ("PMKRG1", "DAILY", "2018/06/02 04:00:00"), ("PMKRL1", "DAILY", "2018/06/02 04:00:00"),
        ("PMKRG1", "REBID", "2018/06/02 05:00:00"), ("PMKRL1", "REBID", "2018/06/02 05:00:00"),
        ("PMKRG1", "DAILY", "2018/06/03 04:00:00"), ("PMKRL1", "DAILY", "2018/06/03 04:00:00")]
    assert [float(d[0][f"PRICEBAND{i}"]) for i in range(1, 11)] == list(GEN)
    assert [float(d[1][f"PRICEBAND{i}"]) for i in range(1, 11)] == list(LOAD)
    assert d[2]["REBIDEXPLANATION"] == "0500 P plan: charge"
    assert {r["SETTLEMENTDATE"] for r in d[:4]} == {"2018/06/02 00:00:00"}
    assert {r["PARTICIPANTID"] for r in d} == {"PRICEMKR"}
    assert w.offers == 6 and w.price_changes == 0
    rep, t = table(pers, "BID.BIDPEROFFER_D")
    assert rep.complete and t.version == 2
    p = rows(t)
    assert len(p) == 4 * 2 * 6  # four intervals, two units, six dispatch intervals each
    gen = [r for r in p if r["DUID"] == "PMKRG1"]
    assert [r["INTERVAL_DATETIME"] for r in gen[:7]] == [
        f"2018/06/02 04:{m:02d}:00" for m in (5, 10, 15, 20, 25, 30, 35)]
    assert [r["PERIODID"] for r in gen[:7]] == ["1"] * 6 + ["2"]
    assert (gen[0]["MAXAVAIL"], gen[0]["BANDAVAIL1"], gen[0]["BANDAVAIL2"]) == ("150", "100", "50")
    assert gen[6]["OFFERDATE"] == "2018/06/02 04:00:00"  # the unchanged bid: the day's offer
    assert gen[12]["MAXAVAIL"] == "0" and gen[12]["OFFERDATE"] == "2018/06/02 05:00:00"
    load = [r for r in p if r["DUID"] == "PMKRL1"]
    assert load[12]["MAXAVAIL"] == "300" and load[12]["BANDAVAIL1"] == "300"
    assert gen[-1]["PERIODID"] == "1" and gen[-1]["SETTLEMENTDATE"] == "2018/06/03 00:00:00"


def test_a_pair_whose_prices_move_is_counted_as_a_rebid_the_nem_refuses(tmp_path) -> None:
    """A single pair is written as its one-band form; its band prices follow its price,
    so a second pair at another price in the same trading day changes the day's prices."""
    end = datetime(2018, 6, 2, 12, 0)
    pair = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=80.0, power_mw=120.0)
    other = Bid(agent_id="battery", interval_id=1, price_aud_per_mwh=95.0, power_mw=120.0)
    w, (days, _) = write(tmp_path, [(pair, end), (other, end.replace(minute=30))])
    d = rows(table(days, "BID.BIDDAYOFFER_D")[1])
    assert float(d[0]["PRICEBAND1"]) == 80.0 and float(d[2]["PRICEBAND1"]) == 95.0
    assert w.price_changes == 2  # both units' prices moved (the load side follows the pair)


def test_a_restarted_writer_continues_the_days_offers(tmp_path) -> None:
    """A resumed feed: the part files hold the offers in force, so the same bid after a
    restart is no new offer, and a row cut by a kill is dropped."""
    day = "2018-06-02"
    write(tmp_path, [(band_bid(day, [100], []), datetime(2018, 6, 2, 4, 30))])
    with (tmp_path / "aemo_bids" / "bidperoffer_d.part").open("a") as f:
        f.write("2018/06/02 00:00:00,PMKRG1,ENER")  # cut by a kill
    w, (days, pers) = write(tmp_path, [(band_bid(day, [100], []), datetime(2018, 6, 2, 5, 0)),
                                       (band_bid(day, [60], [], "less"), datetime(2018, 6, 2, 5, 30))])
    d = rows(table(days, "BID.BIDDAYOFFER_D")[1])
    assert [(r["DUID"], r["ENTRYTYPE"]) for r in d] == [
        ("PMKRG1", "DAILY"), ("PMKRL1", "DAILY"), ("PMKRG1", "REBID")]
    rep, t = table(pers, "BID.BIDPEROFFER_D")
    assert rep.complete and rep.problems == [] and len(t.rows) == 3 * 2 * 6


def test_five_minute_periods_after_five_minute_settlement(tmp_path) -> None:
    _, (_, pers) = write(tmp_path, [(band_bid("2021-10-01", [10], []),
                                     datetime(2021, 10, 1, 4, 10))], resolution_min=5)
    p = rows(table(pers, "BID.BIDPEROFFER_D")[1])
    assert [(r["PERIODID"], r["INTERVAL_DATETIME"]) for r in p] == [
        ("2", "2021/10/01 04:10:00")] * 2


def _form(value: str) -> str:
    if value == "":
        return "empty"
    if re.fullmatch(r"\d{4}/\d{2}/\d{2} \d{2}:\d{2}:\d{2}", value):
        return "time"
    if re.fullmatch(r"-?\d+(\.\d+)?", value):
        return "number"
    return "text"


@pytest.mark.parametrize("key, real", [
    ("BID.BIDDAYOFFER_D", "PUBLIC_DVD_BIDDAYOFFER_D_201805010000.zip"),
    ("BID.BIDPEROFFER_D", "PUBLIC_DVD_BIDPEROFFER_D_201805010000.zip")])
def test_column_by_column_as_aemos_real_tables(tmp_path, key, real) -> None:
    """Same table version, the same columns in the same order, and in each column values
    of a form the real ENERGY rows have (a time, a number, text, or empty)."""
    _, files = write(tmp_path, [(band_bid("2018-06-02", [100, 50], []), datetime(2018, 6, 2, 4, 30)),
                                (band_bid("2018-06-02", [], [30], "x"), datetime(2018, 6, 2, 5, 0))])
    ours = table(files[0] if "DAY" in key else files[1], key)[1]
    theirs = table(REAL / real, key)[1]
    assert (ours.version, ours.columns) == (theirs.version, theirs.columns)
    energy = [r for r in rows(theirs) if r["BIDTYPE"] == "ENERGY"]
    assert energy
    for column in theirs.columns:
        seen = {_form(r[column]) for r in energy}
        mine = {_form(r[column]) for r in rows(ours)}
        assert mine <= seen, (column, mine, seen)


def test_a_purchase_at_the_cap_is_written_in_the_tenth_band(tmp_path) -> None:
    """A pair at the cap (the ``floor`` offer pricing buys at the cap) has no band above
    it: its MW go in band 10 at the cap."""
    buy = Bid(agent_id="battery", interval_id=0, price_aud_per_mwh=14200.0, power_mw=-300.0)
    _, (days, pers) = write(tmp_path, [(buy, datetime(2018, 6, 2, 12, 0))])
    d = rows(table(days, "BID.BIDDAYOFFER_D")[1])
    load = next(r for r in d if r["DUID"] == "PMKRL1")
    assert float(load["PRICEBAND10"]) == 14200.0 and float(load["PRICEBAND9"]) == 14199.99
    p = next(r for r in rows(table(pers, "BID.BIDPEROFFER_D")[1]) if r["DUID"] == "PMKRL1")
    assert (p["BANDAVAIL10"], p["MAXAVAIL"]) == ("300", "300")


@pytest.mark.parametrize("part, line, says", [
    ("biddayoffer_d.part", "2018/06/02 00:00:00,PMKRG1,ENERGY\n", "3 fields, not 28"),
    ("bidperoffer_d.part", None, "'lots' is not a number"),
])
def test_a_forged_part_file_is_refused_with_where_and_what_to_do(tmp_path, part, line, says):
    """A resumed run reads the part files back: a row of the wrong width or a number that
    is not one is named (file, line) with how to go on, not a traceback."""
    from market_emulator.aemo_bids import AemoBidsError

    write(tmp_path, [(band_bid("2018-06-02", [100], []), datetime(2018, 6, 2, 4, 30))])
    path = tmp_path / "aemo_bids" / part
    if line is None:  # the first row's MAXAVAIL made absurd
        rows = path.read_text().splitlines(keepends=True)
        fields = rows[0].split(",")
        fields[7] = "lots"
        path.write_text(",".join(fields) + "".join(rows[1:]))
    else:
        path.write_text(path.read_text() + line)
    with pytest.raises(AemoBidsError, match=f"{part} line \\d+: {says}.*move OUT/aemo_bids away"):
        AemoBidWriter(tmp_path, UNITS, max_power_mw=300.0, resolution_min=30)
