"""Where each controller loses against the oracle: its revenue beside the
perfect-foresight optimum's, interval by interval, summed by hour of day and by band of
the no-battery price.

Outputs (one run's folder):

- ``oracle.csv``: the oracle's dispatch, one row per interval: ``interval_end``,
  ``oracle_power_mw`` (+ discharge, - charge), ``oracle_revenue_aud``;
- ``oracle_gap.csv``: one row per controller, grouping and group: ``controller``,
  ``grouping`` (``hour`` or ``price_band``), ``group`` (the hour the interval starts in,
  0-23, NEM time; or the band of the no-battery price, $/MWh), ``intervals``,
  ``oracle_aud_per_day``, ``controller_aud_per_day``, ``gap_aud_per_day`` (oracle minus
  controller: what is lost there, per day of the run) and ``share_of_gap`` (of the
  controller's whole gap);
- ``figures/oracle_gap.png``: the gap per day by hour and by price band, per controller.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["BAND_EDGES_AUD_PER_MWH", "COLUMNS", "SPIKE_AUD_PER_MWH", "band_names",
           "gap_by_price_band", "oracle_gap", "write_oracle_gap"]

BAND_EDGES_AUD_PER_MWH = (0.0, 30.0, 50.0, 70.0, 90.0, 300.0)
"""Edges of the no-battery price bands ($/MWh): below 0, 0-30, ..., 300 and above."""
SPIKE_AUD_PER_MWH = BAND_EDGES_AUD_PER_MWH[-1]
"""A spike: an interval whose no-battery price is at least this ($/MWh), the last band,
reported apart (few intervals, much of the money)."""
COLUMNS = ("controller", "grouping", "group", "intervals", "oracle_aud_per_day",
           "controller_aud_per_day", "gap_aud_per_day", "share_of_gap")


def band_names() -> list[str]:
    """The bands' labels, lowest first (the last is the spikes')."""
    e = BAND_EDGES_AUD_PER_MWH
    return [f"< {e[0]:g}", *(f"{a:g}-{b:g}" for a, b in zip(e, e[1:], strict=False)), f">= {e[-1]:g}"]


def _grouped(oracle: np.ndarray, mine: np.ndarray, keys: np.ndarray, labels: list[str],
             days: float) -> dict[str, dict[str, float]]:
    """Per group ``g`` (intervals whose key is ``g``, labelled ``labels[g]``; only groups
    with intervals): the two revenues and their gap, per day of the run."""
    out = {}
    for g, label in enumerate(labels):
        sel = keys == g
        if sel.any():
            out[label] = {"intervals": int(sel.sum()),
                          "oracle_aud_per_day": float(oracle[sel].sum() / days),
                          "controller_aud_per_day": float(mine[sel].sum() / days),
                          "gap_aud_per_day": float((oracle[sel] - mine[sel]).sum() / days)}
    return out


def gap_by_price_band(oracle_aud: np.ndarray, controller_aud: np.ndarray,
                      no_battery_price_aud_per_mwh: np.ndarray, *,
                      days: float) -> dict[str, dict[str, float]]:
    """Per band of the no-battery price (:func:`band_names`, only bands with intervals):
    ``intervals``, ``oracle_aud_per_day``, ``controller_aud_per_day`` and
    ``gap_aud_per_day`` (oracle minus controller), from the two revenues per interval."""
    band = np.searchsorted(BAND_EDGES_AUD_PER_MWH,
                           np.asarray(no_battery_price_aud_per_mwh, float), side="right")
    return _grouped(np.asarray(oracle_aud, float), np.asarray(controller_aud, float), band,
                    band_names(), days)


def oracle_gap(oracle_revenue_aud: np.ndarray, runs: Mapping[str, Sequence[Mapping[str, str]]],
               *, interval_hours: float) -> list[dict]:
    """The rows of ``oracle_gap.csv`` from the oracle's revenue per interval and each
    controller's ``intervals.csv`` rows (same intervals, same order)."""
    rows: list[dict] = []
    for name, recs in runs.items():
        n = len(recs)
        if n != len(oracle_revenue_aud):
            raise ValueError(f"{name}: {n} intervals, the oracle has {len(oracle_revenue_aud)}")
        days = n * interval_hours / 24.0
        mine = np.array([float(r["revenue_aud"]) for r in recs])
        oracle = np.asarray(oracle_revenue_aud, float)
        ends = np.array([np.datetime64(r["interval_end"]) for r in recs])
        starts = ends - np.timedelta64(int(round(interval_hours * 60)), "m")
        hours = ((starts - starts.astype("datetime64[D]")).astype("timedelta64[h]")
                 .astype(int))
        price = np.array([float(r.get("no_battery_price_aud_per_mwh")
                                or r["forecast_price_aud_per_mwh"]) for r in recs])
        total_gap = float((oracle - mine).sum()) / days
        for grouping, groups in (
                ("hour", _grouped(oracle, mine, hours, [str(h) for h in range(24)], days)),
                ("price_band", gap_by_price_band(oracle, mine, price, days=days))):
            for label, g in groups.items():
                rows.append({"controller": name, "grouping": grouping, "group": label, **g,
                             "share_of_gap": g["gap_aud_per_day"] / total_gap
                             if total_gap else 0.0})
    return rows


def write_oracle_gap(out_dir: Path, oracle, runs: Mapping[str, Sequence[Mapping[str, str]]],
                     *, interval_hours: float, interval_end: Sequence[str]) -> list[dict]:
    """``oracle.csv``, ``oracle_gap.csv`` and ``figures/oracle_gap.png`` into ``out_dir``."""
    with (out_dir / "oracle.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("interval_end", "oracle_power_mw", "oracle_revenue_aud"))
        for end, p, r in zip(interval_end, oracle.power_mw, oracle.revenue_path_aud, strict=True):
            w.writerow((end, float(p), float(r)))
    rows = oracle_gap(oracle.revenue_path_aud, runs, interval_hours=interval_hours)
    with (out_dir / "oracle_gap.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    _figure(out_dir / "figures" / "oracle_gap.png", rows)
    return rows


def _figure(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, (by_hour, by_band) = plt.subplots(1, 2, figsize=(14, 4.2))
    bands = band_names()
    width = 0.8 / max(len(controllers), 1)
    for i, c in enumerate(controllers):
        hour = [r for r in rows if r["controller"] == c and r["grouping"] == "hour"]
        by_hour.plot([int(r["group"]) for r in hour], [r["gap_aud_per_day"] for r in hour],
                     marker="o", markersize=3, label=c, color=f"C{i}")
        band = {r["group"]: r["gap_aud_per_day"] for r in rows
                if r["controller"] == c and r["grouping"] == "price_band"}
        by_band.bar(np.arange(len(bands)) + i * width, [band.get(b, 0.0) for b in bands],
                    width, label=c, color=f"C{i}")
    by_hour.axhline(0, color="grey", linewidth=0.6)
    by_hour.set_xlabel("hour of day the interval starts (NEM time)")
    by_hour.set_ylabel("lost against the oracle (AUD per day)")
    by_hour.set_xticks(range(0, 24, 3))
    by_hour.legend(fontsize=7)
    by_band.axhline(0, color="grey", linewidth=0.6)
    by_band.set_xticks(np.arange(len(bands)) + 0.4 - width / 2, bands)
    by_band.set_xlabel("no-battery price band ($/MWh)")
    by_band.set_ylabel("lost against the oracle (AUD per day)")
    fig.suptitle("Where each controller loses against the perfect-foresight oracle")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
