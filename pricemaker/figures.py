"""The paper's MPC figures, drawn from a run's records (PNG, matplotlib, no display).

- ``two_days.png``: two days of bids: cleared MW as bars (+ generation, - charging), the
  bid MW as outlines, the clearing price (black) and the bid price (green);
- ``clearing_price_distribution.png``: clearing price with the battery vs. without it;
- ``soe_distribution.png``: state of energy after each interval;
- ``bid_distribution.png``: generation and load bids (MW).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from foundation.records import IntervalRecord  # noqa: E402

__all__ = ["write_figures"]


def _two_days(path: Path, records: Sequence[IntervalRecord], controller: str, title: str,
              interval_hours: float, steps_per_day: int) -> None:
    n = min(2 * steps_per_day, len(records))
    recs = records[:n]
    x = np.arange(n) * interval_hours
    dispatched = np.array([r.dispatched_power_mw for r in recs])
    bid = np.array([r.bid_power_mw for r in recs])
    fig, ax = plt.subplots(figsize=(11, 4.5))
    width = interval_hours * 0.9
    ax.bar(x, np.where(dispatched > 0, dispatched, 0), width, color="tab:orange",
           label="cleared generation (MW)")
    ax.bar(x, np.where(dispatched < 0, dispatched, 0), width, color="tab:blue",
           label="cleared load (MW)")
    ax.bar(x, bid, width, fill=False, edgecolor="grey", linewidth=0.6, label="bid (MW)")
    ax.set_xlabel(f"hours from {recs[0].interval_end if recs else ''} (interval end, NEM time)")
    ax.set_ylabel("power (MW): + generate, - charge")
    ax2 = ax.twinx()
    ax2.plot(x, [r.clearing_price_aud_per_mwh for r in recs], color="black",
             label="clearing price")
    ax2.plot(x, [r.bid_price_aud_per_mwh for r in recs], color="tab:green", linestyle="--",
             label="bid price")
    ax2.set_ylabel("$/MWh")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8, ncol=2)
    ax.set_title(f"{controller} over two days ({title})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _hist(path: Path, series: dict[str, np.ndarray], xlabel: str, title: str,
          bins: int | np.ndarray = 60) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, values in series.items():
        ax.hist(values, bins=bins, alpha=0.6, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("intervals")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(out_dir: Path, records: Sequence[IntervalRecord], *, controller: str,
                  title: str, interval_hours: float, steps_per_day: int) -> list[Path]:
    """The four figures of one run's ``records`` into ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    recs = records
    name = controller
    paths = [out_dir / f for f in ("two_days.png", "clearing_price_distribution.png",
                                   "soe_distribution.png", "bid_distribution.png")]
    _two_days(paths[0], recs, controller, title, interval_hours, steps_per_day)
    price = np.array([r.clearing_price_aud_per_mwh for r in recs])
    forecast = np.array([r.no_battery_price_aud_per_mwh for r in recs])
    bins = np.linspace(min(price.min(), forecast.min()), max(price.max(), forecast.max()), 60)
    _hist(paths[1], {f"with battery ({name})": price, "without battery": forecast},
          "clearing price ($/MWh)", "Clearing price distribution", bins)
    _hist(paths[2], {name: np.array([r.soe_mwh for r in recs])}, "state of energy (MWh)",
          "State of energy distribution")
    bid = np.array([r.bid_power_mw for r in recs])
    _hist(paths[3], {"generation bids": bid[bid > 0], "load bids": bid[bid < 0]},
          "bid power (MW): + generate, - charge", "Generation and load bids")
    return paths
