"""Benchmark of the foundation: prints figures, asserts nothing (run: ``make bench``).

1. Clearing time per interval, ours and nempy's, on the same stacks (the paper's 32
   offers plus the battery, at the paper run's demands).
2. MPC solve time (median, p99) at horizons 48 (30-minute, the paper) and 288 (5-minute
   data, 24 h), with each solver (``mpc.solver``: proxsuite dense, PIQP banded) and the
   exact HiGHS MILP, with the objective gap.
3. The whole paper MPC run's wall time (no outputs written, and with outputs).
4. The exact price-maker MPC (``mpc_dp_*``): its plan time per interval in the closed
   loop of the paper run at H=48, on the known and on the learned stack, and the residual
   learner's update time (one transition: store, then a batched critic and actor step).
   The paper learner's update (``supervised_ac``, one transition: four batch-1 steps), and
   the same through the TensorDict modules and torch.optim it replaced, alternated.
5. The offer curve at the value of stored energy, built from the plan each interval.
6. The exact MPC's plan on 32 price scenarios (``mpc.uncertainty: error_scenarios``)
   against its plan on the point forecast, alternated gate by gate.
7. The learner of the value of stored energy (``mpc_dp_value``): its decision time per
   interval in the closed loop of the history market, and at the gates where it refits
   its value (daily, over up to 28 days of samples): a decision slower than the lockstep
   clock's gate timeout (``clock.gate_timeout_s``, 2 s) is a bid the market no longer
   takes.

Targets on the 2-core machine: clearing >= 1,000x faster than nempy; MPC median <= 1 ms
at H=48; at H=288 median <= 5 ms and p99 <= 10 ms (the five-minute configs' solver,
PIQP); the paper MPC run <= 10 s; the exact MPC <= 5 ms per
interval at H=48; the paper learner's update <= 1 ms; the curve <= 5 ms an interval; the
plan on 32 scenarios <= 20 ms at H=48; the value learner's slowest decision (a refit)
well under the 2 s gate timeout. Section 2 runs twice: with the
portable solver builds the project uses (bit-reproducible) and with the solvers'
vectorised builds.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import msgspec
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bidder.mpc import PriceTakerMPC  # noqa: E402
from foundation.battery import soe_after  # noqa: E402
from foundation.config import load_config  # noqa: E402
from market_emulator.clearing import clear  # noqa: E402
from market_emulator.scenario import build_scenario  # noqa: E402
from pricemaker.simulate import controller_for, run_simulation, simulate  # noqa: E402
from tests.market_emulator.test_clearing_nempy import nempy_clear  # noqa: E402
from tests.reference.milp_mpc import solve_milp  # noqa: E402


def bench_clearing(paper, n_ours: int, n_nempy: int) -> None:
    s = build_scenario(paper)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, s.n_intervals, n_ours)
    bids = rng.uniform(-300, 300, n_ours)
    prices = s.no_battery_price_aud_per_mwh[idx]
    t0 = time.perf_counter()
    for i, b, p in zip(idx, bids, prices, strict=True):
        clear(s.offer_price_aud_per_mwh, s.offer_mw, float(s.demand_mw[i]),
              bid_price_aud_per_mwh=float(p), bid_power_mw=float(b),
              cap_aud_per_mwh=float(s.cap_aud_per_mwh[i]),
              floor_aud_per_mwh=float(s.floor_aud_per_mwh[i]))
    ours = (time.perf_counter() - t0) / n_ours
    # Batched: the no-battery forecast of every row in one call.
    from market_emulator.clearing import merit_order

    t0 = time.perf_counter()
    merit_order(s.offer_price_aud_per_mwh, s.offer_mw, s.demand_mw, s.cap_aud_per_mwh,
                s.floor_aud_per_mwh)
    batched = (time.perf_counter() - t0) / len(s.demand_mw)
    # nempy on the same stacks (battery generation offers joined as a 33rd unit).
    t0 = time.perf_counter()
    for i, b, p in zip(idx[:n_nempy], np.abs(bids[:n_nempy]), prices[:n_nempy], strict=True):
        nempy_clear(np.append(s.offer_price_aud_per_mwh, p), np.append(s.offer_mw, b),
                    float(s.demand_mw[i]))
    theirs = (time.perf_counter() - t0) / n_nempy
    print("1. clearing, per interval (32 offers + battery)")
    print(f"   ours, one interval per call : {ours * 1e6:9.1f} us")
    print(f"   ours, batched ({len(s.demand_mw)} rows) : {batched * 1e6:9.2f} us")
    print(f"   nempy (LP, HiGHS)           : {theirs * 1e6:9.1f} us   ({n_nempy} stacks)")
    print(f"   speed-up                    : {theirs / ours:9.0f}x one per call, "
          f"{theirs / batched:.0f}x batched   (target >= 1,000x)")


def bench_mpc(config, horizon: int, windows: int, milp_windows: int, label: str,
              target: str = "") -> None:
    s = build_scenario(config)
    b = config.battery
    mpc = PriceTakerMPC(b, s.energy_hours, config.mpc)
    soe, times, iters, gaps, milp_times = b.initial_soe_mwh, [], [], [], []
    for t in range(windows):
        window = s.no_battery_price_aud_per_mwh[t:t + horizon]
        t0 = time.perf_counter()
        plan = mpc.plan(window, soe)
        times.append(time.perf_counter() - t0)
        iters.append(plan.iterations)
        if t < milp_windows:
            t0 = time.perf_counter()
            milp = solve_milp(b, s.energy_hours, window, soe)
            milp_times.append(time.perf_counter() - t0)
            gaps.append(abs(plan.objective_aud - milp.objective_aud)
                        / max(abs(milp.objective_aud), 1.0))
        soe = min(max(soe_after(b, soe, plan.first_power_mw, s.energy_hours), b.soe_min_mwh),
                  b.energy_capacity_mwh)
    tm, tq = np.array(times[1:]) * 1e3, np.array(milp_times) * 1e3
    print(f"   H={horizon:3d} {label} {config.mpc.solver:9s}: median {np.median(tm):6.3f} ms, "
          f"p99 {np.percentile(tm, 99):6.2f} ms, iterations median {np.median(iters):.0f} "
          f"({windows} windows){target}")
    print(f"          HiGHS MILP median {np.median(tq):6.2f} ms, p99 {np.percentile(tq, 99):6.2f} ms; "
          f"objective gap max {np.max(gaps):.2e}, mean {np.mean(gaps):.2e} ({milp_windows} windows)")


def bench_mpc_both(paper, q: bool) -> None:
    from bidder._piqp import BUILD as PIQP_BUILD
    from bidder._proxsuite import BUILD

    print(f"2. MPC solve (both first-interval modes decided; proxsuite dense, warm-started, "
          f"build {BUILD}; PIQP banded, build {PIQP_BUILD})")

    def solver(config, name):
        return msgspec.structs.replace(config, mpc=msgspec.structs.replace(config.mpc,
                                                                          solver=name))
    five = msgspec.structs.replace(
        paper, data=msgspec.structs.replace(paper.data, resolution_min=5,
                                            end=datetime(2018, 6, 12, 0, 0)),
        mpc=msgspec.structs.replace(paper.mpc, horizon=288))
    for name in ("proxsuite", "piqp"):
        bench_mpc(solver(paper, name), 48, 500 if q else 5000, 100 if q else 1000,
                  "paper, 30 min", "   (target median <= 1 ms)" if name == "proxsuite" else "")
    for name in ("proxsuite", "piqp"):
        bench_mpc(solver(five, name), 288, 300 if q else 2000, 50 if q else 300,
                  "SA1 5 min    ",
                  "   (target median <= 5 ms, p99 <= 10 ms)" if name == "piqp" else "")


def bench_curve(q: bool) -> None:
    """The offer curve at the value of stored energy (``mpc.bids: curve``): the time to
    build it from the plan each interval (V1 at every candidate, the envelope, the bands),
    over the history market's closed loop, at H = 48."""
    from bidder.dp_mpc import DPMPCController

    print("5. offer curve from the plan's value of stored energy, H=48, history market "
          "(seasonal_day), closed loop")
    base = load_config(REPO / "configs" / "history.yaml")
    for form in ("value", "supply"):
        cfg = msgspec.structs.replace(
            base, data=msgspec.structs.replace(base.data, end=datetime(2018, 6, 9 if q else 16)),
            mpc=msgspec.structs.replace(base.mpc, forecast="seasonal_day", bids="curve",
                                        curve=form))
        scenario = build_scenario(cfg)
        ctrl = controller_for("mpc_dp_known", scenario)
        times: list[float] = []
        build = ctrl.curve_bid

        def timed(*args, build=build, times=times):
            t0 = time.perf_counter()
            out = build(*args)
            times.append(time.perf_counter() - t0)
            return out

        ctrl.curve_bid = timed  # type: ignore[method-assign]
        assert isinstance(ctrl, DPMPCController)
        run_simulation(scenario, ctrl)
        ms = np.array(times) * 1e3
        print(f"   curve {form:6s}: per interval median {np.median(ms):5.2f} ms, p99 "
              f"{np.percentile(ms, 99):5.2f} ms ({ms.size} intervals; the plan itself not "
              "counted)   (target <= 5 ms)")


def bench_scenarios(q: bool) -> None:
    """The exact MPC's plan on 32 price scenarios (``mpc.uncertainty: error_scenarios``)
    against its plan on the point forecast, alternated gate by gate on the history
    market's real ensembles (seasonal_day forecast, the gates after 32 days of errors)."""
    print("6. exact MPC on 32 price scenarios vs the point forecast, H=48, history market "
          "(seasonal_day), alternated")
    base = load_config(REPO / "configs" / "history.yaml")
    cfg = msgspec.structs.replace(
        base, data=msgspec.structs.replace(base.data, end=datetime(2018, 7, 20)),
        mpc=msgspec.structs.replace(base.mpc, forecast="seasonal_day"))
    scenario = build_scenario(cfg)
    for name in ("mpc_dp_known", "mpc_dp_learned"):
        ctrl = controller_for(name, scenario)
        if name == "mpc_dp_learned":  # its impact model learned over the span first
            run_simulation(scenario, ctrl)
        _time_scenario_plans(name, ctrl, scenario, cfg, q)


def _time_scenario_plans(name, ctrl, scenario, cfg, q: bool) -> None:
    from bidder.scenarios import ensemble_matrix

    spd, h = scenario.steps_per_day, cfg.mpc.horizon
    n = scenario.n_intervals
    fp = scenario.price_forecast_aud_per_mwh[:n]
    ens = ensemble_matrix(fp, scenario.no_battery_price_aud_per_mwh[:n], steps_per_day=spd,
                          days=32, floor_aud_per_mwh=scenario.floor_aud_per_mwh[:n],
                          cap_aud_per_mwh=scenario.cap_aud_per_mwh[:n])
    b = cfg.battery
    gates = range(32 * spd, min(n, 32 * spd + (100 if q else 400)))
    times: dict[str, list[float]] = {"point": [], "32 scenarios": []}
    for i, t in enumerate(gates):
        demand = scenario.demand_forecast_mw[t]
        cap, floor = np.full(h, scenario.cap_aud_per_mwh[t]), np.full(h, scenario.floor_aud_per_mwh[t])
        soe = b.soe_min_mwh + (b.energy_capacity_mwh - b.soe_min_mwh) * ((i * 7) % 11) / 10
        order = ("point", "32 scenarios") if i % 2 == 0 else ("32 scenarios", "point")
        for which in order:
            paths = ens[t] if which != "point" else None
            t0 = time.perf_counter()
            ctrl.planner.plan(soe, demand, cap, floor, ctrl.response, terminal=ctrl.terminal,
                              price_forecast=fp[t], price_scenarios=paths)
            times[which].append(time.perf_counter() - t0)
    for which, ts in times.items():
        ms = np.array(ts) * 1e3
        print(f"   {name:15s} {which:12s}: per plan median {np.median(ms):6.2f} ms, p99 "
              f"{np.percentile(ms, 99):6.2f} ms ({ms.size} gates)"
              + ("   (target <= 20 ms)" if which != "point" else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer samples")
    ap.add_argument("--mpc-only", action="store_true", help="only section 2")
    ap.add_argument("--exact-only", action="store_true", help="only section 4")
    ap.add_argument("--learner-only", action="store_true", help="only the paper learner's update")
    ap.add_argument("--curve-only", action="store_true", help="only section 5")
    ap.add_argument("--scenarios-only", action="store_true", help="only section 6")
    ap.add_argument("--value-only", action="store_true", help="only section 7")
    args = ap.parse_args()
    q = args.quick
    paper = load_config(REPO / "configs" / "paper.yaml")
    if args.mpc_only:
        bench_mpc_both(paper, q)
        return
    if args.exact_only:
        bench_exact_mpc(paper, q)
        return
    if args.learner_only:
        bench_supervised_ac(paper, q)
        return
    if args.curve_only:
        bench_curve(q)
        return
    if args.scenarios_only:
        bench_scenarios(q)
        return
    if args.value_only:
        bench_value(q)
        return
    bench_clearing(paper, 2000 if q else 20000, 10 if q else 50)
    bench_mpc_both(paper, q)
    # The same with the solvers' vectorised builds (not bit-reproducible across
    # processes, see bidder/_proxsuite.py, bidder/_piqp.py): chosen once per process.
    import os
    import subprocess

    subprocess.run([sys.executable, __file__, "--mpc-only", *(["--quick"] if q else [])],
                   env=dict(os.environ, PRICEMAKER_PROXSUITE_NATIVE="1",
                            PRICEMAKER_PIQP_NATIVE="1"), check=True)

    print("3. paper MPC run (5,809 intervals)")
    scenario = build_scenario(paper)
    t0 = time.perf_counter()
    r = run_simulation(scenario, controller_for("mpc", scenario))
    loop = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        simulate(paper, "mpc", d)
        full = time.perf_counter() - t0
    print(f"   simulation loop : {loop:6.2f} s ({r.summary['intervals']} intervals)")
    print(f"   with data load, scenario, CSV, JSON and figures : {full:6.2f} s   (target <= 10 s)")
    bench_exact_mpc(paper, q)
    bench_supervised_ac(paper, q)
    bench_curve(q)
    bench_scenarios(q)
    bench_value(q)


def bench_value(q: bool) -> None:
    """``mpc_dp_value``'s decision time in the closed loop on the history market: every
    gate, and the gates where it fits its value."""
    from foundation.config import ClockConfig

    print("7. the value learner (mpc_dp_value), H=48, history market (learned forecast), "
          "closed loop")
    base = load_config(REPO / "configs" / "history.yaml")
    end = datetime(2018, 6, 12) if q else datetime(2018, 7, 8)  # 10 or 36 days
    cfg = msgspec.structs.replace(base, data=msgspec.structs.replace(base.data, end=end))
    scenario = build_scenario(cfg)
    ctrl = controller_for("mpc_dp_value", scenario)
    times: list[float] = []
    fitted: list[float] = []
    decide = ctrl.decide

    def timed(state, telemetry):
        fits = ctrl.value.fits
        t0 = time.perf_counter()
        out = decide(state, telemetry)
        dt = time.perf_counter() - t0
        (fitted if ctrl.value.fits != fits else times).append(dt)
        return out

    ctrl.decide = timed  # type: ignore[method-assign]
    run_simulation(scenario, ctrl)
    ms = np.array(times) * 1e3
    fit = np.array(fitted) * 1e3
    print(f"   without a fit : median {np.median(ms):6.2f} ms, p99 {np.percentile(ms, 99):6.2f} "
          f"ms ({ms.size} gates)")
    if fit.size:
        print(f"   with a fit    : median {np.median(fit):6.0f} ms, max {fit.max():6.0f} ms "
              f"({fit.size} fits, the first from nothing with 5x the sweeps)   "
              f"(gate timeout {ClockConfig().gate_timeout_s * 1e3:,.0f} ms)")


def bench_exact_mpc(paper, q: bool) -> None:
    """The exact MPC's plan time inside the paper run's closed loop (its learning of the
    stack included), and the residual learner's update time."""
    print("4. exact price-maker MPC (dynamic programming on the steps), H=48, closed loop")
    cfg = paper if not q else msgspec.structs.replace(
        paper, data=msgspec.structs.replace(paper.data, end=datetime(2018, 7, 1)))
    scenario = build_scenario(cfg)
    for name in ("mpc_dp_known", "mpc_dp_learned"):
        ctrl = controller_for(name, scenario)
        times: list[float] = []
        decide = ctrl.decide

        def timed(state, telemetry, decide=decide, times=times):
            t0 = time.perf_counter()
            out = decide(state, telemetry)
            times.append(time.perf_counter() - t0)
            return out

        ctrl.decide = timed  # type: ignore[method-assign]
        r = run_simulation(scenario, ctrl)
        ms = np.array(times) * 1e3
        print(f"   {name:15s}: per interval median {np.median(ms):5.2f} ms, p99 "
              f"{np.percentile(ms, 99):5.2f} ms, max {ms.max():5.2f} ms ({ms.size} intervals; "
              f"{r.summary['revenue_per_day_aud']:,.0f} AUD/day)   (target median <= 5 ms)")
    from trainer.residual import ResidualLearner

    learner = ResidualLearner(paper.residual, seed=0)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(2000 if q else 6000):
        obs, act = rng.normal(size=9).tolist(), rng.uniform(-1, 1, 2).tolist()
        t0 = time.perf_counter()
        learner.learn(obs, act, float(rng.normal()))
        times.append(time.perf_counter() - t0)
    ms = np.array(times[paper.residual.warmup:]) * 1e3
    print(f"   residual learner, one transition (batch {paper.residual.batch_size}): median "
          f"{np.median(ms):5.2f} ms, p99 {np.percentile(ms, 99):5.2f} ms")


def bench_supervised_ac(paper, q: bool) -> None:
    """The paper's learner, one transition (its four batch-1 steps), as the trainer runs it
    and through the TensorDict modules and torch.optim it replaced, alternated in blocks."""
    import torch

    from tests.reference.supervised_ac import ModuleLearner
    from tests.trainer.test_supervised_ac import random_transitions
    from trainer.supervised_ac import SupervisedAC

    torch.set_num_threads(1)
    ours = SupervisedAC(paper.supervised_ac, seed=0)
    ref = ModuleLearner(ours)
    tds = list(random_transitions(300 if q else 1000))
    args = [(td["observation"], td["supervisor_action"], td["actor_action"],
             td["next", "observation"], td["next", "reward"], td["next", "terminated"])
            for td in tds]
    times: dict[str, list[float]] = {"ours": [], "modules": []}
    for block in range(0, len(tds), 100):
        for i in range(block, block + 100):
            t0 = time.perf_counter()
            ours.learn_tensors(*args[i])
            times["ours"].append(time.perf_counter() - t0)
        for i in range(block, block + 100):
            t0 = time.perf_counter()
            ref.learn(tds[i])
            times["modules"].append(time.perf_counter() - t0)
    same = all(torch.equal(a, b) for a, b in zip(
        [*ours.actor_net.parameters(), *ours.critic_net.parameters(), *ours.norm.buffers()],
        ref.tensors(), strict=True))
    a, b = (np.array(times[k][50:]) * 1e3 for k in ("ours", "modules"))
    print(f"   supervised_ac, one transition (four batch-1 steps): median {np.median(a):.2f} ms, "
          f"p99 {np.percentile(a, 99):.2f} ms (target <= 1 ms: "
          f"{'met' if np.median(a) <= 1.0 else 'NOT MET'}); through the TensorDict modules and "
          f"torch.optim: median {np.median(b):.2f} ms; the same weights after "
          f"{len(tds)} updates: {'yes, bit for bit' if same else 'NO'}")


if __name__ == "__main__":
    main()
