"""The shipped five-minute scenario (configs/paper-5min.yaml: H = 288, PIQP) runs as
services and in one process alike: the MPC and the learner with its trainer, in lockstep
and in real time, with the live view."""

from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path

import msgspec
import numpy as np

from foundation.config import ScenarioConfig, load_config
from gateway.keys import Keys
from tests.conftest import REPO
from tests.services.helpers import simulate_csv, simulate_csv_controller, start
from viewer.readback import read_recording

FIVE = REPO / "configs" / "paper-5min.yaml"
KEYS = Keys()


def _five(tmp_path, end: datetime, clock: dict | None = None, **sac) -> Path:
    """configs/paper-5min.yaml ending at ``end``, with clock and learner settings."""
    raw = msgspec.to_builtins(load_config(FIVE), builtin_types=(datetime,))
    raw["data"]["end"] = end
    raw["services"]["clock"].update(clock or {})
    raw["supervised_ac"].update(sac)
    cfg = tmp_path / "five.yaml"
    cfg.write_bytes(msgspec.yaml.encode(raw))
    load_config(cfg)
    return cfg


def test_the_five_minute_scenario_runs_as_services_bit_for_bit(tmp_path) -> None:
    """Its first twelve hours (145 five-minute intervals, a 288-interval plan each):
    `pricemaker run` (emulator and bidder processes, lockstep) writes the in-process
    run's intervals.csv, bit for bit."""
    cfg = _five(tmp_path, datetime(2018, 6, 2, 12, 0))
    config = msgspec.yaml.decode(cfg.read_bytes(), type=ScenarioConfig)
    assert (config.data.resolution_min, config.mpc.horizon) == (5, 288)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-view")
    assert run.wait(300) == 0, run.output()[-3000:]
    summary = json.loads((tmp_path / "run" / "mpc" / "summary.json").read_text())
    assert summary["intervals"] == 145 and summary["complete"] is True
    assert summary["service"]["intervals_without_bid"] == 0
    assert (tmp_path / "run" / "mpc" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
    assert summary["intervals_charging"] + summary["intervals_generating"] > 0


def test_the_five_minute_learner_with_its_trainer_and_view(tmp_path) -> None:
    """The paper's learner on the first twelve hours, three processes in strict lockstep,
    the live view saved: the in-process run's intervals.csv bit for bit (blending from
    interval 50, so the actor's bids count), one learned transition per interval, and a
    recording whose time line steps five minutes an interval."""
    cfg = _five(tmp_path, datetime(2018, 6, 2, 12, 0), k_hold_intervals=50)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers",
                "supervised_ac", "--out", str(tmp_path / "run"), "--no-figures",
                "--no-report", "--rerun", "save", str(tmp_path / "live.rrd"))
    assert run.wait(300) == 0, run.output()[-3000:]
    got = (tmp_path / "run" / "supervised_ac" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")
    rows = got.splitlines()
    assert len(rows) == 146 and rows[-1].split(",")[-1] == "144"
    assert any(float(r.split(",")[-2]) > 0 for r in rows[1:])  # k > 0: the actor bid
    rec = read_recording(tmp_path / "live.rrd")  # one controller: the name as given
    price = f"{KEYS.clearing}/clearing_price_aud_per_mwh"
    assert rec.rows[price] == 145, sorted(rec.rows)[:20]
    assert set(np.diff(rec.nem_time[price]).tolist()) == {300 * 10**9}
    versions = rec.scalars[f"{KEYS.bid('battery')}/policy_version"]
    assert versions[-1] == 144


def test_the_five_minute_learner_in_real_time(tmp_path) -> None:
    """Real time at 600 x (half a second an interval), the learner and its trainer as
    processes, strict: every bid makes its gate, so the run is the in-process run's, bit
    for bit, and the market's clock ran at the pace asked."""
    cfg = _five(tmp_path, datetime(2018, 6, 2, 2, 0), k_hold_intervals=5)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers",
                "supervised_ac", "--out", str(tmp_path / "run"), "--no-figures",
                "--no-report", "--no-view", "--clock", "realtime", "--speed", "600")
    assert run.wait(300) == 0, run.output()[-3000:]
    summary = json.loads((tmp_path / "run" / "supervised_ac" / "summary.json").read_text())
    assert summary["intervals"] == 25 and summary["complete"] is True
    service = summary["service"]
    assert service["intervals_without_bid"] == 0, service
    assert 0.9 * 600 / 300 < service["intervals_per_s"] < 1.1 * 600 / 300, service
    got = (tmp_path / "run" / "supervised_ac" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")
