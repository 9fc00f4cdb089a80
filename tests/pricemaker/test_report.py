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


def _pixels_of(fig, rgb: tuple[float, float, float]) -> int:
    """How many pixels of the rendered figure are (close to) ``rgb``."""
    import numpy as np

    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3] / 255.0
    return int((np.abs(img - np.asarray(rgb)).max(axis=-1) < 0.05).sum())


def test_two_runs_that_earn_the_same_are_both_seen_in_the_cumulative_figure() -> None:
    """A learner that follows its supervisor earns what it earns: its line lies on the
    supervisor's. Both stay visible (the first shows around the second's dashes) and the
    legend gives each total."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    from pricemaker.report import cumulative_revenue_figure

    revenue = [10.0, -5.0, 20.0, 0.0, 15.0] * 40
    fig = cumulative_revenue_figure({"mpc": revenue, "supervised_ac": list(revenue)}, 10_000.0)
    ax = fig.axes[0]
    first, second = ax.get_lines()
    assert list(first.get_ydata()) == list(second.get_ydata())
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "mpc (1.6 k AUD)", "supervised_ac (1.6 k AUD)"]
    ax.get_legend().remove()  # (its swatches would count)
    shown = _pixels_of(fig, to_rgb(first.get_color()))
    # The same two lines drawn alike: the first is hidden under the second.
    first.set_linestyle("-"), second.set_linestyle("-")
    first.set_linewidth(2.0), second.set_linewidth(2.0)
    hidden = _pixels_of(fig, to_rgb(first.get_color()))
    plt.close(fig)
    assert hidden < 20 and shown > 200, (hidden, shown)
