"""Held-out evaluation (``pricemaker heldout``): learn on the first months, freeze, and
evaluate on months the controller never saw.

For each learned controller and seed, in one process: run the training span (the
config's start to ``split``) learning as usual; freeze (the learner: its actor's mean,
no exploration, no updates, the risk factor it ended with; the learned price response:
as learned); run the test span (after ``split`` to the config's end) with a fresh plant.
The non-learning controllers run on both spans for reference, and the perfect-foresight
oracle gives each span's ceiling. Each run is one task of an executor
(:mod:`pricemaker.executor`: a local pool of spawned processes, one per core, or Ray).

Writes ``heldout.json`` and ``heldout.md``: per controller and span, revenue per day
(mean, standard deviation, min, max over seeds; a deterministic controller has spread
0), its share of the oracle, and the gap (test minus train).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import msgspec

from foundation.config import ConfigError, ScenarioConfig
from pricemaker.executor import Executor, LocalExecutor, Progress, TasksFailed, split_failures

__all__ = ["heldout", "split_config"]

log = logging.getLogger(__name__)

LEARNING = ("supervised_ac", "supervised_ac_pm", "residual_ac", "mpc_pm_learned",
            "mpc_dp_learned")
"""Controllers that learn (a policy, or their model of the market): frozen for the test."""
REFERENCE = ("mpc", "mpc_pm_known", "mpc_dp_known")
POLICY = ("supervised_ac", "supervised_ac_pm", "residual_ac")
"""The learners that explore with their seed (run ``seeds`` times)."""


def split_config(config: ScenarioConfig, split: datetime) -> tuple[ScenarioConfig, ScenarioConfig]:
    """The training span (start .. split) and the test span (the interval after split .. end)."""
    if not config.data.start < split < config.data.end:
        raise ConfigError(f"--split {split} must fall inside the scenario's span "
                          f"({config.data.start} .. {config.data.end})")
    step = timedelta(minutes=config.data.resolution_min)
    data = config.data
    train = msgspec.structs.replace(config, data=msgspec.structs.replace(data, end=split))
    test = msgspec.structs.replace(config, data=msgspec.structs.replace(data, start=split + step))
    return train, test


@dataclass(frozen=True)
class _Job:
    config: ScenarioConfig
    controller: str
    seed: int
    split: datetime


def _run(job: _Job) -> dict:
    """One controller and seed: train, freeze, test (in a fresh process)."""
    from bidder.controller import Learner
    from bidder.registry import make_controller
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import run_simulation

    cfg = msgspec.structs.replace(job.config, seed=job.seed)
    train_cfg, test_cfg = split_config(cfg, job.split)
    ctrl = make_controller(job.controller, train_cfg)
    train = run_simulation(build_scenario(train_cfg), ctrl).summary
    if isinstance(ctrl, Learner):
        ctrl.freeze()
    else:  # a reference controller: nothing to freeze, a fresh one for the test span
        ctrl = make_controller(job.controller, test_cfg)
    test = run_simulation(build_scenario(test_cfg), ctrl).summary
    keep = ("revenue_per_day_aud", "cleared_share", "violations_before_shield_share",
            "violations_after_shield", "days", "intervals")
    return {"controller": job.controller, "seed": job.seed,
            "train": {k: train[k] for k in keep}, "test": {k: test[k] for k in keep}}


def heldout(config: ScenarioConfig, split: datetime, out_dir: Path, *,
            controllers: tuple[str, ...] = LEARNING + REFERENCE, seeds: int = 3,
            workers: int | None = None, executor: Executor | None = None,
            progress: Progress | None = None) -> dict:
    from market_emulator.oracle import solve_oracle
    from market_emulator.scenario import build_scenario
    from pricemaker.report import spread

    out_dir.mkdir(parents=True, exist_ok=True)
    train_cfg, test_cfg = split_config(config, split)
    from bidder.registry import describe, with_supervisors

    controllers = with_supervisors(controllers)
    jobs = [_Job(config, c, config.seed + s, split) for c in controllers
            for s in range(seeds if c in POLICY else 1)]
    # Each controller and seed one task (a local pool of spawned processes by default: no
    # torch or solver state crosses a fork). A failed one is named, after the others ran;
    # nothing is written then, since every figure compares the runs.
    labels = [f"{j.controller} seed {j.seed}" for j in jobs]
    results, failures = split_failures(
        (executor or LocalExecutor(workers)).run(_run, jobs, labels, progress))
    if failures:
        raise TasksFailed(failures, results)
    oracle = {span: solve_oracle(build_scenario(c)).revenue_per_day_aud
              for span, c in (("train", train_cfg), ("test", test_cfg))}
    out: dict[str, object] = {
        "split": split.isoformat(),
        "train_span": [str(train_cfg.data.start), str(train_cfg.data.end)],
        "test_span": [str(test_cfg.data.start), str(test_cfg.data.end)],
        "oracle_revenue_per_day_aud": oracle,
        "accounting": config.accounting,
        "controllers": {},
    }
    for c in controllers:
        mine = [r for r in results if r["controller"] == c]
        entry: dict[str, object] = {**describe(c), "frozen": c in LEARNING,
                                    "seeds": [r["seed"] for r in mine]}
        for span in ("train", "test"):
            rev = [r[span]["revenue_per_day_aud"] for r in mine]
            entry[span] = {
                "revenue_per_day_aud": spread(rev),
                "ratio_to_oracle": spread([v / oracle[span] for v in rev]),
                "cleared_share": spread([r[span]["cleared_share"] for r in mine]),
                "violations_after_shield": int(sum(r[span]["violations_after_shield"]
                                                   for r in mine)),
            }
        entry["gap_revenue_per_day_aud"] = spread(
            [r["test"]["revenue_per_day_aud"] - r["train"]["revenue_per_day_aud"] for r in mine])
        entry["gap_ratio_to_oracle"] = spread(
            [r["test"]["revenue_per_day_aud"] / oracle["test"]
             - r["train"]["revenue_per_day_aud"] / oracle["train"] for r in mine])
        entry["runs"] = mine
        out["controllers"][c] = entry  # type: ignore[index]
    for c, entry in out["controllers"].items():  # type: ignore[union-attr]
        sup = entry["supervisor"]
        if sup and sup in out["controllers"]:  # type: ignore[operator]
            theirs = {r["seed"]: r["test"]["revenue_per_day_aud"]
                      for r in out["controllers"][sup]["runs"]}  # type: ignore[index]
            ratios = [r["test"]["revenue_per_day_aud"] / theirs.get(r["seed"], next(iter(
                theirs.values()))) for r in entry["runs"]]
            entry["test_ratio_to_supervisor"] = spread(ratios)
    (out_dir / "heldout.json").write_text(json.dumps(out, indent=2) + "\n")
    (out_dir / "heldout.md").write_text(_markdown(out))
    return out


def _markdown(out: dict) -> str:
    def cell(d: dict, fmt: str) -> str:
        s = format(d["mean"], fmt)
        if d["n"] == 1 or d["std"] <= 1e-9 * max(abs(d["mean"]), 1.0):
            return s  # one run, or a deterministic controller: no spread
        return f"{s} ± {format(d['std'], fmt.replace('+', ''))}"

    o = out["oracle_revenue_per_day_aud"]
    lines = [
        "# Held-out evaluation",
        "",
        f"Trained on {out['train_span'][0]} .. {out['train_span'][1]}, frozen, evaluated on "
        f"{out['test_span'][0]} .. {out['test_span'][1]} (accounting `{out['accounting']}`). "
        "Revenue per day (AUD), mean ± standard deviation over seeds for the learned "
        "controllers (a single value: one run, or no spread); the oracle is perfect "
        f"foresight on each span ({o['train']:,.0f} and {o['test']:,.0f} AUD/day).",
        "",
        "| controller | learns | seeds | train $/day | train / oracle | test $/day | "
        "test / oracle | test × supervisor | gap $/day (test − train) | gap in oracle share |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, e in out["controllers"].items():
        sup = e.get("test_ratio_to_supervisor")
        lines.append(
            f"| {c} | {e['learns']} | {len(e['seeds'])} | "
            f"{cell(e['train']['revenue_per_day_aud'], ',.0f')} | "
            f"{cell(e['train']['ratio_to_oracle'], '.1%')} | "
            f"{cell(e['test']['revenue_per_day_aud'], ',.0f')} | "
            f"{cell(e['test']['ratio_to_oracle'], '.1%')} | "
            f"{cell(sup, '.4f') + ' × ' + e['supervisor'] if sup else '–'} | "
            f"{cell(e['gap_revenue_per_day_aud'], ',.0f')} | "
            f"{cell(e['gap_ratio_to_oracle'], '+.1%')} |")
    lines += ["", "The months differ (prices in August–October are not June–July's), so the "
              "fair comparison is each controller's share of the oracle on the same span, "
              "and the learned controllers against the reference ones on the test months.",
              ""]
    return "\n".join(lines)
