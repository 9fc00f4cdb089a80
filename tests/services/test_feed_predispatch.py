"""The feed with AEMO's pre-dispatch as its forecast (``feed.forecast: predispatch``), as
processes over Zenoh: the adapter and the bidder service settle what the in-process
replay settles, row for row, through a missing run and a cut report."""

from __future__ import annotations

import json
import shutil
from datetime import datetime
from pathlib import Path

import msgspec

from foundation.config import ScenarioConfig, load_config
from gateway.session import free_tcp_port
from pricemaker.replay import replay
from tests.services.helpers import REPO, start
from tests.services.test_feed_controllers import as_csv, feed_with_bidder

REPORTS = REPO / "tests" / "data" / "predispatch_reports"


def config_file(tmp_path: Path) -> Path:
    """January 2021's config, the feed on pre-dispatch, the shape's demand, lockstep."""
    cfg = msgspec.to_builtins(load_config(REPO / "configs" / "history-2021-01.yaml"),
                              builtin_types=(datetime,))
    cfg["services"]["clock"].update({"mode": "lockstep", "gate_timeout_s": 30.0,
                                     "start_timeout_s": 60.0})
    cfg["feed"] = {"forecast": "predispatch", "demand": "shape", "timeout_s": 0.5,
                   "attempts": 2, "backoff_s": 0.05}
    path = tmp_path / "history-2021-01-feed.yaml"
    path.write_bytes(msgspec.yaml.encode(cfg))
    msgspec.yaml.decode(path.read_bytes(), type=ScenarioConfig)
    return path


def test_the_feed_on_predispatch_over_zenoh_settles_what_the_replay_settles(tmp_path) -> None:
    """Half a day of SA1, 8 January 2021 (real TRADINGIS prices and PREDISPATCHIS runs in
    one directory), three runs missing (03:00 to 04:00) and one report cut short: the
    feed publishes pre-dispatch wherever a run is recent enough, the fallback forecaster
    once (saying so), rejects the cut file with its reason, and its intervals.csv and
    forecast figures equal the in-process replay's to the last digit."""
    src = tmp_path / "reports"
    shutil.copytree(REPORTS, src, ignore=shutil.ignore_patterns("*.py", "*.md"))
    for gone in ("202101080300", "202101080330", "202101080400"):
        next(src.glob(f"PUBLIC_PREDISPATCHIS_{gone}_*.zip")).unlink()
    whole = next(src.glob("PUBLIC_PREDISPATCHIS_202101080600_*.zip"))
    cut = src / whole.name.replace("_2021010805", "_2021010806")  # a second copy, cut
    import io
    import zipfile

    with zipfile.ZipFile(whole) as z:
        member = z.namelist()[0]
        text = z.read(member).decode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr(member, text[: len(text) // 2])
    cut.write_bytes(buf.getvalue())
    cfg = config_file(tmp_path)
    out, _ = feed_with_bidder(tmp_path, cfg, src, "mpc_dp_learned")
    alone = replay(load_config(cfg), src, "mpc_dp_learned")
    assert len(alone.rows) == 24
    assert (out / "intervals.csv").read_bytes().decode() == as_csv(alone.rows)
    sources = [r["forecast_source"] for r in alone.rows]
    assert sources.count("predispatch") == 23
    assert sources[8] == "seasonal_day+persistence (no pre-dispatch run)"  # ending 04:30
    summary = json.loads((out / "summary.json").read_text())
    fr = summary["forecast_reports"]
    assert fr == alone.summary["forecast_reports"]
    assert fr["runs"] == 22 and fr["fallback_intervals"] == 1 and fr["files_read"] == 23
    assert list(fr["files_rejected"]) == [cut.name]
    assert "truncated" in fr["files_rejected"][cut.name]
    assert summary["forecast_error"] == alone.summary["forecast_error"]
    assert summary["forecast_error"]["method"] == "predispatch"
    assert summary["demand"] == "shape"
    # Price reports and forecast reports are each accounted for by their own reader.
    assert summary["feed"]["files_read"] == 25 and summary["feed"]["files_rejected"] == {}


def test_live_the_run_published_before_each_gate_is_the_forecast(tmp_path) -> None:
    """Live against a NEMWEB server on loopback (TRADINGIS and PREDISPATCHIS directories,
    published as AEMO would: each run before the price that opens the next gate, the first
    listing of runs failing once): every interval's forecast is the run published for its
    gate, and the rows equal the replay of the same reports."""
    import time

    from tests.market_emulator.nemweb_server import NemwebServer
    from tests.services.helpers import wait_for
    from tests.services.test_feed import rows

    cfg = config_file(tmp_path)
    data = msgspec.yaml.decode(cfg.read_bytes())
    data["feed"]["report"] = "PUBLIC_TRADINGIS_"
    cfg.write_bytes(msgspec.yaml.encode(data))
    prices = sorted(REPORTS.glob("PUBLIC_TRADINGIS_*.zip"))[:13]  # 00:00 .. 06:00
    runs = sorted(REPORTS.glob("PUBLIC_PREDISPATCHIS_*.zip"))
    trading, pre = "Reports/Current/TradingIS_Reports/", "Reports/Current/PredispatchIS_Reports/"

    def published(p: Path) -> str:
        return p.name.split("_")[3][:12]  # the run's LASTCHANGED, YYYYMMDDHHMM

    def publish_up_to(stamp: str) -> None:
        for r in runs:
            if published(r) <= stamp:
                server.publish(pre, r.name, r.read_bytes())

    n = len(prices) - 1
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "feed"
    with NemwebServer() as server:
        server.faults.listing_fail = 1  # the first listing (of either) answers 503 once
        publish_up_to(prices[0].name.split("_")[2])
        server.publish(trading, prices[0].name, prices[0].read_bytes())
        feed = start("feed", tmp_path, "feed", "--config", str(cfg), "--source", server.url,
                     "--out", str(out), "--listen", ep, "--backfill", "10", "--poll-s", "0.1",
                     "--max-intervals", str(n))
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--controller", "mpc_dp_learned", "--exit-on-finish")
        try:
            first = f"{trading}{prices[0].name}"
            wait_for(lambda: any(r.endswith(first) for r in server.requests), 60,
                     "the first report fetched")
            for k, p in enumerate(prices[1:], start=1):
                # The gate of the interval after p opens when p arrives: its run first.
                publish_up_to(p.name.split("_")[2])
                if k > 1:
                    wait_for(lambda k=k: len(rows(out)) >= k - 1, 120, f"interval {k - 1}")
                time.sleep(0.2)
                server.publish(trading, p.name, p.read_bytes())
            assert feed.wait(180) == 0, feed.output()[-3000:]
            assert bidder.wait(30) == 0, bidder.output()[-3000:]
        finally:
            feed.stop()
            bidder.stop()
    got = rows(out)
    assert len(got) == n and all(r["forecast_source"] == "predispatch" for r in got)
    src = tmp_path / "same"
    src.mkdir()
    for p in [*prices, *runs]:
        (src / p.name).write_bytes(p.read_bytes())
    alone = replay(load_config(cfg), src, "mpc_dp_learned")
    assert (out / "intervals.csv").read_bytes().decode() == as_csv(alone.rows[:n])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["forecast_reports"]["fallback_intervals"] == 0
    assert summary["forecast_reports"]["files_rejected"] == {}
