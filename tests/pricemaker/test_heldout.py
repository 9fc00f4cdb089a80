"""Held-out evaluation: the frozen learner learns nothing on the test months, and the
report's figures are the runs' own."""

from __future__ import annotations

import json
from datetime import datetime

import msgspec
import pytest

from bidder.registry import make_controller
from market_emulator.scenario import build_scenario
from pricemaker.heldout import heldout, split_config
from pricemaker.simulate import run_simulation


def short(paper_config):
    data = msgspec.structs.replace(paper_config.data, start=datetime(2018, 6, 2),
                                   end=datetime(2018, 6, 8))
    return msgspec.structs.replace(paper_config, data=data)


def test_split_spans_do_not_overlap(paper_config):
    train, test = split_config(short(paper_config), datetime(2018, 6, 5))
    assert train.data.end == datetime(2018, 6, 5)
    assert test.data.start == datetime(2018, 6, 5, 0, 30)
    with pytest.raises(ValueError):
        split_config(short(paper_config), datetime(2019, 1, 1))


def test_a_frozen_learner_learns_nothing_more(paper_config):
    train, test = split_config(short(paper_config), datetime(2018, 6, 5))
    ctrl = make_controller("supervised_ac", train)
    run_simulation(build_scenario(train), ctrl)
    learned = ctrl.learner.version
    assert learned > 100
    k = ctrl._last_k
    ctrl.freeze()
    result = run_simulation(build_scenario(test), ctrl)
    assert ctrl.learner.version == learned  # no update on the held-out months
    ks = {r.k for r in result.records if r.k is not None}
    assert ks == {k}  # the risk factor the training ended with, throughout


def test_heldout_report_is_made_of_the_runs(paper_config, tmp_path):
    cfg = short(paper_config)
    out = heldout(cfg, datetime(2018, 6, 5), tmp_path,
                  controllers=("residual_ac", "mpc"), seeds=2, workers=2)
    saved = json.loads((tmp_path / "heldout.json").read_text())
    assert saved["split"] == "2018-06-05T00:00:00"
    e = saved["controllers"]["residual_ac"]
    # A policy learner runs per seed; its supervisor was added, deterministic: one run.
    assert e["seeds"] == [0, 1] and saved["controllers"]["mpc"]["seeds"] == [0]
    assert saved["controllers"]["mpc_dp_learned"]["seeds"] == [0]
    assert e["learns"] == "policy" and e["supervisor"] == "mpc_dp_learned" and e["frozen"]
    runs = e["runs"]
    gaps = [r["test"]["revenue_per_day_aud"] - r["train"]["revenue_per_day_aud"] for r in runs]
    assert e["gap_revenue_per_day_aud"]["mean"] == pytest.approx(sum(gaps) / 2)
    o = saved["oracle_revenue_per_day_aud"]["test"]
    assert e["test"]["ratio_to_oracle"]["mean"] == pytest.approx(
        e["test"]["revenue_per_day_aud"]["mean"] / o)
    assert "| residual_ac | policy | 2 |" in (tmp_path / "heldout.md").read_text()
    assert out["controllers"]["mpc"]["learns"] == "none"
    sup = saved["controllers"]["mpc_dp_learned"]["test"]["revenue_per_day_aud"]["mean"]
    assert e["test_ratio_to_supervisor"]["mean"] == pytest.approx(
        e["test"]["revenue_per_day_aud"]["mean"] / sup)
