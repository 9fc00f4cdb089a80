"""Market-power sweep (``pricemaker sweep``): how each controller fares as the battery grows.

A grid of regions x battery power (MW) x duration (hours of energy at full power); at
each point every controller runs the scenario in one process (the in-process run: the
benchmark's fast path, no I/O but the summary), and the perfect-foresight oracle gives
the ceiling. Points run in a pool of spawned processes, one per core.

Per point and controller: revenue per day, the share of bid MW cleared, and the price
impact: the mean of |clearing price - no-battery price| over the intervals where the
battery was dispatched ($/MWh); and the intervals where the MPC found no plan (no bid
was made: proxsuite hit its iteration limit). Writes ``sweep.csv`` (one row per point and controller)
and ``sweep-<region>.png`` (the three against power, one line per controller and
duration).
"""

from __future__ import annotations

import csv
import logging
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import msgspec
import numpy as np

from foundation.config import ScenarioConfig

__all__ = ["COLUMNS", "sized", "sweep", "sweep_table"]

log = logging.getLogger(__name__)

COLUMNS = ("region", "power_mw", "duration_h", "energy_mwh", "controller", "learns", "supervisor",
           "seed", "revenue_per_day_aud", "ratio_to_oracle", "ratio_to_supervisor",
           "cleared_share", "price_impact_aud_per_mwh", "no_battery_unserved_share",
           "violations_before_shield_share", "violations_after_shield", "mpc_failures")


def sized(config: ScenarioConfig, region: str, power_mw: float, duration_h: float
          ) -> ScenarioConfig:
    """The config with another region and a battery of ``power_mw`` x ``duration_h``."""
    b = config.battery
    battery = msgspec.structs.replace(
        b, max_discharge_mw=power_mw, max_charge_mw=power_mw,
        energy_capacity_mwh=power_mw * duration_h,
        initial_soe_mwh=min(b.initial_soe_mwh, power_mw * duration_h),
        soe_min_mwh=min(b.soe_min_mwh, power_mw * duration_h))
    data = msgspec.structs.replace(config.data, region=region)
    cfg = msgspec.structs.replace(config, battery=battery, data=data)
    return msgspec.convert(msgspec.to_builtins(cfg), ScenarioConfig)  # validated


@dataclass(frozen=True)
class _Point:
    config: ScenarioConfig
    region: str
    power_mw: float
    duration_h: float
    controllers: tuple[str, ...]
    seeds: int = 1


def _run_point(p: _Point) -> list[dict]:
    from bidder.registry import describe
    from market_emulator.oracle import solve_oracle
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    cfg = sized(p.config, p.region, p.power_mw, p.duration_h)
    scenario = build_scenario(cfg)
    n = scenario.n_intervals
    base = scenario.no_battery_price_aud_per_mwh[:n]
    unserved = float(np.mean(scenario.no_battery_unserved_mw[:n] > 0))
    oracle = solve_oracle(scenario).revenue_per_day_aud
    rows = []
    common = {"region": p.region, "power_mw": p.power_mw, "duration_h": p.duration_h,
              "energy_mwh": p.power_mw * p.duration_h, "no_battery_unserved_share": unserved}
    revenue: dict[tuple[str, int], float] = {}
    for c in p.controllers:
        info = describe(c)
        # A policy learner explores with its seed; the others are deterministic: one run.
        seeds = range(cfg.seed, cfg.seed + (p.seeds if info["learns"] == "policy" else 1))
        for seed in seeds:
            run_cfg = msgspec.structs.replace(cfg, seed=seed)
            result = run_simulation(build_scenario(run_cfg), controller_for(
                c, build_scenario(run_cfg)))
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
                         "ratio_to_supervisor": s["revenue_per_day_aud"] / sup_rev
                         if sup_rev else None,
                         "cleared_share": s["cleared_share"], "price_impact_aud_per_mwh": impact,
                         "violations_before_shield_share": s["violations_before_shield_share"],
                         "violations_after_shield": s["violations_after_shield"],
                         "mpc_failures": s.get("mpc_failures", 0)})
    rows.append({**common, "controller": "oracle", "learns": "none", "supervisor": "",
                 "seed": cfg.seed, "revenue_per_day_aud": oracle, "ratio_to_oracle": 1.0,
                 "ratio_to_supervisor": None, "cleared_share": None,
                 "price_impact_aud_per_mwh": None, "violations_before_shield_share": None,
                 "violations_after_shield": 0, "mpc_failures": 0})
    return rows


def sweep(config: ScenarioConfig, out_dir: Path, *, regions: tuple[str, ...],
          powers_mw: tuple[float, ...], durations_h: tuple[float, ...],
          controllers: tuple[str, ...], workers: int | None = None,
          seeds: int = 1) -> list[dict]:
    """Every grid point (its controllers, each learner's supervisor added) in a pool of
    spawned processes; ``seeds`` runs of each policy learner."""
    from bidder.registry import with_supervisors

    out_dir.mkdir(parents=True, exist_ok=True)
    controllers = with_supervisors(controllers)
    points = [_Point(config, r, p, d, controllers, seeds) for r in regions for p in powers_mw
              for d in durations_h]
    workers = workers or min(len(points), os.cpu_count() or 1)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        rows = [row for point in pool.map(_run_point, points) for row in point]
    with (out_dir / "sweep.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    for region in regions:
        _plot(out_dir / f"sweep-{region}.png", region,
              [r for r in rows if r["region"] == region], durations_h)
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


def sweep_table(rows: list[dict]) -> str:
    """The sweep for the terminal: one row per grid point and controller (mean ± standard
    deviation over seeds where there are several)."""
    from pricemaker.report import spread, text_table

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["region"], r["power_mw"], r["duration_h"], r["controller"]),
                          []).append(r)

    def cell(vals: list, fmt: str) -> str:
        vals = [v for v in vals if v is not None]
        if not vals:
            return "–"
        d = spread(vals)
        return format(d["mean"], fmt) + (f" ± {format(d['std'], fmt)}" if d["n"] > 1 else "")

    body = [[region, f"{pw:g}", f"{dh:g}", c, str(len(g)),
             cell([r["revenue_per_day_aud"] for r in g], ",.0f"),
             cell([r["ratio_to_oracle"] for r in g], ".1%"),
             cell([r["ratio_to_supervisor"] for r in g], ".3f"),
             cell([r["cleared_share"] for r in g], ".0%"),
             str(sum(r["mpc_failures"] for r in g))]
            for (region, pw, dh, c), g in groups.items()]
    return text_table(["region", "MW", "hours", "controller", "runs", "$/day", "of oracle",
                       "x supervisor", "cleared", "failed plans"], body)
