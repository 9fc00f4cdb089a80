"""The feed adapter with real processes: the bidder, unchanged, against real AEMO reports
replayed from a directory and served by a real HTTP server on loopback in NEMWEB's
layout (that fails, stalls and truncates), a restart, and DISPATCHIS."""

from __future__ import annotations

import csv
import json
import time
from datetime import datetime
from pathlib import Path

import msgspec
import numpy as np
import pytest

from gateway.keys import Keys
from gateway.messages import Clearing, MarketState
from gateway.session import ZenohConfig, free_tcp_port, open_session
from market_emulator.feed import intervals_of_report
from market_emulator.mms import read_report
from tests.market_emulator.nemweb_server import NemwebServer
from tests.market_emulator.test_nemweb import DAYS, DIS, PP, REPORTS, dispatchis_zip
from tests.services.helpers import (
    Observer,
    drain,
    start,
    wait_for,
    wait_market,
    write_config,
)
from viewer.readback import read_recording

K = Keys()
PER_DAY = 48  # the paper's 30-minute intervals (TREGION)


def feed_config(tmp_path: Path, *, clock: dict | None = None, feed: dict | None = None,
                resolution_min: int = 30) -> Path:
    path = write_config(tmp_path, clock=clock, resolution_min=resolution_min)
    cfg = msgspec.yaml.decode(path.read_bytes())
    cfg["feed"] = {"timeout_s": 0.5, "attempts": 4, "backoff_s": 0.05, **(feed or {})}
    path.write_bytes(msgspec.yaml.encode(cfg))
    return path


def rows(out: Path) -> list[dict[str, str]]:
    p = out / "intervals.csv"
    if not p.exists():
        return []
    with p.open(newline="") as f:
        return list(csv.DictReader(f))


def real_prices(names: list[str]) -> dict[str, float]:
    out = {}
    for n in names:
        items, _ = intervals_of_report(read_report(REPORTS / n), "SA1", 30)
        out.update({i.interval_end.isoformat(): i.price_aud_per_mwh for i in items})
    return out


def check_accounting(out: Path, names: list[str], load_rule: str = "add_to_demand"
                     ) -> list[dict[str, str]]:
    """Every row: the published price, the price-taker rule (a charge under the paper's
    ``add_to_demand``, the test configs', is served whatever its bid price, as in the
    emulator), revenue = price x MW x h."""
    table = rows(out)
    prices = real_prices(names)
    for r in table:
        price = float(r["price_aud_per_mwh"])
        assert price == prices[r["interval_end"]]
        mw = float(r["shadow_dispatched_power_mw"])
        if mw > 0:
            assert float(r["bid_price_aud_per_mwh"]) <= price
        elif mw < 0 and load_rule == "demand_bid":
            assert price <= float(r["bid_price_aud_per_mwh"])
        assert float(r["shadow_revenue_aud"]) == float(
            r["shadow_settlement_price_aud_per_mwh"]) * mw * 0.5
        assert -1e-6 <= float(r["soe_mwh"]) <= 1029.0 + 1e-6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["shadow_revenue_aud"] == pytest.approx(
        sum(float(r["shadow_revenue_aud"]) for r in table), rel=1e-12)
    assert "SHADOW" in summary["accounting"]
    return table


def test_replay_a_directory_with_the_bidder_unchanged(tmp_path) -> None:
    src = tmp_path / "reports"
    src.mkdir()
    for n in DAYS:
        (src / n).write_bytes((REPORTS / n).read_bytes())
    cfg = feed_config(tmp_path)
    ep, view_ep = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    out = tmp_path / "feed"
    ready = tmp_path / "view-ready"
    # The live view watches the feed as it would the emulator.
    view = start("view", tmp_path, "view", "--config", str(cfg), "--listen", view_ep,
                 "--rerun", "save", str(tmp_path / "feed.rrd"), "--ready-file", str(ready),
                 "--exit-on-finish")
    wait_for(ready.exists, 60, "the view")
    with open_session(ZenohConfig(connect=(ep,))) as session:
        obs = Observer(session)
        states = obs.watch(K.state, MarketState)
        feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", str(src),
                     "--out", str(out), "--listen", ep, "--connect", view_ep)
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--connect", view_ep, "--exit-on-finish")
        try:
            assert feed.wait(180) == 0, feed.output()[-3000:]
            assert bidder.wait(30) == 0, bidder.output()[-3000:]
            assert view.wait(60) == 0, view.output()[-3000:]
        finally:
            for p in (feed, bidder, view):
                p.stop()
        seen = drain(states)
    table = check_accounting(out, DAYS)
    n = PER_DAY * len(DAYS) - 1  # the first interval is observed only: no history to forecast
    assert [int(r["interval_id"]) for r in table] == list(range(1, n + 1))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intervals"] == n and summary["bids"] == n  # the bidder bid every interval
    assert summary["service"]["bids_rejected"] == {}
    assert summary["feed"]["duplicates"] == 0 and summary["feed"]["gaps"] == []
    assert sum(float(r["shadow_dispatched_power_mw"]) != 0 for r in table) > 10
    # A day of history covers the whole horizon only from the second day on.
    how = [r["forecast_source"] for r in table]
    assert how[0] == "seasonal_day+persistence" and how[-1] == "seasonal_day"
    assert seen and {s.forecast_source for s in seen} <= set(how)
    assert all(len(s.price_forecast_aud_per_mwh) == 48 for s in seen)
    rec = read_recording(tmp_path / "feed.rrd")
    # Every interval's real price (the observed first one too) and every bid.
    np.testing.assert_array_equal(rec.intervals[f"{K.clearing}/clearing_price_aud_per_mwh"],
                                  np.arange(n + 1))
    assert rec.rows[f"{K.bid('battery')}/power_mw"] == n
    assert rec.scalars[f"{K.dispatch('battery')}/cumulative_revenue_aud/running"][-1] == \
        pytest.approx(summary["shadow_revenue_aud"], rel=1e-9)


def test_live_against_a_nemweb_server_that_fails_stalls_and_truncates(tmp_path) -> None:
    cfg = feed_config(tmp_path, feed={"report": "PUBLIC_PRICES_"})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "feed"
    with NemwebServer() as server:
        server.publish(PP, DAYS[0], (REPORTS / DAYS[0]).read_bytes())
        f = server.faults
        f.fail[DAYS[1]], f.stall[DAYS[1]], f.stall_s = 2, 1, 1.5
        f.truncate[DAYS[2]], f.short_zip[DAYS[2]] = 1, 1
        f.listing_fail = 1
        n = PER_DAY * len(DAYS) - 1
        feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", server.url,
                     "--out", str(out), "--listen", ep, "--backfill", "10", "--poll-s", "0.2",
                     "--max-intervals", str(n))
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--exit-on-finish")
        try:
            # Each day's report is published only once the previous day has been bid on.
            for day in DAYS[1:]:
                wait_for(lambda: len(rows(out)) >= PER_DAY - 1, 120, "the first day settled")
                time.sleep(0.5)  # the adapter now waits at the live edge for the next report
                server.publish(PP, day, (REPORTS / day).read_bytes())
            assert feed.wait(180) == 0, feed.output()[-3000:]
            assert bidder.wait(30) == 0, bidder.output()[-3000:]
        finally:
            feed.stop()
            bidder.stop()
    table = check_accounting(out, DAYS)
    assert [int(r["interval_id"]) for r in table] == list(range(1, n + 1))
    errors = json.loads((out / "summary.json").read_text())["feed"]["source_errors"]["errors"]
    assert errors == {"http_503": 3, "timeout": 1, "truncated": 1, "bad_zip": 1}
    assert sum(1 for r in server.requests if r.endswith(DAYS[0])) == 1  # downloaded once


def test_a_restarted_adapter_never_publishes_an_interval_twice(tmp_path) -> None:
    src = tmp_path / "reports"
    src.mkdir()
    for n in DAYS[:2]:
        (src / n).write_bytes((REPORTS / n).read_bytes())
    # Real time at 1/30000 of a 30-minute interval: ~60 ms a gate, ~6 s for the two days.
    # Persistence: each forecast is the price before it, also right after the restart.
    cfg = feed_config(tmp_path, clock={"mode": "realtime", "speed": 30000.0},
                      feed={"forecast": "persistence"})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "feed"
    with open_session(ZenohConfig(connect=(ep,))) as session:
        obs = Observer(session)
        clearings = obs.watch(K.clearing, Clearing)
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--exit-on-finish")
        first = start("feed1", tmp_path, "feed", "--config", str(cfg), "--source", str(src),
                      "--out", str(out), "--listen", ep)
        try:
            wait_for(lambda: len(rows(out)) >= 30, 120, "30 intervals settled")
            first.kill9()
            done_before = len(rows(out))
            second = start("feed2", tmp_path, "feed", "--config", str(cfg), "--source",
                           str(src), "--out", str(out), "--listen", ep)
            assert second.wait(180) == 0, second.output()[-3000:]
            assert bidder.wait(30) == 0, bidder.output()[-3000:]
        finally:
            for p in (bidder, first):
                p.stop()
        seen = [c.interval_end for c in drain(clearings)]
    table = rows(out)
    ends = [r["interval_end"] for r in table]
    assert len(ends) == len(set(ends)) == 2 * PER_DAY - 1  # every interval once, none lost
    assert [int(r["interval_id"]) for r in table] == list(range(1, 2 * PER_DAY))
    assert len(seen) == len(set(seen))  # no Clearing published twice either
    summary = json.loads((out / "summary.json").read_text())
    assert summary["feed"]["resumed_from"] == ends[done_before - 1]
    assert summary["intervals"] == len(table)  # the whole file, not the second process's part
    check_accounting(out, DAYS[:2])
    assert {r["forecast_source"] for r in table} == {"persistence"}
    first_price = real_prices(DAYS[:1])  # the observed-only first interval's price
    before = [min(first_price.items())[1]] + [float(r["price_aud_per_mwh"]) for r in table[:-1]]
    assert [float(r["forecast_price_aud_per_mwh"]) for r in table] == before


def test_dispatchis_from_nemweb_reaches_the_market_keys(tmp_path) -> None:
    cfg = feed_config(tmp_path, resolution_min=5, clock={"start_timeout_s": 0})  # no bidder
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    name, data = dispatchis_zip()
    expected, _ = intervals_of_report(read_report(
        REPORTS / "PUBLIC_DISPATCHIS_202512270005_0000000495867501.CSV"), "SA1", 5)
    with NemwebServer() as server, open_session(ZenohConfig(connect=(ep,))) as session:
        obs = Observer(session)
        clearings = obs.watch(K.clearing, Clearing)
        feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", server.url,
                     "--out", str(tmp_path / "feed"), "--listen", ep, "--poll-s", "0.2")
        try:
            wait_market(session)  # connected: now AEMO "publishes" the report
            server.publish(DIS, name, data)
            got = wait_for(lambda: drain(clearings), 60, "the interval's clearing")
        finally:
            feed.stop()
    c = got[0]
    assert (c.interval_end, c.clearing_price_aud_per_mwh, c.demand_mw) == (
        "2025-12-27T00:05:00", expected[0].price_aud_per_mwh, expected[0].demand_mw)


def test_a_missing_day_is_a_reported_gap_never_filled(tmp_path) -> None:
    src = tmp_path / "reports"
    src.mkdir()
    for n in (DAYS[0], DAYS[2]):  # the middle day never arrives
        (src / n).write_bytes((REPORTS / n).read_bytes())
    cfg = feed_config(tmp_path)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "feed"
    feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", str(src),
                 "--out", str(out), "--listen", ep)
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                   "--exit-on-finish")
    try:
        assert feed.wait(180) == 0, feed.output()[-3000:]
        assert bidder.wait(30) == 0, bidder.output()[-3000:]
    finally:
        feed.stop()
        bidder.stop()
    table = check_accounting(out, [DAYS[0], DAYS[2]])  # every price is a real one
    ids = [int(r["interval_id"]) for r in table]
    assert ids == list(range(1, PER_DAY)) + list(range(2 * PER_DAY, 3 * PER_DAY))
    summary = json.loads((out / "summary.json").read_text())
    gaps = summary["feed"]["gaps"]
    assert len(gaps) == 1 and gaps[0]["missing_intervals"] == PER_DAY
    assert summary["feed"]["filled_intervals"] == 0


def test_todays_reports_of_other_kinds_are_counted_and_named(tmp_path) -> None:
    """Real 2024 NEMWEB files the adapter does not take (TradingIS without demand, IRSR,
    rooftop PV, network outages) replayed with a 2024 DISPATCH report: the summary used to
    say 0 rejected; now each file is a rejection with its name and reason, and the
    DISPATCH report's interval is read."""
    from tests.market_emulator.test_feed_reports import (
        DISPATCH,
        IRSR,
        NETWORK,
        ROOFTOP,
        TRADINGIS,
    )

    src = tmp_path / "reports"
    src.mkdir()
    for n in (TRADINGIS, IRSR, ROOFTOP, NETWORK, DISPATCH):
        (src / n).write_bytes((REPORTS / n).read_bytes())
    cfg = feed_config(tmp_path, resolution_min=5, clock={"start_timeout_s": 0})
    out = tmp_path / "feed"
    feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", str(src),
                 "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}")
    assert feed.wait(120) == 0, feed.output()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    f = summary["feed"]
    assert f["files_read"] == 5
    assert sorted(f["files_rejected"]) == sorted((TRADINGIS, IRSR, ROOFTOP, NETWORK))
    assert "no regional demand" in f["files_rejected"][TRADINGIS]
    assert all("no table this adapter reads" in f["files_rejected"][n]
               for n in (IRSR, ROOFTOP, NETWORK))
    assert f["rows_rejected"] == {"file": 4}
    assert summary["observed_only_intervals"] == 1  # the DISPATCH report's interval


def test_a_row_written_before_the_state_was_saved_counts_as_settled(tmp_path) -> None:
    """The window a kill -9 can hit (seen once in a loaded test run): an interval's row is
    in intervals.csv but the state file still names the interval before. On restart the
    row is taken as settled (state of energy, revenue, counts), so the interval is not
    published or written again; a row cut short by the kill is removed."""
    from market_emulator.feed_service import FeedService
    from market_emulator.shadow import COLUMNS

    path = tmp_path / "intervals.csv"

    def row(i: int, end: str, soe: float, revenue: float, mw: float) -> dict:
        r = dict.fromkeys(COLUMNS, "")
        r.update(interval_id=i, interval_end=end, soe_mwh=soe, shadow_revenue_aud=revenue,
                 shadow_dispatched_power_mw=mw, bid_price_aud_per_mwh=55.5)
        return r

    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerow(row(1, "2024-06-01T04:05:00", 10.0, 100.0, 120.0))
        w.writerow(row(2, "2024-06-01T04:10:00", 0.1 + 0.2, -12.5, -60.0))  # not in the state
    with path.open("a") as f:
        f.write("3,2024-06-01T04:15:00,55.1")  # cut by the kill
    state = {"first_end": "2024-06-01T04:05:00", "last_end": "2024-06-01T04:05:00",
             "soe_mwh": 10.0, "shadow_revenue_aud": 100.0, "intervals": 1, "cleared": 1,
             "bids": 1}
    got = FeedService._reconcile(state, path)
    assert got == {**state, "last_end": "2024-06-01T04:10:00", "soe_mwh": 0.1 + 0.2,
                   "shadow_revenue_aud": 87.5, "intervals": 2, "cleared": 2, "bids": 2}
    assert path.read_text().splitlines()[-1].startswith("2,2024-06-01T04:10:00")
    assert FeedService._reconcile(got, path) == got  # nothing more to take


GOOD_STATE = {"first_end": "2018-06-01T04:30:00", "last_end": "2018-06-02T04:00:00",
              "soe_mwh": 10.0, "shadow_revenue_aud": 100.0, "intervals": 48, "cleared": 3,
              "bids": 47}


@pytest.mark.parametrize(("text", "says"), [
    ('{"first_end": "2018-06-01T04:30:00", "last_', "unreadable feed state"),
    ("[1, 2]", "not a JSON object"),
    (json.dumps({k: v for k, v in GOOD_STATE.items() if k != "soe_mwh"}),
     "soe_mwh is missing or not a number"),
    (json.dumps({**GOOD_STATE, "soe_mwh": 1e9}), r"soe_mwh 1000000000.0 is outside"),
    (json.dumps({**GOOD_STATE, "soe_mwh": float("nan")}), "soe_mwh nan is outside"),
    (json.dumps({**GOOD_STATE, "last_end": "2030-01-01T00:00:00"}), "is in the future"),
    (json.dumps({**GOOD_STATE, "first_end": "2018-07-01T00:00:00"}), "is after last_end"),
    (json.dumps({**GOOD_STATE, "intervals": -3}), "intervals -3 is not a whole number"),
])
def test_a_bad_feed_state_is_a_one_line_error_before_anything_runs(tmp_path, text,
                                                                   says) -> None:
    """feed-state.json truncated, without a key, with an impossible state of energy or
    a last interval in 2030: the command refuses it in one line (exit 2), publishes and
    writes nothing, and says how to start afresh."""
    src = tmp_path / "reports"
    src.mkdir()
    (src / DAYS[0]).write_bytes((REPORTS / DAYS[0]).read_bytes())
    out = tmp_path / "feed"
    out.mkdir()
    (out / "feed-state.json").write_text(text)
    feed = start("feed", tmp_path, "feed", "--config", str(feed_config(tmp_path)), "--source",
                 str(src), "--out", str(out), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}")
    assert feed.wait(60) == 2, feed.output()[-3000:]
    err = feed.output().strip().splitlines()
    assert any(says in line and "move it away to start afresh" in line for line in err), err
    assert "Traceback" not in feed.output()
    assert not (out / "intervals.csv").exists()


def test_a_good_feed_state_is_taken(tmp_path) -> None:
    from foundation.config import load_config
    from market_emulator.feed_service import load_feed_state

    path = tmp_path / "feed-state.json"
    path.write_text(json.dumps(GOOD_STATE))
    got = load_feed_state(path, load_config(feed_config(tmp_path)).battery,
                          now=datetime(2026, 12, 22))
    assert got == GOOD_STATE
