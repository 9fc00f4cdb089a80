"""The seeds report aggregates each seed's comparison: mean, spread, range."""

from __future__ import annotations

import json

import pytest

from pricemaker.report import write_seeds_report


def _comparison(rev_sac: float) -> dict:
    base = {"cleared_share": 0.5, "violations_before_shield_share": 0.01,
            "violations_after_shield": 0, "generator_bid_share": 0.6, "paper_figure": 100.0}
    return {
        "mpc": {**base, "revenue_per_day_aud": 100.0, "ratio_to_mpc": 1.0,
                "ratio_to_oracle": 0.1, "seed": 0},
        "supervised_ac": {**base, "revenue_per_day_aud": rev_sac, "ratio_to_mpc": rev_sac / 100,
                          "ratio_to_oracle": rev_sac / 1000, "seed": 0},
        "oracle": {"revenue_per_day_aud": 1000.0},
    }


def test_mean_and_spread_over_seeds(tmp_path, paper_config) -> None:
    out = write_seeds_report(paper_config, tmp_path, {0: _comparison(200.0), 1: _comparison(300.0),
                                                      2: _comparison(400.0)})
    sac = out["supervised_ac"]["revenue_per_day_aud"]
    assert sac["mean"] == pytest.approx(300.0) and sac["std"] == pytest.approx(100.0)
    assert (sac["min"], sac["max"]) == (200.0, 400.0)
    assert out["supervised_ac"]["ratio_to_mpc"]["mean"] == pytest.approx(3.0)
    assert out["seeds"] == [0, 1, 2]
    assert json.loads((tmp_path / "comparison.json").read_text())["oracle"]["revenue_per_day_aud"] \
        == 1000.0
    md = (tmp_path / "report.md").read_text()
    assert "| revenue_per_day_aud | 100 ± 0 (100 – 100) | 300 ± 100 (200 – 400) |" in md
