"""Market-power sweep (``pricemaker sweep``): how each controller fares as the battery grows.

A grid of regions x battery power (MW) x duration (hours of energy at full power); at
each point every controller runs the scenario in one process (the in-process run: the
benchmark's fast path, no I/O but the summary), and the perfect-foresight oracle gives
the ceiling. Points run in a pool of spawned processes, one per core.

A fourth axis, ``forecasts``, runs every point under each ``mpc.forecast`` (the
forecast's MAE, overall and on the top 1 % of prices, is in each row), and a fifth,
``bids``, under each bid form (``mpc.bids``: ``pair``; ``curve``, the curve at the value
of stored energy with the config's ``mpc.curve``; ``supply``, the curve as a
price-maker's supply function; ``bands``, the curve in the NEM's day bands): a
controller runs only under the forms it makes; and a sixth, ``uncertainty``, plans on the
point forecast (``none``) or on its error scenarios (``error_scenarios``,
:mod:`bidder.scenarios`): only the exact MPCs plan on them.

Per point and controller: revenue per day, its share of the oracle's and its ratio to
the best MPC of the point (``ratio_to_best_mpc``: what a learner must beat), the share
of bid MW cleared, the price impact: the mean of |clearing price - no-battery price| over
the intervals where the battery was dispatched ($/MWh); the intervals where the MPC found
no plan (no bid was made: proxsuite hit its iteration limit); the risk figures of
:func:`foundation.records.risk` (worst day, 10th percentile of daily revenue, bad trades);
and the gap to the oracle (its revenue minus the controller's, AUD per day) split at the
spikes: ``gap_in_spikes_aud_per_day`` over the intervals whose no-battery price is at
least $300/MWh (:data:`pricemaker.diagnostics.SPIKE_AUD_PER_MWH`; their share of the
span is ``spike_intervals_share``), ``gap_outside_spikes_aud_per_day`` over the rest
(the two add up to the oracle's revenue per day minus the controller's; by every price
band: ``pricemaker run``'s report and ``oracle_gap.csv``). Writes ``sweep.csv`` (one row per point and controller)
and ``sweep-<region>.png`` (the three against power, one line per controller and
duration; for a sweep of one battery, each controller by bid form instead: its share of
the oracle, and what it loses in the spikes and elsewhere).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from foundation.config import ScenarioConfig
from pricemaker.executor import Executor, LocalExecutor, Progress, TasksFailed, split_failures

__all__ = ["COLUMNS", "sized", "sweep", "sweep_table"]

log = logging.getLogger(__name__)

COLUMNS = ("region", "power_mw", "duration_h", "energy_mwh", "forecast", "bids", "uncertainty",
           "forecast_mae_aud_per_mwh", "forecast_mae_top1pct_aud_per_mwh", "controller",
           "learns", "supervisor", "seed", "revenue_per_day_aud", "ratio_to_oracle",
           "ratio_to_supervisor", "ratio_to_best_mpc", "cleared_share",
           "price_impact_aud_per_mwh", "no_battery_unserved_share",
           "violations_before_shield_share", "violations_after_shield", "mpc_failures",
           "worst_day_aud", "daily_revenue_p10_aud", "bought_above_tenth_cap_share",
           "sold_below_zero_share", "spike_intervals_share", "gap_in_spikes_aud_per_day",
           "gap_outside_spikes_aud_per_day", "curve_purchase_limit")


BID_FORMS = ("pair", "curve", "supply", "bands")
"""The ``bids`` axis: ``supply`` is ``mpc.bids: curve`` with ``mpc.curve: supply``;
``bands``, ``mpc.bids: bands`` (the config's ``mpc.curve`` in the NEM's day bands)."""


def sized(config: ScenarioConfig, region: str, power_mw: float, duration_h: float,
          forecast: str | None = None, bids: str | None = None,
          uncertainty: str | None = None) -> ScenarioConfig:
    """The config with another region, a battery of ``power_mw`` x ``duration_h`` and
    (given) another ``mpc.forecast``, bid form (:data:`BID_FORMS`) and
    ``mpc.uncertainty``."""
    b = config.battery
    battery = msgspec.structs.replace(
        b, max_discharge_mw=power_mw, max_charge_mw=power_mw,
        energy_capacity_mwh=power_mw * duration_h,
        initial_soe_mwh=min(b.initial_soe_mwh, power_mw * duration_h),
        soe_min_mwh=min(b.soe_min_mwh, power_mw * duration_h))
    data = msgspec.structs.replace(config.data, region=region)
    mpc = config.mpc if forecast is None else msgspec.structs.replace(config.mpc,
                                                                      forecast=forecast)
    if bids is not None:
        mpc = msgspec.structs.replace(mpc, bids="curve" if bids == "supply" else bids,
                                      **({"curve": "supply"} if bids == "supply" else {}))
    if uncertainty is not None:
        mpc = msgspec.structs.replace(mpc, uncertainty=uncertainty)
    cfg = msgspec.structs.replace(config, battery=battery, data=data, mpc=mpc)
    return msgspec.convert(msgspec.to_builtins(cfg), ScenarioConfig)  # validated


@dataclass(frozen=True)
class _Point:
    config: ScenarioConfig
    region: str
    power_mw: float
    duration_h: float
    controllers: tuple[str, ...]
    seeds: int = 1
    forecast: str | None = None
    bids: str | None = None
    uncertainty: str | None = None


def _run_point(p: _Point) -> list[dict]:
    from bidder.registry import SPECS, describe
    from market_emulator.oracle import solve_oracle
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    from pricemaker.diagnostics import SPIKE_AUD_PER_MWH
    from pricemaker.uncertainty import forecast_mae

    cfg = sized(p.config, p.region, p.power_mw, p.duration_h, p.forecast, p.bids,
                p.uncertainty)
    form = ("supply" if cfg.mpc.bids == "curve" and cfg.mpc.curve == "supply"
            else cfg.mpc.bids)
    scenario = build_scenario(cfg)
    n = scenario.n_intervals
    base = scenario.no_battery_price_aud_per_mwh[:n]
    unserved = float(np.mean(scenario.no_battery_unserved_mw[:n] > 0))
    solved = solve_oracle(scenario)
    oracle = solved.revenue_per_day_aud
    spikes = base >= SPIKE_AUD_PER_MWH
    days = n * cfg.interval_hours / 24.0

    def gaps(revenue_aud: np.ndarray) -> dict[str, float]:
        gap = (np.asarray(solved.revenue_path_aud, float) - revenue_aud) / days
        return {"gap_in_spikes_aud_per_day": float(gap[spikes].sum()),
                "gap_outside_spikes_aud_per_day": float(gap[~spikes].sum())}

    rows = []
    mae, mae_top = forecast_mae(scenario)
    common = {"region": p.region, "power_mw": p.power_mw, "duration_h": p.duration_h,
              "energy_mwh": p.power_mw * p.duration_h, "forecast": cfg.mpc.forecast,
              "bids": form, "uncertainty": cfg.mpc.uncertainty,
              "forecast_mae_aud_per_mwh": mae, "forecast_mae_top1pct_aud_per_mwh": mae_top,
              "no_battery_unserved_share": unserved,
              "spike_intervals_share": float(spikes.mean()) if n else 0.0,
              "curve_purchase_limit": cfg.mpc.curve_purchase_limit}
    revenue: dict[tuple[str, int], float] = {}
    makes = cfg.mpc.bids
    for c in p.controllers:
        if makes not in SPECS[c].bid_forms:
            continue  # (it makes no such bid: its row is under the pair)
        if cfg.mpc.uncertainty not in SPECS[c].uncertainty:
            continue  # (it plans on the point forecast: its row is under none)
        info = describe(c)
        # A policy learner explores with its seed; the others are deterministic: one run.
        seeds = range(cfg.seed, cfg.seed + (p.seeds if info["learns"] == "policy" else 1))
        for seed in seeds:
            run_cfg = msgspec.structs.replace(cfg, seed=seed)
            # The forecasts do not depend on the seed: the point's scenario, reseeded.
            run_scenario = dataclasses.replace(scenario, config=run_cfg)
            result = run_simulation(run_scenario, controller_for(c, run_scenario))
            s = result.summary
            revenue[(c, seed)] = s["revenue_per_day_aud"]
            sup = info["supervisor"]
            sup_rev = revenue.get((sup, seed), revenue.get((sup, cfg.seed))) if sup else None
            moved = [(r.clearing_price_aud_per_mwh, b) for r, b in zip(result.records, base)
                     if r.dispatched_power_mw != 0.0]
            impact = float(np.mean([abs(a - b) for a, b in moved])) if moved else 0.0
            rows.append({**common, "controller": c, **info, "seed": seed,
                         "revenue_per_day_aud": s["revenue_per_day_aud"],
                         "ratio_to_oracle": s["revenue_per_day_aud"] / oracle if oracle else None,
                         # A ratio to a revenue that is not positive says nothing.
                         "ratio_to_supervisor": s["revenue_per_day_aud"] / sup_rev
                         if sup_rev and sup_rev > 0 else None,
                         "cleared_share": s["cleared_share"], "price_impact_aud_per_mwh": impact,
                         "violations_before_shield_share": s["violations_before_shield_share"],
                         "violations_after_shield": s["violations_after_shield"],
                         "mpc_failures": s.get("mpc_failures", 0),
                         **{k: s["risk"].get(k) for k in _RISK},
                         **gaps(np.array([r.revenue_aud for r in result.records]))})
    # The best MPC at this point (no policy learner; the same forecast): what a learner
    # must beat to earn its keep.
    mpcs = [r["revenue_per_day_aud"] for r in rows if r["learns"] not in ("policy", "value")]
    best = max(mpcs) if mpcs else None
    for r in rows:
        r["ratio_to_best_mpc"] = r["revenue_per_day_aud"] / best if best and best > 0 else None
    rows.append({**common, "controller": "oracle", "learns": "none", "supervisor": "",
                 "seed": cfg.seed, "revenue_per_day_aud": oracle, "ratio_to_oracle": 1.0,
                 "ratio_to_supervisor": None,
                 "ratio_to_best_mpc": oracle / best if best and best > 0 else None,
                 "cleared_share": None, "price_impact_aud_per_mwh": None,
                 "violations_before_shield_share": None, "violations_after_shield": 0,
                 "mpc_failures": 0, **dict.fromkeys(_RISK),
                 "gap_in_spikes_aud_per_day": 0.0, "gap_outside_spikes_aud_per_day": 0.0})
    return rows


_RISK = ("worst_day_aud", "daily_revenue_p10_aud", "bought_above_tenth_cap_share",
         "sold_below_zero_share")


def sweep(config: ScenarioConfig, out_dir: Path, *, regions: tuple[str, ...],
          powers_mw: tuple[float, ...], durations_h: tuple[float, ...],
          controllers: tuple[str, ...], workers: int | None = None,
          seeds: int = 1, forecasts: tuple[str, ...] | None = None,
          bids: tuple[str, ...] | None = None,
          uncertainty: tuple[str, ...] | None = None,
          executor: Executor | None = None, progress: Progress | None = None) -> list[dict]:
    """Every grid point (its controllers, each learner's supervisor added) one task of
    ``executor`` (default: a local pool of ``workers`` spawned processes); ``seeds`` runs
    of each policy learner; ``forecasts``, an axis of ``mpc.forecast``, ``bids`` one of
    bid forms (:data:`BID_FORMS`; None: the config's), ``uncertainty`` one of
    ``mpc.uncertainty``. A point that fails is left out of sweep.csv and reported: after writing
    the rest, :class:`~pricemaker.executor.TasksFailed` names it."""
    from bidder.registry import with_supervisors

    out_dir.mkdir(parents=True, exist_ok=True)
    controllers = with_supervisors(controllers)
    points = [_Point(config, r, p, d, controllers, seeds, f, b, u) for r in regions
              for f in (forecasts or (None,)) for b in (bids or (None,))
              for u in (uncertainty or (None,))
              for p in powers_mw for d in durations_h]
    labels = [f"{p.region}{f' {p.forecast}' if p.forecast else ''}"
              f"{f' {p.bids}' if p.bids else ''}"
              f"{f' {p.uncertainty}' if p.uncertainty else ''} {p.power_mw:g} MW x "
              f"{p.duration_h:g} h" for p in points]
    results = (executor or LocalExecutor(workers)).run(_run_point, points, labels, progress)
    done, failures = split_failures(results)
    rows = [row for point in done for row in point]
    with (out_dir / "sweep.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    axis = forecasts or (None,)
    for region in regions:
        for f in axis:  # one figure per forecast when there are several
            # (with a bids or uncertainty axis, the figure is of its first value)
            mine = [r for r in rows if r["region"] == region and (f is None or r["forecast"] == f)
                    and (bids is None or r["bids"] == bids[0])
                    and (uncertainty is None or r["uncertainty"] == uncertainty[0])]
            name = f"sweep-{region}.png" if len(axis) == 1 else f"sweep-{region}-{f}.png"
            title = region if len(axis) == 1 else f"{region}, forecast {f}"
            if len(powers_mw) == 1 and len(durations_h) == 1:
                # One battery: nothing to draw against power; every bid form and
                # uncertainty side by side instead.
                at = [r for r in rows if r["region"] == region
                      and (f is None or r["forecast"] == f)]
                if at:
                    _bars(out_dir / name, title, at)
            elif mine:
                _plot(out_dir / name, title, mine, durations_h)
    if failures:
        raise TasksFailed(failures, rows)
    return rows


def _plot(path: Path, region: str, rows: list[dict], durations_h: tuple[float, ...]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    panels = (("revenue_per_day_aud", "revenue per day (AUD)"),
              ("cleared_share", "share of bid MW cleared"),
              ("price_impact_aud_per_mwh", "price impact when dispatched ($/MWh)"))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    styles = ["-", "--", ":", "-."]
    for ax, (key, label) in zip(axes, panels, strict=True):
        for ci, c in enumerate(controllers):
            for di, d in enumerate(durations_h):
                by_power: dict[float, list[float]] = {}
                for r in rows:
                    if r["controller"] == c and r["duration_h"] == d and r[key] is not None:
                        by_power.setdefault(r["power_mw"], []).append(r[key])
                pts = sorted((pw, float(np.mean(v))) for pw, v in by_power.items())
                if pts:
                    ax.plot(*zip(*pts), styles[di % len(styles)], marker="o", color=f"C{ci}",
                            label=f"{c}, {d:g} h")
        ax.set_xlabel("battery power (MW)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{region}: market power sweep")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bars(path: Path, title: str, rows: list[dict]) -> None:
    """One battery's sweep: per bid form (and uncertainty), each controller's share of
    the oracle (mean over seeds), and what it loses against the oracle in the spikes and
    elsewhere (AUD per day)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    forms = list(dict.fromkeys((r["bids"], r["uncertainty"]) for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows if r["controller"] != "oracle"))

    def mean(c: str, form: tuple, key: str) -> float | None:
        v = [r[key] for r in rows if r["controller"] == c and (r["bids"], r["uncertainty"]) == form
             and r[key] is not None]
        return float(np.mean(v)) if v else None

    fig, (share, lost) = plt.subplots(1, 2, figsize=(15, 5.2))
    width = 0.8 / max(len(controllers), 1)
    x = np.arange(len(forms))
    for i, c in enumerate(controllers):
        ys = [mean(c, fm, "ratio_to_oracle") for fm in forms]
        pos = x + (i - (len(controllers) - 1) / 2) * width
        bars = share.bar(pos, [100 * y if y is not None else 0.0 for y in ys], width,
                         label=c, color=f"C{i}")
        for b, y in zip(bars, ys, strict=True):
            if y is not None:
                share.annotate(f"{100 * y:.1f}", (b.get_x() + b.get_width() / 2, b.get_height()),
                               ha="center", va="bottom", fontsize=7)
        spikes = [mean(c, fm, "gap_in_spikes_aud_per_day") or 0.0 for fm in forms]
        other = [mean(c, fm, "gap_outside_spikes_aud_per_day") or 0.0 for fm in forms]
        lost.bar(pos, np.array(spikes) / 1e3, width, color=f"C{i}", label=f"{c}: spikes")
        lost.bar(pos, np.array(other) / 1e3, width, bottom=np.array(spikes) / 1e3,
                 color=f"C{i}", alpha=0.45, label=f"{c}: elsewhere")
    labels = [b if u in ("none", "") else f"{b}\n{u}" for b, u in forms]
    for ax in (share, lost):
        ax.set_xticks(x, labels)
        ax.set_xlabel("bid form")
        ax.grid(alpha=0.3, axis="y")
    share.set_ylabel("share of the oracle (%)")
    share.legend(fontsize=7)
    lost.set_ylabel("lost against the oracle (k AUD per day)")
    lost.set_title("in the spikes (no-battery price >= $300/MWh, solid) and elsewhere (light)",
                   fontsize=9)
    lost.axhline(0, color="grey", linewidth=0.6)
    lost.legend(fontsize=7, ncol=len(controllers), loc="upper center",
                bbox_to_anchor=(0.5, -0.28))
    fig.suptitle(f"{title}: each controller by bid form")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_table(rows: list[dict]) -> str:
    """The sweep for the terminal: one row per grid point and controller (mean ± standard
    deviation over seeds where there are several)."""
    from pricemaker.report import spread, text_table

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["region"], r.get("forecast", ""), r.get("bids", ""),
                           r.get("uncertainty", ""), r["power_mw"], r["duration_h"],
                           r["controller"]), []).append(r)

    def cell(vals: list, fmt: str) -> str:
        vals = [v for v in vals if v is not None]
        if not vals:
            return "–"
        d = spread(vals)
        return format(d["mean"], fmt) + (f" ± {format(d['std'], fmt)}" if d["n"] > 1 else "")

    body = [[region, forecast, bids, unc, f"{pw:g}", f"{dh:g}", c, str(len(g)),
             cell([r["revenue_per_day_aud"] for r in g], ",.0f"),
             cell([r["ratio_to_oracle"] for r in g], ".1%"),
             cell([r.get("ratio_to_best_mpc") for r in g], ".3f"),
             cell([r["ratio_to_supervisor"] for r in g], ".3f"),
             cell([r.get("worst_day_aud") for r in g], ",.0f"),
             cell([r.get("gap_in_spikes_aud_per_day") for r in g], ",.0f"),
             cell([r.get("gap_outside_spikes_aud_per_day") for r in g], ",.0f"),
             cell([r["cleared_share"] for r in g], ".0%"),
             str(sum(r["mpc_failures"] for r in g))]
            for (region, forecast, bids, unc, pw, dh, c), g in groups.items()]
    return text_table(["region", "forecast", "bids", "uncertainty", "MW", "hours", "controller",
                       "runs", "$/day",
                       "of oracle", "x best MPC", "x supervisor", "worst day $", "lost in spikes $/day",
                       "lost elsewhere $/day", "cleared",
                       "failed plans"], body)
