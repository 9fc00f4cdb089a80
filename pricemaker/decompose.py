"""Where the oracle's last 20 % went (``pricemaker decompose``): from the secant
price-maker MPC to the oracle, one change at a time, each measured on the same span.

The steps (every one in one process, on the config's scenario; the learners over seeds):

1. ``mpc_pm_known``: the secant MPC on the known stack, offers $1 below its prediction
   (where the last session left the best controller);
2. exact planning on the true step function: ``mpc_dp_known`` with the same $1 pricing;
3. other offer pricing: 1 cent below the predicted price (``step``), or at the floor;
4. a value for the energy left at the horizon's end: the plan valued over 48 more
   intervals (H = 96), an upper bound for any learned terminal value;
5. the learned response instead of the known stack: ``mpc_dp_learned``;
6. the residual learner on it: ``residual_ac``;
7. the oracle (perfect foresight of demand and every offer, the whole span at once).

Writes ``decomposition.csv`` (one row per step: ``step``, ``controller``, ``change``,
``runs``, ``revenue_per_day_aud`` (mean), its standard deviation over seeds,
``ratio_to_oracle``, ``change_aud_per_day`` from the step before), ``decomposition.md``,
``decomposition.json`` (the same, each run's learner and learned-stack figures),
``daily.csv`` (each step's revenue per day of the run) and where each step's controller
loses against the oracle (:mod:`pricemaker.diagnostics`).
"""

from __future__ import annotations

import csv
import json
import logging
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import msgspec

from foundation.config import ScenarioConfig

__all__ = ["COLUMNS", "STEPS", "Step", "decompose"]

log = logging.getLogger(__name__)

COLUMNS = ("step", "controller", "change", "runs", "revenue_per_day_aud",
           "revenue_per_day_std_aud", "ratio_to_oracle", "change_aud_per_day")


@dataclass(frozen=True)
class Step:
    label: str
    """What changes at this step."""
    controller: str
    mpc: dict = field(default_factory=dict)
    """``mpc:`` fields changed from the config's."""
    seeded: bool = False
    """A policy learner: one run per seed."""


STEPS = (
    Step("the secant MPC on the known stack, $1 below its prediction", "mpc_pm_known"),
    Step("exact planning on the true step function (still $1 below)", "mpc_dp_known",
         {"offer_pricing": "margin"}),
    Step("offers 1 cent below the predicted price", "mpc_dp_known", {"offer_pricing": "step"}),
    Step("offers at the floor (the quantity always clears)", "mpc_dp_known",
         {"offer_pricing": "floor"}),
    Step("1 cent pricing, energy at the horizon's end valued by 48 more intervals (H = 96)",
         "mpc_dp_known", {"offer_pricing": "step", "horizon": 96}),
    Step("the learned response instead of the known stack", "mpc_dp_learned",
         {"offer_pricing": "step"}),
    Step("the residual learner on it", "residual_ac", {"offer_pricing": "step"}, seeded=True),
)


@dataclass(frozen=True)
class _Job:
    config: ScenarioConfig
    step: int
    seed: int


def _run(job: _Job) -> dict:
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import controller_for, run_simulation

    step = STEPS[job.step]
    mpc = msgspec.structs.replace(job.config.mpc, **step.mpc)
    cfg = msgspec.structs.replace(job.config, mpc=mpc, seed=job.seed)
    scenario = build_scenario(cfg)
    result = run_simulation(scenario, controller_for(step.controller, scenario))
    rows = [{"interval_end": r.interval_end, "revenue_aud": r.revenue_aud,
             "forecast_price_aud_per_mwh": r.forecast_price_aud_per_mwh,
             "no_battery_price_aud_per_mwh": r.no_battery_price_aud_per_mwh}
            for r in result.records]
    return {"step": job.step, "seed": job.seed,
            "revenue_per_day_aud": result.summary["revenue_per_day_aud"],
            "violations_after_shield": result.summary["violations_after_shield"],
            "learner": result.summary.get("learner"),
            "learned_stack": result.summary.get("learned_stack"), "rows": rows}


def decompose(config: ScenarioConfig, out_dir: Path, *, seeds: int = 3,
              workers: int | None = None) -> list[dict]:
    from market_emulator.oracle import solve_oracle
    from market_emulator.scenario import build_scenario
    from pricemaker.diagnostics import write_oracle_gap
    from pricemaker.report import spread

    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [_Job(config, i, config.seed + s) for i, step in enumerate(STEPS)
            for s in range(seeds if step.seeded else 1)]
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(_run, jobs))
    scenario = build_scenario(config)
    oracle = solve_oracle(scenario)
    rows: list[dict] = []
    previous = None
    for i, step in enumerate(STEPS):
        mine = [r for r in results if r["step"] == i]
        rev = spread([r["revenue_per_day_aud"] for r in mine])
        rows.append({"step": i + 1, "controller": step.controller, "change": step.label,
                     "runs": len(mine), "revenue_per_day_aud": rev["mean"],
                     "revenue_per_day_std_aud": rev["std"],
                     "ratio_to_oracle": rev["mean"] / oracle.revenue_per_day_aud,
                     "change_aud_per_day": None if previous is None else rev["mean"] - previous})
        previous = rev["mean"]
    rows.append({"step": len(STEPS) + 1, "controller": "oracle",
                 "change": "perfect foresight of demand and every offer, the whole span",
                 "runs": 1, "revenue_per_day_aud": oracle.revenue_per_day_aud,
                 "revenue_per_day_std_aud": 0.0, "ratio_to_oracle": 1.0,
                 "change_aud_per_day": oracle.revenue_per_day_aud - previous})
    with (out_dir / "decomposition.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    # Where each step loses against the oracle (the first seed of a learner).
    runs = {f"{i + 1}. {STEPS[i].controller}": next(r for r in results if r["step"] == i)["rows"]
            for i in range(len(STEPS))}
    write_oracle_gap(out_dir, oracle, runs, interval_hours=config.interval_hours,
                     interval_end=[r["interval_end"] for r in next(iter(runs.values()))])
    _daily(out_dir / "daily.csv", results, config)
    (out_dir / "decomposition.json").write_text(json.dumps(
        {"rows": rows, "oracle_soe_step_mwh": oracle.soe_step_mwh,
         "oracle_grid_change": oracle.grid_change,
         "violations_after_shield": sum(r["violations_after_shield"] for r in results),
         "runs": [{k: r[k] for k in ("step", "seed", "revenue_per_day_aud", "learner",
                                     "learned_stack")} for r in results]},
        indent=2) + "\n")
    (out_dir / "decomposition.md").write_text(_markdown(config, rows, oracle))
    return rows


def _daily(path: Path, results: list[dict], config: ScenarioConfig) -> None:
    """``daily.csv``: each step's revenue per day of the run (AUD; a learner's first seed),
    one column per step: where the days' gains and losses lie."""
    per_day = int(round(24 / config.interval_hours))
    cols: dict[str, list[float]] = {}
    for i, step in enumerate(STEPS):
        rows = next(r for r in results if r["step"] == i)["rows"]
        rev = [float(r["revenue_aud"]) for r in rows]
        cols[f"{i + 1}_{step.controller}"] = [sum(rev[d:d + per_day])
                                              for d in range(0, len(rev), per_day)]
    first = next(r for r in results if r["step"] == 0)["rows"]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["day", "first_interval_end", *cols])
        for d in range(len(next(iter(cols.values())))):
            w.writerow([d + 1, first[d * per_day]["interval_end"],
                        *(c[d] for c in cols.values())])


def _markdown(config: ScenarioConfig, rows: list[dict], oracle) -> str:
    lines = [f"# {config.name}: from the secant MPC to the oracle", "",
             f"{config.data.region}, {config.data.start} .. {config.data.end}; revenue per "
             "day (clearing price × dispatched MW × interval hours). Learners: mean ± "
             f"standard deviation over seeds. The oracle's grid is {oracle.soe_step_mwh:.3f} "
             f"MWh (twice that step gives {oracle.grid_change:.2%} less).", "",
             "| step | controller | change | AUD/day | of the oracle | change AUD/day |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        rev = f"{r['revenue_per_day_aud']:,.0f}"
        if r["runs"] > 1:
            rev += f" ± {r['revenue_per_day_std_aud']:,.0f}"
        change = "–" if r["change_aud_per_day"] is None else f"{r['change_aud_per_day']:+,.0f}"
        lines.append(f"| {r['step']} | `{r['controller']}` | {r['change']} | {rev} | "
                     f"{r['ratio_to_oracle']:.1%} | {change} |")
    lines += ["", "Where each step loses against the oracle, by hour of day and by price "
              "band: `oracle_gap.csv`, `figures/oracle_gap.png`; the oracle's dispatch: "
              "`oracle.csv`.", ""]
    return "\n".join(lines)
