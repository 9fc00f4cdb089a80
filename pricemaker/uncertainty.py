"""The history-anchored market measured before any controller runs on it.

- :func:`forecast_errors` (``pricemaker forecasts``): each forecaster known at bid time
  against what happened, per region, over the config's span: the mean absolute error of
  the price ($/MWh) for the interval itself (``next``: forecast when its state is
  published) and over the whole horizon, the same on the intervals whose real price is in
  the span's top 1 %, and the demand's (MW); and the scenario ensemble built on it
  (:mod:`bidder.scenarios`) scored by CRPS, pinball loss and its 10-90 % coverage.
- :func:`price_impact` (``pricemaker impact``): how far the battery's own MW move the
  price, per region: for each power (+ selling at the floor, - buying at the cap, so that
  it is dispatched in full), the clearing price minus the no-battery price (the RRP) over
  every interval of the span, its median and quartiles ($/MWh), cleared by the market's
  own :func:`~market_emulator.clearing.merit_order`.

Each writes a CSV, a markdown table and (impact) a figure.
"""

from __future__ import annotations

import csv
from pathlib import Path

import msgspec
import numpy as np

from foundation.config import ScenarioConfig

__all__ = ["FORECAST_COLUMNS", "IMPACT_COLUMNS", "forecast_errors", "forecast_mae", "price_impact",
           "write_forecast_report", "write_impact_report"]

_ENSEMBLE_SCORES = ("price_crps_next_aud_per_mwh", "price_crps_horizon_aud_per_mwh",
                    "price_mae_ensemble_gates_next_aud_per_mwh",
                    "price_mae_ensemble_gates_horizon_aud_per_mwh",
                    "price_pinball_q10_next_aud_per_mwh", "price_pinball_q50_next_aud_per_mwh",
                    "price_pinball_q90_next_aud_per_mwh", "price_coverage_10_90_next",
                    "price_coverage_10_90_horizon", "spike_share_next", "spike_brier_next",
                    "spike_brier_point_next")
"""The scenario ensemble's scores (NaN where the span has no whole ensemble)."""
FORECAST_COLUMNS = ("region", "forecast", "intervals", "price_mae_next_aud_per_mwh",
                    "price_mae_horizon_aud_per_mwh", "price_mae_top1pct_next_aud_per_mwh",
                    "price_mae_top1pct_horizon_aud_per_mwh", "demand_mae_next_mw",
                    "demand_mae_horizon_mw", "ensemble_days", "ensemble_gates",
                    *_ENSEMBLE_SCORES)
SPIKE_AUD_PER_MWH = 300.0
"""A price above it is a spike, for the spike probability's Brier score (the level of the
docs' price bands and of the NEM bands' first spike level)."""
IMPACT_COLUMNS = ("region", "power_mw", "intervals", "median_change_aud_per_mwh",
                  "q25_change_aud_per_mwh", "q75_change_aud_per_mwh", "mean_change_aud_per_mwh",
                  "median_rrp_aud_per_mwh")


def _in_region(config: ScenarioConfig, region: str, forecast: str | None = None
               ) -> ScenarioConfig:
    data = msgspec.structs.replace(config.data, region=region)
    mpc = config.mpc if forecast is None else msgspec.structs.replace(config.mpc,
                                                                      forecast=forecast)
    cfg = msgspec.structs.replace(config, data=data, mpc=mpc)
    return msgspec.convert(msgspec.to_builtins(cfg), ScenarioConfig)  # validated


def _ensemble_scores(s, fp: np.ndarray, truth: np.ndarray, idx: np.ndarray) -> dict:
    """The scenario ensemble the bidder plans on (``mpc.uncertainty: error_scenarios``,
    :func:`bidder.scenarios.ensemble_matrix`) scored against what happened, on the gates
    whose ensemble is whole (``mpc.scenario_days`` days of errors known; NaN where the span
    has none): CRPS (the fair ensemble estimator, scoringrules; the point forecast's CRPS
    is its absolute error, so CRPS below the same gates' MAE is the ensemble's worth),
    pinball loss of its 10, 50 and 90 % quantiles, and how often the 10-90 % range holds
    the price (calibrated: 0.8); the Brier score of its probability of a spike next
    interval (the share of scenarios with one) beside the point forecast's (0 or 1)."""
    import scoringrules as sr

    from bidder.scenarios import ensemble_matrix

    rows = idx.shape[0]
    days = s.config.mpc.scenario_days
    first = days * s.steps_per_day
    out = {"ensemble_days": days, "ensemble_gates": max(0, rows - first)}
    if rows <= first:
        return out | dict.fromkeys(_ENSEMBLE_SCORES, float("nan"))
    ens = ensemble_matrix(fp[:rows], truth[:rows], steps_per_day=s.steps_per_day, days=days,
                          floor_aud_per_mwh=s.floor_aud_per_mwh[:rows],
                          cap_aud_per_mwh=s.cap_aud_per_mwh[:rows])[first:]
    obs = truth[idx[first:]]  # (gates, H)
    spike = (obs[:, 0] > SPIKE_AUD_PER_MWH).astype(float)
    members = np.moveaxis(ens, 1, -1)  # (gates, H, days)
    crps = np.asarray(sr.crps_ensemble(obs, members, estimator="fair"))
    q10, q50, q90 = np.quantile(members, (0.1, 0.5, 0.9), axis=-1)
    inside = (obs >= q10) & (obs <= q90)
    forecast = np.isfinite(fp[first:rows])  # a run that ends early forecasts no more
    mae = np.abs(fp[first:rows] - obs)
    return out | {
        "price_crps_next_aud_per_mwh": float(np.nanmean(crps[:, 0])),
        "price_crps_horizon_aud_per_mwh": float(np.nanmean(crps)),
        "price_mae_ensemble_gates_next_aud_per_mwh": float(np.nanmean(mae[:, 0])),
        "price_mae_ensemble_gates_horizon_aud_per_mwh": float(np.nanmean(mae)),
        "price_pinball_q10_next_aud_per_mwh": float(np.nanmean(
            sr.quantile_score(obs[:, 0], q10[:, 0], 0.1))),
        "price_pinball_q50_next_aud_per_mwh": float(np.nanmean(
            sr.quantile_score(obs[:, 0], q50[:, 0], 0.5))),
        "price_pinball_q90_next_aud_per_mwh": float(np.nanmean(
            sr.quantile_score(obs[:, 0], q90[:, 0], 0.9))),
        "price_coverage_10_90_next": float(inside[:, 0][forecast[:, 0]].mean()),
        "price_coverage_10_90_horizon": float(inside[forecast].mean()),
        # A spike (above SPIKE_AUD_PER_MWH) next interval: the ensemble's share of scenarios
        # with one is its probability; the point forecast says 0 or 1.
        "spike_share_next": float(spike.mean()),
        "spike_brier_next": float(np.mean(sr.brier_score(
            spike, np.mean(members[:, 0] > SPIKE_AUD_PER_MWH, axis=-1)))),
        "spike_brier_point_next": float(np.mean(sr.brier_score(
            spike, (fp[first:rows, 0] > SPIKE_AUD_PER_MWH).astype(float)))),
    }


def _errors(s, name: str, region: str) -> dict:
    n, h = s.n_intervals, s.config.mpc.horizon
    truth_p = s.no_battery_price_aud_per_mwh
    truth_d = s.demand_mw
    rows = min(n, truth_p.size - h + 1)  # origins whose whole horizon is in the data
    if s.price_forecast_aud_per_mwh is None:  # the perfect one
        fp = np.stack([truth_p[t:t + h] for t in range(rows)])
        fd = np.stack([truth_d[t:t + h] for t in range(rows)])
    else:
        fp, fd = s.price_forecast_aud_per_mwh, s.demand_forecast_mw
    idx = np.arange(rows)[:, None] + np.arange(h)[None, :]
    err_p = np.abs(fp[:rows] - truth_p[idx])
    err_d = np.abs(fd[:rows] - truth_d[idx])
    top = truth_p[:n] >= np.quantile(truth_p[:n], 0.99)
    top_rows = top[:rows]
    top_targets = np.isin(idx, np.flatnonzero(top))
    # (NaN where a forecast ends before the horizon: AEMO's pre-dispatch runs end at the
    # end of the next trading day; the horizon's error is over the periods forecast.)
    return {
        "region": region, "forecast": name, "intervals": int(n),
        "price_mae_next_aud_per_mwh": float(np.nanmean(err_p[:, 0])),
        "price_mae_horizon_aud_per_mwh": float(np.nanmean(err_p)),
        "price_mae_top1pct_next_aud_per_mwh": float(np.nanmean(err_p[top_rows, 0])),
        "price_mae_top1pct_horizon_aud_per_mwh": float(np.nanmean(err_p[top_targets])),
        "demand_mae_next_mw": float(np.nanmean(err_d[:, 0])),
        "demand_mae_horizon_mw": float(np.nanmean(err_d)),
    } | _ensemble_scores(s, fp, truth_p, idx)


def forecast_mae(s) -> tuple[float, float]:
    """A scenario's price forecast error for each interval itself ($/MWh): over all
    intervals, and over those whose real price is in the span's top 1 %."""
    e = _errors(s, s.config.mpc.forecast, s.config.data.region)
    return e["price_mae_next_aud_per_mwh"], e["price_mae_top1pct_next_aud_per_mwh"]


def forecast_errors(config: ScenarioConfig, regions: tuple[str, ...],
                    forecasts: tuple[str, ...]) -> list[dict]:
    """One row per region and forecaster (see the module docstring)."""
    from market_emulator.scenario import build_scenario

    return [_errors(build_scenario(_in_region(config, r, f)), f, r)
            for r in regions for f in forecasts]


def price_impact(config: ScenarioConfig, regions: tuple[str, ...],
                 powers_mw: tuple[float, ...]) -> list[dict]:
    """One row per region and power (see the module docstring); the config's market."""
    from market_emulator.clearing import merit_order
    from market_emulator.scenario import build_scenario

    rows = []
    for region in regions:
        cfg = _in_region(config, region, "no_battery_clearing_price")
        s = build_scenario(cfg)
        n = s.n_intervals
        price = np.stack([s.stack(t)[0] for t in range(n)])
        mw = s.offer_mw
        served = np.array([s.served_mw(t) for t in range(n)])
        cap, floor = s.cap_aud_per_mwh[:n], s.floor_aud_per_mwh[:n]
        base = s.no_battery_price_aud_per_mwh[:n]
        for q in powers_mw:
            if q >= 0:  # the battery's offer at the floor: the others serve what is left
                left = served - q
                p = merit_order(price, mw, np.maximum(left, 0.0), cap, floor).price_aud_per_mwh
                p = np.where(left <= 0, floor, p)  # the battery itself is marginal
            else:  # its load added to the demand (market.battery_load_rule add_to_demand)
                p = merit_order(price, mw, served - q, cap, floor).price_aud_per_mwh
            change = p - base
            rows.append({"region": region, "power_mw": float(q), "intervals": int(n),
                         "median_change_aud_per_mwh": float(np.median(change)),
                         "q25_change_aud_per_mwh": float(np.quantile(change, 0.25)),
                         "q75_change_aud_per_mwh": float(np.quantile(change, 0.75)),
                         "mean_change_aud_per_mwh": float(change.mean()),
                         "median_rrp_aud_per_mwh": float(np.median(base))})
    return rows


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)


def write_forecast_report(config: ScenarioConfig, rows: list[dict], out_dir: Path) -> str:
    """``forecasts.csv`` and ``forecasts.md`` in ``out_dir``; returns the markdown."""
    from pricemaker.report import text_table

    out_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(out_dir / "forecasts.csv", FORECAST_COLUMNS, rows)
    body = [[r["region"], r["forecast"], f"{r['price_mae_next_aud_per_mwh']:.1f}",
             f"{r['price_mae_horizon_aud_per_mwh']:.1f}",
             f"{r['price_mae_top1pct_next_aud_per_mwh']:,.0f}",
             f"{r['price_mae_top1pct_horizon_aud_per_mwh']:,.0f}",
             f"{r['demand_mae_next_mw']:.0f}", f"{r['demand_mae_horizon_mw']:.0f}"]
            for r in rows]
    d = config.data
    text = (f"# Forecast errors ({config.market.other_players} market, {d.start} .. {d.end}, "
            f"{d.resolution_min}-minute intervals, horizon {config.mpc.horizon})\n\n"
            "Mean absolute error of the forecast known at bid time: `next` is the interval's "
            "own forecast, `horizon` every step of the horizon; `top 1 %` only the intervals "
            "whose real price is in the span's top 1 %.\n\n```\n"
            + text_table(["region", "forecast", "price $/MWh next", "horizon",
                          "top 1 % next", "top 1 % horizon", "demand MW next", "horizon"], body)
            + "\n```\n")
    scored = [r for r in rows if r["ensemble_gates"] > 0]
    days = rows[0]["ensemble_days"] if rows else config.mpc.scenario_days
    text += (f"\n## The scenario ensemble (`mpc.uncertainty: error_scenarios`, {days} days)\n\n"
             "Each forecast plus its own errors on each of the last days at the same time "
             "of day and lead, as the bidder plans on it, on the gates with every day "
             "known: CRPS (the point forecast's CRPS is its MAE on the same gates, beside "
             "it), pinball loss of the 10/50/90 % quantiles, and the share of prices inside "
             "the 10-90 % range (calibrated: 0.80); `spikes`, the share of next "
             f"intervals above ${SPIKE_AUD_PER_MWH:,.0f}, and the Brier score of the "
             "ensemble's probability of one (the share of its scenarios with one) beside "
             "the point forecast's (0 or 1; lower is better).\n\n")
    if scored:
        body = [[r["region"], r["forecast"], f"{r['ensemble_gates']:,}",
                 f"{r['price_crps_next_aud_per_mwh']:.1f}",
                 f"{r['price_mae_ensemble_gates_next_aud_per_mwh']:.1f}",
                 f"{r['price_crps_horizon_aud_per_mwh']:.1f}",
                 f"{r['price_mae_ensemble_gates_horizon_aud_per_mwh']:.1f}",
                 f"{r['price_pinball_q10_next_aud_per_mwh']:.1f}",
                 f"{r['price_pinball_q50_next_aud_per_mwh']:.1f}",
                 f"{r['price_pinball_q90_next_aud_per_mwh']:.1f}",
                 f"{r['price_coverage_10_90_next']:.2f}",
                 f"{r['price_coverage_10_90_horizon']:.2f}",
                 f"{r['spike_share_next']:.3f}", f"{r['spike_brier_next']:.4f}",
                 f"{r['spike_brier_point_next']:.4f}"] for r in scored]
        text += ("```\n" + text_table(
            ["region", "forecast", "gates", "CRPS next", "MAE next", "CRPS horizon",
             "MAE horizon", "pinball 10 %", "50 %", "90 %", "in 10-90 % next", "horizon",
             "spikes", "spike Brier", "point's"],
            body) + "\n```\n")
    else:
        text += (f"No gate: the span is not longer than {days} days (`mpc.scenario_days`).\n")
    (out_dir / "forecasts.md").write_text(text)
    return text


def write_impact_report(config: ScenarioConfig, rows: list[dict], out_dir: Path) -> str:
    """``impact.csv``, ``impact.md`` and ``impact.png`` in ``out_dir``; returns the
    markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pricemaker.report import text_table

    out_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(out_dir / "impact.csv", IMPACT_COLUMNS, rows)
    regions = list(dict.fromkeys(r["region"] for r in rows))
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, region in enumerate(regions):
        mine = sorted((r for r in rows if r["region"] == region), key=lambda r: r["power_mw"])
        q = [r["power_mw"] for r in mine]
        ax.plot(q, [r["median_change_aud_per_mwh"] for r in mine], marker="o", color=f"C{i}",
                label=f"{region} (median RRP ${mine[0]['median_rrp_aud_per_mwh']:.0f})")
        ax.fill_between(q, [r["q25_change_aud_per_mwh"] for r in mine],
                        [r["q75_change_aud_per_mwh"] for r in mine], color=f"C{i}", alpha=0.15)
    ax.axhline(0, color="grey", lw=0.8)
    ax.axvline(0, color="grey", lw=0.8)
    ax.set_xlabel("battery power (MW; + selling, - buying)")
    ax.set_ylabel("clearing price - no-battery price ($/MWh)")
    ax.set_title("The battery's price impact on the history-anchored market\n"
                 "(median over the span's intervals; band: quartiles)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_dir / "impact.png", dpi=110)
    plt.close(fig)
    powers = sorted({r["power_mw"] for r in rows})
    by = {(r["region"], r["power_mw"]): r for r in rows}
    body = [[region] + [f"{by[(region, q)]['median_change_aud_per_mwh']:+.1f} "
                        f"[{by[(region, q)]['q25_change_aud_per_mwh']:+.0f}, "
                        f"{by[(region, q)]['q75_change_aud_per_mwh']:+.0f}]" for q in powers]
            for region in regions]
    d = config.data
    text = (f"# The battery's price impact ({config.market.other_players} market, {d.start} .. "
            f"{d.end})\n\nClearing price minus the no-battery price ($/MWh), median "
            "[quartiles] over every interval, for the battery dispatched in full at each "
            "power (+ selling, - buying).\n\n```\n"
            + text_table(["region"] + [f"{q:+g} MW" for q in powers], body) + "\n```\n")
    (out_dir / "impact.md").write_text(text)
    return text
