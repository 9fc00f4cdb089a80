"""The experiment behind ``pricemaker run``: every controller's distributed loop, for one
seed or several, then the oracle and the report (``comparison.json``, ``report.md``).

The loops themselves are :func:`pricemaker.launch.run_loop`; this module chooses the
seeds and the output folders, computes the perfect-foresight oracle once (it does not
depend on the seed), and writes one report per seed and, over several seeds, the mean
and spread of every figure.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from bidder.registry import CONTROLLERS
from foundation.config import load_config
from pricemaker.launch import run_loop

__all__ = ["RUN_FILES", "Experiment", "ExperimentResult", "run_experiment", "run_outputs"]

RUN_FILES = ("comparison.json", "report.md", "figures", "oracle.csv", "oracle_gap.csv")
"""What a run writes at the top of its directory besides a directory per controller or
seed and the live view's recordings."""


def run_outputs(out: Path) -> list[str]:
    """The entries of ``out`` an earlier run wrote (``--overwrite`` removes them all, so
    no stale figure, oracle or controller directory stays beside the new results)."""
    if not out.is_dir():
        return []
    return sorted(p.name for p in out.iterdir() if p.name in RUN_FILES or p.name in CONTROLLERS
                  or p.name.startswith(("seed-", "recording")))

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Experiment:
    """What ``pricemaker run`` was asked to do."""

    config: Path
    controllers: tuple[str, ...]
    out: Path
    seeds: int = 1
    first_seed: int | None = None
    """None: the config's seed."""
    service_args: tuple[str, ...] = ()
    """Flags passed to every service (accounting, clock)."""
    accounting: str | None = None
    report: bool = True
    figures: bool = True
    verbose: bool = False
    view: tuple[str, ...] | None = ()
    """The live views' ``--rerun`` words (``()``: each loop saves its recording; None: no view)."""


@dataclass
class ExperimentResult:
    outputs: dict[str, Path] = field(default_factory=dict)
    """Each controller's folder (of the last seed)."""
    comparison: dict | None = None
    """``comparison.json`` of the run (None with ``report=False``)."""
    report: Path | None = None


def run_experiment(exp: Experiment) -> ExperimentResult:
    """Run every seed's loops and write the reports. Raises
    :class:`~pricemaker.launch.RunFailed` when a service fails."""
    base = load_config(exp.config, **({"accounting": exp.accounting} if exp.accounting else {}))
    first = base.seed if exp.first_seed is None else exp.first_seed
    seeds = list(range(first, first + exp.seeds))
    result = ExperimentResult()
    per_seed: dict[int, dict] = {}
    oracle = None
    for seed in seeds:
        out_dir = exp.out if len(seeds) == 1 else exp.out / f"seed-{seed}"
        result.outputs = run_loop(exp.config, exp.controllers, out_dir,
                                  extra_args=[*exp.service_args, "--seed", str(seed)],
                                  verbose=exp.verbose, figures=exp.figures,
                                  view=None if exp.view is None else list(exp.view))
        if exp.report:
            from market_emulator.oracle import solve_oracle
            from market_emulator.scenario import build_scenario
            from pricemaker.report import write_report

            config = msgspec.structs.replace(base, seed=seed)
            if oracle is None:
                oracle = solve_oracle(build_scenario(config))
            per_seed[seed] = write_report(config, out_dir, list(exp.controllers), oracle=oracle)
    if exp.report:
        if len(seeds) > 1:
            from pricemaker.report import write_seeds_report

            result.comparison = write_seeds_report(base, exp.out, per_seed)
        else:
            result.comparison = per_seed[seeds[0]]
        result.report = exp.out / "report.md"
    return result
