"""The experiment's comparison: ``comparison.json``, ``report.md`` and the joint figures.

Per controller, from its ``summary.json``: revenue per day (clearing price x dispatched
MW x interval hours), cleared share, violations before and after the shield, generator
bid share, the paper's Table II figure, and the ratios to the MPC and to the oracle (the
perfect-foresight price-maker optimum, :mod:`market_emulator.oracle`).
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

from foundation.config import ScenarioConfig
from foundation.records import daily_revenue
from market_emulator.oracle import solve_oracle
from market_emulator.scenario import build_scenario

__all__ = ["PAPER_TABLE_II", "comparison_table", "cumulative_revenue_figure", "gap_table",
           "spread",
           "summary_table", "text_table",
           "write_report", "write_seeds_report"]

log = logging.getLogger(__name__)

PAPER_TABLE_II = {
    "supervised_ac": {"paper_figure": 599.0, "cleared_share": 0.80,
                      "violations_before_shield_share": 0.06, "generator_bid_share": 0.66},
    "mpc": {"paper_figure": 175.0, "cleared_share": 0.15,
            "violations_before_shield_share": 0.0, "generator_bid_share": 0.63},
}
"""The paper's Table II (its SAC is our ``supervised_ac``)."""

_WHY = ("Why a ratio to the MPC can differ from the paper's 3.4 x: the authors' recorded "
        "runs come from code whose reward paid a generator its own bid (pay-as-bid, in a "
        "uniform-price market) and used the forecast price, whose policy-gradient step did "
        "nothing, and whose battery offer replaced one of the 32 offers (`SCENARIO.md`). "
        "Here the learner is paid the clearing price, learns from the realised one, and all "
        "three of its updates are live. The learner's exploration and supervised rate were "
        "tuned on the first month only (`configs/paper.yaml`).")

_KEYS = ("revenue_per_day_aud", "cleared_share", "violations_before_shield_share",
         "violations_after_shield", "generator_bid_share", "paper_figure")
NOT_CONTROLLERS = ("oracle", "other_players_against_history", "forecast", "seeds")
"""The entries of ``comparison.json`` that are not a controller's."""
_RISK = ("daily_revenue_p10_aud", "worst_day_aud", "losing_days_share",
         "bought_above_tenth_cap_share", "sold_below_zero_share")
"""From each summary's ``risk`` (:func:`foundation.records.risk`)."""


def _kind(controller: str) -> dict[str, object]:
    """``learns``, ``supervisor`` and ``knows_offers`` of a controller (registry)."""
    from bidder.registry import SPECS

    info = SPECS.get(controller)
    if info is None:
        return {"learns": "none", "supervisor": "", "knows_offers": False}
    return {"learns": info.learns, "supervisor": info.supervisor,
            "knows_offers": info.knows_offers}


def best_controllers(comparison: dict) -> list[str]:
    """Sentences naming the run's best controller, and the best that is not given the
    other players' offers (means over seeds when there are several)."""
    names = [c for c, e in comparison.items() if isinstance(e, dict) and "learns" in e]

    def mean(c: str) -> float:
        v = comparison[c]["revenue_per_day_aud"]
        return float(v["mean"]) if isinstance(v, dict) else float(v)

    if not names:
        return []
    lines = []
    best = max(names, key=mean)
    share = comparison[best].get("ratio_to_oracle")
    share = share["mean"] if isinstance(share, dict) else share
    lines.append(f"The best controller of this run: `{best}` ({mean(best):,.0f} AUD/day"
                 + (f", {share:.1%} of the oracle" if share is not None else "") + ").")
    fair = [c for c in names if not comparison[c]["knows_offers"]]
    if comparison[best]["knows_offers"] and fair:
        b = max(fair, key=mean)
        lines.append(f"`{best}` is given the other players' offers, which no real market "
                     f"tells a bidder; the best without them: `{b}` ({mean(b):,.0f} AUD/day).")
    return lines


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def write_report(config: ScenarioConfig, out_dir: Path, controllers: list[str], *,
                 oracle=None) -> dict[str, object]:
    """``comparison.json``, ``report.md`` and ``figures/`` of one seed's run in
    ``out_dir``; ``oracle`` (a :class:`~market_emulator.oracle.OracleResult`) is computed
    when not given (it does not depend on the seed)."""
    summaries = {c: json.loads((out_dir / c / "summary.json").read_text()) for c in controllers}
    if oracle is None:
        oracle = solve_oracle(build_scenario(config))
    mpc = summaries.get("mpc", {}).get("revenue_per_day_aud")
    comparison: dict[str, object] = {}
    for c, s in summaries.items():
        entry = {k: s[k] for k in _KEYS}
        entry.update({k: s.get("risk", {}).get(k) for k in _RISK})
        # A ratio to a revenue that is not positive says nothing.
        entry["ratio_to_mpc"] = s["revenue_per_day_aud"] / mpc if mpc and mpc > 0 else None
        best = oracle.revenue_per_day_aud  # 0 on a span too short to trade in
        entry["ratio_to_oracle"] = s["revenue_per_day_aud"] / best if best > 0 else None
        entry.update(_kind(c))
        sup = entry["supervisor"]
        entry["ratio_to_supervisor"] = (
            s["revenue_per_day_aud"] / summaries[sup]["revenue_per_day_aud"]
            if sup in summaries and summaries[sup]["revenue_per_day_aud"] > 0 else None)
        entry["seed"] = s["seed"]
        comparison[c] = entry
    comparison["oracle"] = {
        "revenue_per_day_aud": oracle.revenue_per_day_aud,
        "soe_step_mwh": oracle.soe_step_mwh,
        "grid_change_from_twice_the_step": oracle.grid_change,
        "accounting": config.accounting,
    }
    from pricemaker.players import against_history

    comparison["other_players_against_history"] = {
        "stack": config.market.other_players, "region": config.data.region,
        **against_history(config)}
    (out_dir / "comparison.json").write_text(json.dumps(comparison, indent=2) + "\n")
    runs = {c: _rows(out_dir / c / "intervals.csv") for c in controllers}
    _figures(out_dir, runs, oracle, config.interval_hours)
    from pricemaker.diagnostics import write_oracle_gap

    first = next(iter(runs.values()))
    comparison["forecast"] = forecast_error(config.mpc.forecast, first)
    gap: list[dict] = []
    if len(first) == len(oracle.revenue_path_aud):  # a complete run: the same intervals
        gap = write_oracle_gap(out_dir, oracle, runs, interval_hours=config.interval_hours,
                               interval_end=[r["interval_end"] for r in first])
    (out_dir / "report.md").write_text(_markdown(config, comparison, summaries, gap))
    return comparison


def _figures(out_dir: Path, runs: dict[str, list[dict[str, str]]], oracle,
             interval_hours: float) -> None:
    """The report's figures from each controller's rows of ``intervals.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    revenue = {c: [float(r["revenue_aud"]) for r in rows] for c, rows in runs.items()}
    fig = cumulative_revenue_figure(revenue, oracle.revenue_aud)
    fig.savefig(fig_dir / "cumulative_revenue.png", dpi=110)
    plt.close(fig)
    # Risk: each controller's days from worst to best (the distribution of daily revenue).
    fig, ax = plt.subplots(figsize=(9, 4))
    for i, (c, rows) in enumerate(runs.items()):
        _, daily = daily_revenue([r["interval_end"] for r in rows], revenue[c], interval_hours)
        daily = np.sort(daily)
        ax.plot(np.arange(daily.size) / max(daily.size - 1, 1), daily / 1e3, label=c,
                **_line_style(i))
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("share of days (sorted from the worst)")
    ax.set_ylabel("daily revenue (k AUD, symlog)")
    ax.set_title("Daily revenue, worst day first")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(fig_dir / "daily_revenue.png", dpi=110)
    plt.close(fig)
    learned = [c for c in runs if c.startswith("supervised_ac") or c == "residual_ac"]
    if learned:
        fig, ax = plt.subplots(figsize=(9, 3))
        for c in learned:
            ax.plot([float(r["k"]) if r["k"] else np.nan for r in runs[c]], label=c)
        if len(learned) > 1:
            ax.legend()
        ax.set_xlabel("interval")
        ax.set_ylabel("k (residual_ac: authority)")
        ax.set_title("Risk factor of the blend, or the residual learner's authority")
        fig.tight_layout()
        fig.savefig(fig_dir / "risk_factor.png", dpi=110)
        plt.close(fig)


_LINE_STYLES = (("-", 2.6), ("--", 2.0), (":", 2.4), ("-.", 1.6))


def _line_style(i: int) -> dict[str, object]:
    """The ``i``-th controller's line: each its own dash and width, so that two runs that
    earn the same (a learner that follows its supervisor) are both seen, one over the
    other, rather than the later hiding the earlier."""
    dash, width = _LINE_STYLES[i % len(_LINE_STYLES)]
    return {"linestyle": dash, "linewidth": width, "zorder": 2 + i}


def cumulative_revenue_figure(revenue_aud: dict[str, list[float]], oracle_aud: float):
    """Each controller's cumulative revenue by interval (k AUD), its total in the legend
    (equal totals read as equal there too), against the oracle's in the title."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for i, (c, values) in enumerate(revenue_aud.items()):
        path = np.cumsum(values) / 1e3
        total = float(path[-1]) if path.size else 0.0
        ax.plot(path, label=f"{c} ({total:,.1f} k AUD)", **_line_style(i))
    ax.set_xlabel("interval")
    ax.set_ylabel("cumulative revenue (k AUD)")
    ax.set_title(f"Cumulative revenue (oracle: {oracle_aud / 1e3:,.0f} k AUD)")
    ax.legend()
    fig.tight_layout()
    return fig


def forecast_error(name: str, rows: list[dict[str, str]]) -> dict[str, object]:
    """The run's price forecast for each interval (made at bid time) against the price
    without the battery, from the run's own rows: MAE overall and in the top 1 % of
    prices ($/MWh)."""
    f = np.array([float(r["forecast_price_aud_per_mwh"]) for r in rows])
    real = np.array([float(r["no_battery_price_aud_per_mwh"]) for r in rows])
    err = np.abs(f - real)
    top = real >= np.quantile(real, 0.99) if real.size else real.astype(bool)
    return {"name": name, "mae_aud_per_mwh": float(err.mean()) if err.size else 0.0,
            "mae_top1pct_aud_per_mwh": float(err[top].mean()) if top.any() else 0.0}


def gap_table(gap_rows: list[dict], controllers: list[str]) -> list[str]:
    """Markdown lines: by band of the no-battery price, its intervals, the oracle's revenue
    and what each controller loses against it (AUD per day), spikes apart (the last band,
    :data:`pricemaker.diagnostics.SPIKE_AUD_PER_MWH`), and the total."""
    from pricemaker.diagnostics import band_names

    by = {(r["controller"], r["group"]): r for r in gap_rows if r["grouping"] == "price_band"}
    bands = [b for b in band_names() if any((c, b) in by for c in controllers)]
    if not bands:
        return []
    spike = band_names()[-1]
    # The band's intervals and the oracle's revenue are the same in every controller's rows.
    ref = {b: next(by[(c, b)] for c in controllers if (c, b) in by) for b in bands}
    lines = ["| no-battery price ($/MWh) | intervals | oracle (AUD/day) | "
             + " | ".join(f"{c} loses" for c in controllers) + " |",
             "|---|---|---|" + "---|" * len(controllers)]
    for b in bands:
        label = f"**{b} (spikes)**" if b == spike else b
        lines.append(f"| {label} | {ref[b]['intervals']:,} | "
                     f"{ref[b]['oracle_aud_per_day']:,.0f} | "
                     + " | ".join(f"{by[(c, b)]['gap_aud_per_day']:,.0f}" if (c, b) in by
                                  else "–" for c in controllers) + " |")
    total = [sum(by[(c, b)]["gap_aud_per_day"] for b in bands if (c, b) in by)
             for c in controllers]
    lines.append(f"| all | {sum(r['intervals'] for r in ref.values()):,} | "
                 f"{sum(r['oracle_aud_per_day'] for r in ref.values()):,.0f} | "
                 + " | ".join(f"{t:,.0f}" for t in total) + " |")
    return lines


def _markdown(config: ScenarioConfig, comparison: dict, summaries: dict,
              gap_rows: list[dict] | None = None) -> str:
    oracle = comparison["oracle"]
    lines = [
        f"# {config.name}: the learned bidder against the MPC",
        "",
        f"{summaries[next(iter(summaries))]['intervals']} intervals "
        f"({summaries[next(iter(summaries))]['days']:.2f} days), accounting "
        f"`{config.accounting}`, seed {config.seed}. Revenue is clearing price x dispatched "
        "MW x interval hours; `paper_figure` is the paper's Table II accounting (2 x the mean "
        "of clearing price x dispatched MW).",
        "",
    ]
    # The paper's own columns only beside the paper's market: fixed offers, perfect forecast.
    papers = (config.market.other_players == "fixed"
              and config.mpc.forecast == "no_battery_clearing_price")
    fc = comparison.get("forecast")
    if fc and fc["name"] != "no_battery_clearing_price":
        lines += [f"The forecast is known at bid time: `{fc['name']}`, "
                  f"{fc['mae_aud_per_mwh']:.1f} $/MWh from the price without the battery on "
                  f"average, {fc['mae_top1pct_aud_per_mwh']:,.0f} $/MWh in the top 1 % of "
                  "prices.", ""]
    head = "| | paper SAC | paper MPC | " if papers else "| | "
    lines += [head + " | ".join(f"ours: {c}" for c in summaries) + " | oracle |",
              "|---|" + ("---|---|" if papers else "") + "---|" * len(summaries) + "---|"]

    def row(label: str, key: str, fmt: str, paper: bool = True) -> str:
        cells = [label]
        for c in (("supervised_ac", "mpc") if papers else ()):
            v = PAPER_TABLE_II[c].get(key) if paper else None
            cells.append(format(v, fmt) if v is not None else "–")
        cells += ["–" if comparison[c].get(key) is None else format(comparison[c][key], fmt)
                  for c in summaries]
        cells.append(format(oracle["revenue_per_day_aud"], fmt)
                     if key == "revenue_per_day_aud" else "–")
        return "| " + " | ".join(cells) + " |"

    lines += [
        "| learns | " + ("– | – | " if papers else "")
        + " | ".join(comparison[c]["learns"] for c in summaries) + " | – |",
        row("revenue per day (AUD)", "revenue_per_day_aud", ",.0f", paper=False),
        row("share of the oracle", "ratio_to_oracle", ".1%", paper=False),
        row("× its supervisor", "ratio_to_supervisor", ".4f", paper=False),
        row("paper_figure ($/day in the paper)", "paper_figure", ",.0f"),
        row("share of bid MW cleared", "cleared_share", ".0%"),
        row("bids caught by the shield", "violations_before_shield_share", ".1%"),
        row("violations after the shield", "violations_after_shield", "d", paper=False),
        row("generator bids", "generator_bid_share", ".0%"),
        row("worst day (AUD)", "worst_day_aud", ",.0f", paper=False),
        row("10th percentile of daily revenue (AUD)", "daily_revenue_p10_aud", ",.0f",
            paper=False),
        row("days that lost money", "losing_days_share", ".1%", paper=False),
        row("intervals buying above a tenth of the cap", "bought_above_tenth_cap_share", ".2%",
            paper=False),
        row("intervals selling below $0", "sold_below_zero_share", ".2%", paper=False),
    ]
    if "mpc" in comparison and "supervised_ac" in comparison:
        sac = comparison["supervised_ac"]
        lines += ["", f"The learned bidder earns {_cell(sac['ratio_to_mpc'], '.2f')} x the MPC's "
                  f"revenue (the paper reports 3.4 x) and {_cell(sac['ratio_to_oracle'], '.1%')} "
                  "of the oracle's "
                  f"(perfect foresight, state-of-energy grid {oracle['soe_step_mwh']:.3f} MWh; "
                  f"twice that step gives {oracle['grid_change_from_twice_the_step']:.2%} "
                  "less)."]
    pm = [c for c in ("mpc_pm_known", "mpc_pm_learned") if c in comparison]
    for c in pm:
        e = comparison[c]
        lines += ["", f"The price-maker-aware MPC `{c}` ("
                  + ("the emulator's stack known: an upper bound" if c.endswith("known") else
                     "its price response learned online from its own dispatch and prices")
                  + f") earns {e['revenue_per_day_aud']:,.0f} AUD/day: "
                  + (f"{e['ratio_to_mpc']:.2f} x the price-taker MPC, " if e["ratio_to_mpc"]
                     else "") + f"{_cell(e['ratio_to_oracle'], '.1%')} of the oracle."]
    for learner in ("supervised_ac", "supervised_ac_pm"):
        if learner in comparison and pm:
            best = max(pm, key=lambda c: comparison[c]["revenue_per_day_aud"])
            top = comparison[best]["revenue_per_day_aud"]
            if top <= 0:
                continue  # a ratio to a revenue that is not positive says nothing
            r = comparison[learner]["revenue_per_day_aud"] / top
            lines += ["", f"`{learner}` earns {r:.2f} x `{best}`: the learner "
                      + ("still beats" if r > 1 else "does not beat")
                      + " a supervisor that knows its own price impact."]
    for c, e in comparison.items():
        if isinstance(e, dict) and e.get("learns") in ("policy", "value") \
                and e.get("ratio_to_supervisor"):
            r = e["ratio_to_supervisor"]
            lines += ["", f"`{c}` earns {r:.4f} x its supervisor `{e['supervisor']}` ("
                      + ("above it" if r > 1 else "equal to it" if r == 1 else "below it")
                      + ")."]
    lines += ["", *best_controllers(comparison)]
    table = gap_table(gap_rows or [], list(summaries))
    if table:
        lines += ["", "Where each controller loses against the oracle, by the price without "
                  "the battery (the oracle's revenue minus the controller's, AUD per day of "
                  "the run; a negative figure: the controller earned more there):", "",
                  *table]
    h = comparison.get("other_players_against_history")
    if h and h["stack"] != "history":  # the history-anchored market is the RRP by design
        lines += ["", f"The other players (`{h['stack']}` stack) against history, "
                  f"{h['region']}: the no-battery price is {h['median_abs_error_aud_per_mwh']:.1f} "
                  f"$/MWh from AEMO's real RRP at the median, correlation "
                  f"{h['correlation']:.2f}, {h['share_within_10_aud_per_mwh']:.0%} of intervals "
                  f"within $10/MWh (medians {h['model_median_aud_per_mwh']:.1f} and "
                  f"{h['real_median_aud_per_mwh']:.1f}; all regions: `pricemaker players`)."]
    if papers:
        lines += ["", _WHY]
    lines += ["", "Figures: `figures/cumulative_revenue.png`, `figures/daily_revenue.png` (each "
              "controller's days from the worst), `figures/risk_factor.png`, "
              "`figures/oracle_gap.png` (where each controller loses against the oracle, by "
              "hour of day and by price band; the figures in `oracle_gap.csv`, the oracle's "
              "dispatch in `oracle.csv`), and per controller `<controller>/figures/` (two "
              "days, clearing-price, state-of-energy and bid distributions).", ""]
    return "\n".join(lines)


def spread(values: list[float]) -> dict[str, float]:
    """Mean, sample standard deviation (0 for one value), min, max and count over seeds."""
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def write_seeds_report(config: ScenarioConfig, out_dir: Path,
                       per_seed: dict[int, dict[str, object]]) -> dict[str, object]:
    """Mean and spread over seeds of each controller's figures (``comparison.json`` and
    ``report.md`` in ``out_dir``; each seed's own are in ``out_dir/seed-<n>/``)."""
    seeds = sorted(per_seed)
    first = per_seed[seeds[0]]
    controllers = [c for c in first if c not in NOT_CONTROLLERS]
    out: dict[str, object] = {"seeds": seeds, "oracle": first["oracle"],
                              "other_players_against_history":
                                  first.get("other_players_against_history"),
                              "forecast": first.get("forecast")}
    metrics = _KEYS + _RISK + ("ratio_to_mpc", "ratio_to_oracle", "ratio_to_supervisor")
    for c in controllers:
        entry: dict[str, object] = dict(_kind(c))
        for m in metrics:
            values = [per_seed[s][c][m] for s in seeds if per_seed[s][c].get(m) is not None]
            if values:
                entry[m] = spread(values)
        if "ratio_to_supervisor" in entry:
            entry["at_least_supervisor_every_seed"] = all(
                (per_seed[s][c].get("ratio_to_supervisor") or 0.0) >= 1.0 for s in seeds)
        entry["per_seed"] = {str(s): per_seed[s][c] for s in seeds}
        out[c] = entry
    (out_dir / "comparison.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [f"# {config.name}: {len(seeds)} seeds ({', '.join(map(str, seeds))})", "",
             "Mean ± standard deviation over seeds (min – max); each seed's report is in "
             "`seed-<n>/report.md`.", "",
             "| | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for m, fmt in (("revenue_per_day_aud", ",.0f"), ("ratio_to_mpc", ".2f"),
                   ("ratio_to_oracle", ".1%"), ("ratio_to_supervisor", ".4f"),
                   ("cleared_share", ".0%"),
                   ("violations_before_shield_share", ".1%"), ("violations_after_shield", ".0f"),
                   ("generator_bid_share", ".0%"), ("paper_figure", ",.0f"),
                   ("worst_day_aud", ",.0f"), ("daily_revenue_p10_aud", ",.0f"),
                   ("losing_days_share", ".1%"), ("bought_above_tenth_cap_share", ".2%"),
                   ("sold_below_zero_share", ".2%")):
        cells = []
        for c in controllers:
            d = out[c].get(m)
            cells.append("–" if d is None else f"{format(d['mean'], fmt)} ± "
                         f"{format(d['std'], fmt)} ({format(d['min'], fmt)} – "
                         f"{format(d['max'], fmt)})")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", f"Oracle: {first['oracle']['revenue_per_day_aud']:,.0f} AUD/day."]
    mean = {c: out[c]["revenue_per_day_aud"]["mean"] for c in controllers  # type: ignore[index]
            if "revenue_per_day_aud" in out[c]}  # type: ignore[operator]
    pm = [c for c in ("mpc_pm_known", "mpc_pm_learned") if c in mean]
    for learner in ("supervised_ac", "supervised_ac_pm"):
        if learner in mean and pm:
            best = max(pm, key=mean.__getitem__)
            r = mean[learner] / mean[best]
            lines += ["", f"`{learner}` earns {r:.2f} x `{best}` (means over seeds): the "
                      "learner " + ("still beats" if r > 1 else "does not beat")
                      + " a supervisor that knows its own price impact."]
    for c in controllers:
        if "at_least_supervisor_every_seed" in out[c]:
            lines += ["", f"`{c}` against its supervisor `{out[c]['supervisor']}`: "
                      + ("at least equal on every seed." if out[c]["at_least_supervisor_every_seed"]
                         else "**below it on at least one seed**.")]
    lines += ["", *best_controllers(out), "", _WHY, ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    return out


def text_table(headers: list[str], rows: list[list[str]]) -> str:
    """Columns aligned for a terminal: the first left, the others right."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(headers)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    return "\n".join([line(headers), line(["-" * w for w in widths]), *map(line, rows)])


def _mean(v: object) -> float | None:
    """A figure of one seed, or the mean of a spread over seeds."""
    if isinstance(v, dict):
        return float(v["mean"])
    return None if v is None else float(v)


def _cell(v: object, fmt: str) -> str:
    if v is None:
        return "–"
    if isinstance(v, dict):
        if v.get("n", 1) > 1:
            return f"{format(v['mean'], fmt)} ± {format(v['std'], fmt)}"
        v = v["mean"]
    return format(v, fmt)


def comparison_table(comparison: dict) -> str:
    """The run's comparison for the terminal: one row per controller and the oracle."""
    from bidder.registry import SPECS

    names = [c for c in comparison if c not in NOT_CONTROLLERS]
    rows = []
    for c in names:
        e = comparison[c]
        sup = SPECS[c].supervisor if c in SPECS else ""
        ratio = _mean(e.get("ratio_to_supervisor"))
        rows.append([c, _cell(e["revenue_per_day_aud"], ",.0f"),
                     _cell(e.get("ratio_to_oracle"), ".1%"),
                     f"{ratio:.3f} x {sup}" if ratio is not None else "–",
                     _cell(e["cleared_share"], ".0%"),
                     _cell(e.get("worst_day_aud"), ",.0f"),
                     _cell(e["violations_before_shield_share"], ".1%"),
                     _cell(e["violations_after_shield"], ".0f")])
    o = comparison["oracle"]
    rows.append(["oracle (perfect foresight)", f"{o['revenue_per_day_aud']:,.0f}", "100.0%",
                 "–", "–", "–", "–", "–"])
    seeds = comparison.get("seeds")
    title = (f"Comparison over seeds {', '.join(map(str, seeds))} (mean ± std)" if seeds
             else "Comparison")
    return title + "\n\n" + text_table(
        ["controller", "$/day", "of oracle", "x supervisor", "cleared", "worst day $",
         "caught by shield", "after shield"], rows) + "\n\n" + "\n".join(
        best_controllers(comparison))


def summary_table(s: dict) -> str:
    """One run's summary for the terminal."""
    rows = [["revenue per day (price x MW x h)", f"{s['revenue_per_day_aud']:,.2f} $"],
            ["intervals (days)", f"{s['intervals']} ({s['days']:.2f})"],
            ["share of bid MW cleared", f"{s['cleared_share']:.1%}"],
            ["generator bids (of bids)", f"{s['generator_bid_share']:.1%}"],
            ["bids caught by the shield", f"{s['violations_before_shield_share']:.2%}"],
            ["violations after the shield", f"{s['violations_after_shield']}"],
            ["paper_figure (paper's accounting)", f"{s['paper_figure']:,.1f}"],
            ["authors_code_revenue_per_day", f"{s['authors_code_revenue_per_day']:,.1f}"]]
    if "wall_time_s" in s:
        rows.append(["wall time", f"{s['wall_time_s']:.1f} s"])
    return (f"{s['scenario']} / {s['controller']} ({s['accounting']} accounting, seed "
            f"{s['seed']})\n\n" + text_table(["", "value"], rows))
