"""Every controller the feed offers, on real AEMO reports: it earns, by the market's own
load rule, and the feed over Zenoh with the bidder service settles exactly what the
in-process replay (``pricemaker replay``) settles, row for row."""

from __future__ import annotations

import csv
import io
import json
from datetime import datetime
from pathlib import Path

import msgspec
import pytest

from bidder.registry import SPECS
from foundation.config import ScenarioConfig, load_config
from gateway.session import free_tcp_port
from pricemaker.replay import FEED_CONTROLLERS, FeedControllerError, replay
from tests.market_emulator.test_nemweb import DAYS, REPORTS
from tests.services.helpers import REPO, start

HISTORY = REPO / "configs" / "history.yaml"
PAPER = REPO / "configs" / "paper.yaml"


def reports(tmp_path: Path, days: list[str]) -> Path:
    src = tmp_path / "reports"
    src.mkdir(exist_ok=True)
    for n in days:
        (src / n).write_bytes((REPORTS / n).read_bytes())
    return src


def config_file(tmp_path: Path, base: Path) -> Path:
    """``base`` with the services' lockstep clock and a quick feed."""
    cfg = msgspec.to_builtins(load_config(base), builtin_types=(datetime,))
    cfg["services"]["clock"].update({"mode": "lockstep", "gate_timeout_s": 30.0,
                                     "start_timeout_s": 60.0})
    cfg["feed"] = {"timeout_s": 0.5, "attempts": 2, "backoff_s": 0.05}
    path = tmp_path / f"{base.stem}-feed.yaml"
    path.write_bytes(msgspec.yaml.encode(cfg))
    msgspec.yaml.decode(path.read_bytes(), type=ScenarioConfig)
    return path


def feed_with_bidder(tmp_path: Path, cfg: Path, src: Path, controller: str):
    """``pricemaker feed`` replaying ``src`` and a bidder service running ``controller``,
    as processes over Zenoh, to the feed's end: (the feed's output directory, its
    service, for its terminal output)."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "feed"
    feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", str(src),
                 "--out", str(out), "--listen", ep)
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                   "--controller", controller, "--exit-on-finish")
    try:
        assert feed.wait(180) == 0, feed.output()[-3000:]
        assert bidder.wait(30) == 0, bidder.output()[-3000:]
    finally:
        for p in (feed, bidder):
            p.stop()
    return out, feed


def as_csv(rows: list[dict]) -> str:
    from market_emulator.shadow import COLUMNS

    f = io.StringIO()
    w = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\r\n")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()


def test_the_feed_offers_every_controller_not_given_the_offers() -> None:
    assert set(FEED_CONTROLLERS) == {n for n, s in SPECS.items() if not s.knows_offers}
    assert "mpc_dp_learned" in FEED_CONTROLLERS and "mpc_dp_known" not in FEED_CONTROLLERS
    with pytest.raises(FeedControllerError, match="other players' offers"):
        replay(load_config(HISTORY), REPORTS, "mpc_dp_known")


@pytest.mark.parametrize("controller", FEED_CONTROLLERS)
def test_every_feed_controller_earns_on_three_real_days(tmp_path, controller) -> None:
    """The history config (the NEM's load rule: a charge bid buys at or below its price):
    each controller buys and sells on SA1's real 1-3 June 2018, earns, and each row keeps
    the price-taker rule at the published price."""
    got = replay(load_config(HISTORY), reports(tmp_path, DAYS), controller)
    rows = got.rows
    assert len(rows) == 3 * 48 - 1 and got.observed_only == 1 and got.gaps == 0
    mw = [r["shadow_dispatched_power_mw"] for r in rows]
    assert min(mw) < 0 < max(mw)
    assert got.revenue_aud > 0
    for r in rows:
        price, q = r["price_aud_per_mwh"], r["shadow_dispatched_power_mw"]
        if q != 0 and not r["bid_bands"]:
            assert (r["bid_price_aud_per_mwh"] <= price) if q > 0 else \
                (price <= r["bid_price_aud_per_mwh"])
        assert r["controller"] == controller
        assert r["shadow_revenue_aud"] == r["shadow_settlement_price_aud_per_mwh"] * q * 0.5
    assert got.revenue_aud == pytest.approx(sum(r["shadow_revenue_aud"] for r in rows),
                                            rel=1e-12)


def test_the_papers_load_rule_on_the_feed_is_the_emulators(tmp_path) -> None:
    """The paper's config (``add_to_demand``: a charge is served whatever its price): the
    feed takes every charge its controller bids, as the emulator would; before, the feed
    settled charge bids at -999.99 $/MWh by the NEM's rule and this controller earned
    0.00 $ with an empty battery throughout."""
    got = replay(load_config(PAPER), reports(tmp_path, DAYS), "mpc_dp_learned")
    charges = [r for r in got.rows if r["bid_power_mw"] < 0]
    assert charges and all(r["shadow_dispatched_power_mw"] == r["bid_power_mw"]
                           for r in charges)
    assert max(r["soe_mwh"] for r in got.rows) > 0


def test_the_record_says_risk_forecast_error_and_the_impact_assumed(tmp_path) -> None:
    """summary.json of a replay: the risk block by NEM day from the rows, the forecast's
    error on the interval it was made for, and the price impact assumed, by hand."""
    import numpy as np

    cfg = load_config(HISTORY)
    got = replay(cfg, reports(tmp_path, DAYS), "mpc")
    s, rows = got.summary, got.rows
    err = [abs(r["forecast_price_aud_per_mwh"] - r["price_aud_per_mwh"]) for r in rows]
    assert s["forecast_error"]["mae_next_aud_per_mwh"] == pytest.approx(np.mean(err))
    assert s["forecast_error"]["method"] == "seasonal_day"
    from collections import defaultdict
    from datetime import timedelta

    by_day: dict = defaultdict(float)  # NEM day of the interval's start
    for r in rows:
        start = datetime.fromisoformat(r["interval_end"]) - timedelta(minutes=30)
        by_day[start.date()] += r["shadow_revenue_aud"]
    daily = s["risk"]
    assert daily["days"] == len(by_day) == 4  # 1 June 04:30 .. 4 June 03:30
    assert daily["worst_day_aud"] == pytest.approx(min(by_day.values()), rel=1e-12)
    assert daily["best_day_aud"] == pytest.approx(max(by_day.values()), rel=1e-12)
    assert daily["daily_revenue_mean_aud"] == pytest.approx(np.mean(list(by_day.values())))
    assert s["price_impact"]["impact_aud_per_mwh_per_mw"] == 0.0
    assert "price-taker" in s["price_impact"]["note"]
    impact = msgspec.structs.replace(cfg, feed=msgspec.structs.replace(
        cfg.feed, impact_aud_per_mwh_per_mw=0.067))
    p = replay(impact, reports(tmp_path, DAYS[:1]), "mpc").summary["price_impact"]
    assert p["at_full_discharge_aud_per_mwh"] == pytest.approx(-0.067 * 300)


def test_bids_that_never_clear_are_named(tmp_path) -> None:
    """``mpc_dp_bands`` under the paper's rule offers its charge in bands whose value is
    below every band price: nothing clears although it meant to move 300 MW; the replay
    counts the run and says so once per ``feed.uncleared_warning_hours``."""
    got = replay(load_config(PAPER), reports(tmp_path, DAYS[:1]), "mpc_dp_bands")
    u = got.summary["uncleared"]
    assert got.revenue_aud == 0.0 and u["warn_after_intervals"] == 24  # 12 h
    assert u["longest_run_intervals"] == 47 and u["warnings"] == 1
    ok = replay(load_config(HISTORY), reports(tmp_path, DAYS), "mpc_dp_learned")
    assert ok.summary["uncleared"]["warnings"] == 0 and ok.revenue_aud > 0


@pytest.mark.parametrize("controller", ["mpc", "mpc_pm_learned", "mpc_dp_learned",
                                        "mpc_dp_bands"])
def test_the_feed_over_zenoh_settles_what_the_replay_settles(tmp_path, controller) -> None:
    """The adapter and the bidder service as processes on one real day equal the
    in-process replay, every row of intervals.csv to the last digit; summary.json names
    the controller that bid."""
    cfg = config_file(tmp_path, HISTORY)
    src = reports(tmp_path, DAYS[:1])
    out, feed = feed_with_bidder(tmp_path, cfg, src, controller)
    alone = replay(load_config(cfg), src, controller)
    assert (out / "intervals.csv").read_bytes().decode() == as_csv(alone.rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == controller and summary["controllers"] == {controller: 47}
    assert summary["shadow_revenue_aud"] == alone.revenue_aud
    for block in ("uncleared", "risk", "forecast_error", "price_impact"):
        assert summary[block] == alone.summary[block], block
    # Every bid that counted, in AEMO's layout, read back by the MMS reader.
    from market_emulator.mms import read_report

    per = read_report(out / "aemo_bids" / "PUBLIC_DVD_BIDPEROFFER_D.CSV")
    assert per.complete and len(per.table("BID.BIDPEROFFER_D").rows) == 47 * 2 * 6
    day = read_report(out / "aemo_bids" / "PUBLIC_DVD_BIDDAYOFFER_D.CSV")
    assert len(day.table("BID.BIDDAYOFFER_D").rows) == summary["aemo_bids"]["offers"] > 0
    changes = summary["aemo_bids"]["price_changes"]
    assert changes == 0 if controller == "mpc_dp_bands" else changes > 0  # a pair's move
    # The trader's terminal: a line per settled interval, the last with the run's revenue.
    lines = [x for x in feed.output().splitlines() if "  SoE " in x]
    assert len(lines) == 47
    assert lines[-1].startswith("2018-06-02 04:00  price ")
    assert f"revenue {alone.revenue_aud:12,.0f} $" in lines[-1]


def test_a_bidder_given_the_offers_refuses_a_feed(tmp_path) -> None:
    """``mpc_dp_known`` would plan on the config's made-up stack as if it were the real
    market's: the bidder service hears a feed (an open-ended run) and exits 2 saying why,
    without a bid."""
    cfg = config_file(tmp_path, HISTORY)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source",
                 str(reports(tmp_path, DAYS[:1])), "--out", str(tmp_path / "feed"),
                 "--listen", ep, "--max-intervals", "3")
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                   "--controller", "mpc_dp_known", "--exit-on-finish")
    try:
        assert bidder.wait(60) == 2, bidder.output()[-3000:]
    finally:
        for p in (bidder, feed):
            p.stop()
    out = bidder.output()
    assert "mpc_dp_known is given the other players' offers" in out
    assert "bidder: 0 bids sent" in out
