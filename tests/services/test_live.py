"""``pricemaker live``: the feed, the bidder and the trainer of a learned controller
wired in one command, on real AEMO reports; every service exits when the feed ends;
SIGTERM stops them all and ``--resume`` continues."""

from __future__ import annotations

import csv
import json
import signal

import pytest

from foundation.config import load_config
from pricemaker.replay import replay
from tests.services.helpers import start, wait_for
from tests.services.test_feed_controllers import HISTORY, as_csv, config_file, reports
from tests.services.test_run_viewer import _processes
from tests.market_emulator.test_nemweb import DAYS


def _rows(out):
    with (out / "intervals.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _gone(cfg) -> bool:
    return not any(f"--config {cfg}" in cmd for cmd in _processes().values())


@pytest.mark.parametrize("controller", ["residual_ac", "supervised_ac", "supervised_ac_pm"])
def test_one_command_runs_a_learner_on_the_feed(tmp_path, controller) -> None:
    """Each policy learner the feed offers: its trainer is started, heard (the bidder
    connects to it and to the feed), learns from every interval, and stops when the feed
    ends; the run equals the in-process replay row for row (the strict learner over the
    network is the one in process)."""
    cfg = config_file(tmp_path, HISTORY)
    src = reports(tmp_path, DAYS[:1])
    out = tmp_path / "live"
    live = start("live", tmp_path, "live", "--config", str(cfg), "--source", str(src),
                 "--out", str(out), "--controller", controller, "--every", "12")
    try:
        assert live.wait(240) == 0, live.output()[-3000:]
    finally:
        live.stop()
    text = live.output()
    assert "trainer: 46 transitions learned" in text  # every interval but the last
    assert "bidder: 46 transitions sent (46 acknowledged" in text
    assert sum("  SoE " in line for line in text.splitlines()) == 47 // 12
    assert (out / "trainer.ckpt").exists()
    wait_for(lambda: _gone(cfg), 20, "every service to exit")
    alone = replay(load_config(cfg), src, controller)
    assert (out / "intervals.csv").read_bytes().decode() == as_csv(alone.rows)
    assert json.loads((out / "summary.json").read_text())["controller"] == controller


def test_sigterm_stops_every_service_and_resume_continues(tmp_path) -> None:
    """Mid-run SIGTERM: exit 143, every service gone, the rows settled so far kept; a
    second start without ``--resume`` is refused (nothing overwritten); ``--resume``
    settles the rest: every interval once, the state of energy carried across."""
    cfg = config_file(tmp_path, HISTORY)
    src = reports(tmp_path, DAYS[:1])
    out = tmp_path / "live"
    args = ("--config", str(cfg), "--source", str(src), "--out", str(out), "--every", "0")
    # real time, 0.25 s an interval: still going when stopped
    live = start("live", tmp_path, "live", *args, "--clock", "realtime", "--speed", "7200")
    try:
        wait_for(lambda: (out / "intervals.csv").exists() and len(_rows(out)) >= 10, 120,
                 "ten settled intervals")
        live.popen.send_signal(signal.SIGTERM)
        assert live.wait(60) == 143, live.output()[-3000:]
    finally:
        live.stop()
    wait_for(lambda: _gone(cfg), 20, "every service to stop")
    first = _rows(out)
    assert 10 <= len(first) < 47
    again = start("again", tmp_path, "live", *args)
    assert again.wait(60) == 2 and "--resume continues it" in again.output()
    assert len(_rows(out)) == len(first)
    resumed = start("resumed", tmp_path, "live", *args, "--resume")
    try:
        assert resumed.wait(240) == 0, resumed.output()[-3000:]
    finally:
        resumed.stop()
    rows = _rows(out)
    assert rows[:len(first)] == first
    assert [int(r["interval_id"]) for r in rows] == list(range(1, 48))
    soe = 0.0
    for r in rows:  # the paper's battery: lossless, 30-minute intervals
        soe += -float(r["shadow_dispatched_power_mw"]) * 0.5
        assert abs(float(r["soe_mwh"]) - soe) < 1e-6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intervals"] == 47 and summary["feed"]["resumed_from"] is not None
    assert summary["shadow_revenue_aud"] == sum(float(r["shadow_revenue_aud"]) for r in rows)
