"""The shipped five-minute scenario (configs/paper-5min.yaml: H = 288) runs as services
and in one process alike."""

from __future__ import annotations

import json
from datetime import datetime

import msgspec

from foundation.config import ScenarioConfig, load_config
from tests.conftest import REPO
from tests.services.helpers import simulate_csv, start

FIVE = REPO / "configs" / "paper-5min.yaml"


def test_the_five_minute_scenario_runs_as_services_bit_for_bit(tmp_path) -> None:
    """Its first twelve hours (145 five-minute intervals, a 288-interval plan each):
    `pricemaker run` (emulator and bidder processes, lockstep) writes the in-process
    run's intervals.csv, bit for bit."""
    raw = msgspec.to_builtins(load_config(FIVE), builtin_types=(datetime,))
    raw["data"]["end"] = datetime(2018, 6, 2, 12, 0)
    cfg = tmp_path / "five.yaml"
    cfg.write_bytes(msgspec.yaml.encode(raw))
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
