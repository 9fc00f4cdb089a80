"""AEMO's pre-dispatch reports on the feed (``feed.forecast: predispatch``): read by the
monthly table's reader, the emulator's gate rule, whole runs or none, a fallback that
says so; the feed's forecast is the emulator's, value for value, on the real rows."""

from __future__ import annotations

import io
import zipfile
from datetime import datetime, timedelta
from pathlib import Path

import msgspec
import numpy as np
import pandas as pd
import pytest

from foundation.config import load_config
from market_emulator.forecast import make_forecaster
from market_emulator.monthly import predispatch_runs, read_table, run_end_of_seqno
from market_emulator.predispatch import PredispatchBook, PredispatchForecaster, runs_of_file
from market_emulator.scenario import build_scenario
from market_emulator.shadow import ShadowMarket

REPO = Path(__file__).resolve().parents[2]
REPORTS = REPO / "tests" / "data" / "predispatch_reports"
MMSDM = REPO / "tests" / "data" / "mmsdm"
MONTH = REPO.parent / "shared" / "data" / "aemo" / "predispatch_2021_01"
HALF = timedelta(minutes=30)


def files(prefix: str = "PUBLIC_PREDISPATCHIS_") -> list[tuple[str, bytes]]:
    return [(p.name, p.read_bytes()) for p in sorted(REPORTS.iterdir())
            if p.name.startswith(prefix)]


def book_of(pairs, region: str = "SA1") -> PredispatchBook:
    book = PredispatchBook(region)
    for name, data in pairs:
        book.add_file(name, data)
    return book


def csv_of(data: bytes) -> tuple[str, str]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        name = z.namelist()[0]
        return name, z.read(name).decode()


def zipped(member: str, text: str) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr(member, text)
    return out.getvalue()


def test_the_run_id_gives_the_run_datetime_on_every_row() -> None:
    """PREDISPATCHSEQNO ``YYYYMMDDPP`` (period 01 ending 04:30 of the trading day) is the
    monthly table's PREDISPATCH_RUN_DATETIME on every row: the test rows, and every row
    of the month when the shared data is here."""
    tables = [read_table(MMSDM / "PUBLIC_DVD_PREDISPATCHPRICE_202101010000.parquet",
                         "PREDISPATCHPRICE")]
    month = MONTH / "PUBLIC_DVD_PREDISPATCHPRICE_202101010000.parquet"
    if month.exists():
        tables.append(read_table(month, "PREDISPATCHPRICE"))
    for t in tables:
        want = t.frame["PREDISPATCH_RUN_DATETIME"].to_numpy().astype("datetime64[s]")
        assert np.array_equal(run_end_of_seqno(t), want)
    bad = pd.DataFrame({"PREDISPATCHSEQNO": ["2021010749"]})
    from market_emulator.monthly import MonthlyTable, MonthlyTableError

    with pytest.raises(MonthlyTableError, match="row 1: PREDISPATCHSEQNO = '2021010749'"):
        run_end_of_seqno(MonthlyTable("PREDISPATCHPRICE", bad, {"name": "x"}))


def test_a_report_and_the_monthly_table_give_the_same_runs() -> None:
    """The same three SA1 runs, read from AEMO's monthly table (zipped MMS CSV, with
    PREDISPATCH_RUN_DATETIME) and from the PREDISPATCHIS reports (without it): equal."""
    monthly = predispatch_runs(read_table(MMSDM / "PUBLIC_DVD_PREDISPATCHPRICE_202101010000.zip",
                                          "PREDISPATCHPRICE"))
    monthly = monthly[monthly["region"] == "SA1"]
    runs = set(monthly["run_end"])
    assert len(runs) == 3
    got = pd.concat([r.rows for n, d in files() if (r := runs_of_file(n, d, "SA1")).rows
                     is not None], ignore_index=True)
    got = got[got["run_end"].isin(runs)].reset_index(drop=True)
    want = monthly[["run_end", "published", "period_end", "rrp_aud_per_mwh"]]
    pd.testing.assert_frame_equal(got, want.reset_index(drop=True), check_dtype=False)


def feed_forecasts(config, book: PredispatchBook, first_end: datetime, n: int):
    """MarketState forecasts of intervals 1..n as the feed makes them (interval 0 observed
    only), the realised TRADINGIS prices observed as they come."""
    from market_emulator.feed import intervals_of_file

    market = ShadowMarket(config, market_id="m", agent_id="a", epoch="e")
    prices = {}
    for name, data in files("PUBLIC_TRADINGIS_"):
        for it in intervals_of_file(name, data, config.data.region, 30, market.limits,
                                    demand_of_price=market.demand).items:
            prices[it.interval_end] = it
    fc = market.forecaster(first_end, book)
    out = []
    for t in range(n + 1):
        end = first_end + t * HALF
        if t:
            st, _ = market.open(t, end, fc)
            out.append(st)
        fc.observe(t, prices[end].price_aud_per_mwh, prices[end].demand_mw)
    return out, prices, fc


@pytest.mark.parametrize("region", ["SA1", "NSW1"])
def test_the_feeds_forecast_is_the_emulators(region) -> None:
    """The history-anchored market on January 2021 (``mpc.forecast: predispatch`` from
    the shipped monthly table) and the feed on the PREDISPATCHIS reports written from the
    same rows: every interval's price and demand forecast, its length (the run's periods
    left, up to the horizon) and the realised price are equal, to the last digit."""
    base = load_config(REPO / "configs" / "history-2021-01.yaml")
    cfg = msgspec.structs.replace(
        base, data=msgspec.structs.replace(base.data, region=region,
                                           start=datetime(2021, 1, 8, 0, 30),
                                           end=datetime(2021, 1, 8, 12, 0)),
        feed=msgspec.structs.replace(base.feed, forecast="predispatch", demand="shape"))
    sc = build_scenario(cfg)
    n = sc.n_intervals
    assert n == 24
    states, prices, fc = feed_forecasts(cfg, book_of(files(), region),
                                        datetime(2021, 1, 8, 0, 0), n)
    for i, st in enumerate(states):
        row = sc.price_forecast_aud_per_mwh[i]
        k = int(np.isfinite(row).sum())
        assert 0 < k <= cfg.mpc.horizon
        assert st.forecast_source == "predispatch"
        assert st.price_forecast_aud_per_mwh == tuple(row[:k].tolist())
        assert st.demand_forecast_mw == tuple(sc.demand_forecast_mw[i][:k].tolist())
        end = datetime.fromisoformat(st.interval_end)
        assert prices[end].price_aud_per_mwh == sc.historical_rrp_aud_per_mwh[i]
    assert fc.fallbacks == 0


def test_no_run_published_after_the_gate_changes_a_forecast() -> None:
    """At each gate the forecast from every run equals the one from the runs published by
    then (a run published at the gate itself counts); a forged run published a second
    after the gate, ten times dearer, moves nothing."""
    all_runs = files()
    book = book_of(all_runs)
    for gate in (datetime(2021, 1, 8, 0, 0) + k * HALF for k in range(24)):
        got = book.forecast_for(gate, gate + HALF, 48, max_age=timedelta(hours=2))
        by_then = book_of([(n, d) for n, d in all_runs
                           if datetime.strptime(n.split("_")[3][:14], "%Y%m%d%H%M%S") <= gate])
        want = by_then.forecast_for(gate, gate + HALF, 48, max_age=timedelta(hours=2))
        assert np.array_equal(got[0], want[0]) and got[1] == want[1]
        assert want[1] == np.datetime64(gate, "s")  # the run whose first period ends at the gate
    name, data = next((n, d) for n, d in all_runs if "_202101080330_" in n)
    member, text = csv_of(data)
    pub = pd.Timestamp(book.runs[np.datetime64("2021-01-08T03:30", "s")][0])
    rows = [line.split(",") for line in text.replace(
        f'"{pub:%Y/%m/%d %H:%M:%S}"', '"2021/01/08 02:30:01"').splitlines()]
    for r in rows:
        if r[0] == "D":  # ten times dearer
            r[9] = str(float(r[9]) * 10)
    forged = "\n".join(",".join(r) for r in rows) + "\n"
    early = book_of([(n, d) for n, d in all_runs if "_202101080330_" not in n])
    at = datetime(2021, 1, 8, 2, 30)
    age = timedelta(hours=2)
    before = early.forecast_for(at, datetime(2021, 1, 8, 3, 0), 48, max_age=age)
    early.add_file("PUBLIC_PREDISPATCHIS_202101080330_forged.zip", zipped(member, forged))
    assert not early.files_rejected
    after = early.forecast_for(at, datetime(2021, 1, 8, 3, 0), 48, max_age=age)
    assert np.array_equal(before[0], after[0]) and before[1] == after[1]
    # A second later it is published, and counts.
    later = early.forecast_for(at + timedelta(seconds=1), datetime(2021, 1, 8, 3, 30), 48,
                               max_age=age)
    real = book.runs[np.datetime64("2021-01-08T03:30", "s")][2]
    assert later[1] == np.datetime64("2021-01-08T03:30", "s")
    np.testing.assert_allclose(later[0], 10 * real[:48], rtol=1e-12)


def test_a_missing_run_uses_the_last_one_then_falls_back_and_says_so() -> None:
    """Runs ending 03:00, 03:30 and 04:00 missing: the gate at 03:00 and 03:30 take the run
    ending 02:30 (88 minutes old at 03:30), the gate at 04:00 finds it 118 minutes old
    (over ``feed.predispatch_max_age_min`` 90) and publishes the fallback forecaster's,
    saying so in ``forecast_source`` and the counts; the next run is used as it comes."""
    gone = ("_202101080300_", "_202101080330_", "_202101080400_")
    book = book_of([(n, d) for n, d in files() if not any(g in n for g in gone)])
    cfg = load_config(REPO / "configs" / "history-2021-01.yaml")
    cfg = msgspec.structs.replace(cfg, feed=msgspec.structs.replace(
        cfg.feed, forecast="predispatch", demand="shape"))
    states, _, fc = feed_forecasts(cfg, book, datetime(2021, 1, 8, 0, 0), 12)
    src = {st.interval_end: st.forecast_source for st in states}
    assert src["2021-01-08T03:30:00"] == src["2021-01-08T04:00:00"] == "predispatch"
    assert src["2021-01-08T04:30:00"] == "seasonal_day+persistence (no pre-dispatch run)"
    assert src["2021-01-08T05:00:00"] == "predispatch"
    assert fc.fallbacks == 1 and "118 minutes old" in fc.fallback_reasons[0]
    assert fc.fallback_reasons[0].startswith("2021-01-08T04:30:00: ")
    fig = fc.figures()
    assert fig["fallback_intervals"] == 1 and fig["runs"] == 22 and fig["fallback"] == \
        "seasonal_day"
    # The run ending 02:30 at the gate 03:30: its periods from 04:00 on.
    st = next(s for s in states if s.interval_end == "2021-01-08T04:00:00")
    run = book.runs[np.datetime64("2021-01-08T02:30", "s")]
    j = int(np.searchsorted(run[1], np.datetime64("2021-01-08T04:00", "s")))
    assert st.price_forecast_aud_per_mwh == tuple(run[2][j:j + 48].tolist())


def with_rrp(lines: list[str], row: int, rrp: str) -> str:
    """The report's text with line ``row``'s RRP (its tenth cell) replaced by ``rrp``."""
    out = list(lines)
    cells = out[row].split(",")
    cells[9] = rrp
    out[row] = ",".join(cells)
    return "\n".join(out) + "\n"


def test_every_bad_file_is_rejected_with_its_reason_and_gives_no_run() -> None:
    """A file cut short, a row that does not parse, a run missing a period, a file with
    no REGION_PRICES, a region absent: each rejected with its reason, nothing of it used;
    the same run twice is counted, and named when its prices differ."""
    name, data = files()[0]
    member, text = csv_of(data)
    lines = text.splitlines()
    book = PredispatchBook("SA1")
    cut = book.add_file("cut.zip", zipped(member, "\n".join(lines[:-5]) + "\n"))
    assert cut.truncated and "truncated" in book.files_rejected["cut.zip"]
    d = [i for i, x in enumerate(lines) if x.startswith("D,") and ",SA1," in x]
    book.add_file("bad.zip", zipped(member, with_rrp(lines, d[3], "abc")))
    assert "is not a finite number" in book.files_rejected["bad.zip"]
    assert "whole or not at all" in book.files_rejected["bad.zip"]
    hole = [x for i, x in enumerate(lines) if i != d[5]]
    hole[-1] = f'C,"END OF REPORT",{len(hole)}'
    book.add_file("hole.zip", zipped(member, "\n".join(hole) + "\n"))
    assert "30 minutes apart" in book.files_rejected["hole.zip"]
    tname, tdata = files("PUBLIC_TRADINGIS_")[0]
    book.add_file(tname, tdata)
    assert "no table PREDISPATCH.REGION_PRICES" in book.files_rejected[tname]
    nowhere = PredispatchBook("XX1")
    nowhere.add_file(name, data)
    assert "no XX1 pre-dispatch row" in nowhere.files_rejected[name]
    assert book.runs == {} and book.files_read == 4
    book.add_file(name, data)
    book.add_file(name.replace(".zip", "_again.zip"), data)
    assert len(book.runs) == 1 and book.duplicate_runs == 1 and not book.conflicts
    book.add_file("dearer.zip", zipped(member, with_rrp(lines, d[0], "999")))
    # A price beyond the cap in force (a forged run): rejected whole, with its reason.
    from market_emulator.shadow import ShadowMarket

    market = ShadowMarket(load_config(REPO / "configs" / "history-2021-01.yaml"),
                          market_id="m", agent_id="a", epoch="e")
    capped = PredispatchBook("SA1", limits=market.limits)
    capped.add_file("absurd.zip", zipped(member, with_rrp(lines, d[2], "1e9")))
    assert "RRP 1000000000.0 $/MWh" in capped.files_rejected["absurd.zip"]
    assert "outside the floor and cap in force [-1000.0, 15000.0]" in \
        capped.files_rejected["absurd.zip"] and capped.runs == {}
    capped.add_file(name, data)
    assert len(capped.runs) == 1  # the real run is within them
    assert book.duplicate_runs == 2 and len(book.conflicts) == 1
    assert book.conflicts[0].startswith("run ending 2021-01-08T00:00:00: " + name)
    assert "dearer.zip's (published 2021-01-07T23:31:27) not" in book.conflicts[0]


def test_the_config_refuses_what_the_feed_cannot_do() -> None:
    """Pre-dispatch forecasts half-hours: a five-minute feed on it is refused at load."""
    with pytest.raises(Exception, match="feed.forecast: predispatch forecasts half-hours"):
        load_config(REPO / "configs" / "nemweb-sa1-5min.yaml", feed={"forecast": "predispatch"})


def test_the_fallback_learns_from_the_stream_while_runs_come() -> None:
    """The fallback forecaster observes every interval, so the day it is needed it has
    the day before: its forecast then is the seasonal one of the stream, not persistence."""
    fallback = make_forecaster("seasonal_day", 48)
    first = datetime(2021, 1, 8, 0, 0)
    fc = PredispatchForecaster(PredispatchBook("SA1"), fallback, end_of=lambda t: first + t * HALF,
                               step=HALF, max_age=timedelta(minutes=90))
    for t in range(48):
        fc.observe(t, float(t), 100.0 + t)
    price, demand, how = fc.forecast(48, 4)
    assert how == "seasonal_day (no pre-dispatch run)"
    assert price.tolist() == [0.0, 1.0, 2.0, 3.0] and demand.tolist() == [100, 101, 102, 103]
    assert fc.fallback_reasons == ["2021-01-09T00:00:00: no pre-dispatch run received yet"]
