"""The other players against history (``pricemaker players``): for each region, the
emulator's no-battery prices against AEMO's real RRP for the same intervals.

Both stacks are measured: the paper's fixed offers and the fleet of ``configs/fleet.yaml``
(or any config with ``market.other_players: fleet``). Figures per region: the median
absolute error ($/MWh), Pearson's correlation, the share of intervals within $10/MWh,
the medians of both series, and the share of intervals the stack cannot serve (its
price is then the cap).
"""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np

from foundation.config import ScenarioConfig

__all__ = ["REGIONS", "against_history", "players_report"]

REGIONS = ("NSW1", "QLD1", "SA1", "TAS1", "VIC1")


def against_history(config: ScenarioConfig) -> dict[str, float]:
    """The config's no-battery prices against the real RRP over its span and region."""
    from market_emulator.scenario import build_scenario

    s = build_scenario(config)
    n = s.n_intervals
    model = s.no_battery_price_aud_per_mwh[:n]
    real = s.historical_rrp_aud_per_mwh[:n]
    err = np.abs(model - real)
    corr = float(np.corrcoef(model, real)[0, 1]) if np.std(model) > 0 else float("nan")
    return {
        "intervals": int(n),
        "median_abs_error_aud_per_mwh": float(np.median(err)),
        "correlation": corr,
        "share_within_10_aud_per_mwh": float(np.mean(err <= 10.0)),
        "model_median_aud_per_mwh": float(np.median(model)),
        "real_median_aud_per_mwh": float(np.median(real)),
        "unserved_share": float(np.mean(s.no_battery_unserved_mw[:n] > 0)),
    }


def players_report(fixed: ScenarioConfig, fleet: ScenarioConfig, out_dir: Path,
                   regions: tuple[str, ...] = REGIONS) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, dict] = {}
    for region in regions:
        result[region] = {}
        for name, cfg in (("fixed", fixed), ("fleet", fleet)):
            c = msgspec.structs.replace(cfg, data=msgspec.structs.replace(cfg.data, region=region))
            result[region][name] = against_history(c)
    (out_dir / "players.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = ["# The other players against history",
             "",
             f"No-battery prices of the emulator against AEMO's RRP, {fixed.data.start} .. "
             f"{fixed.data.end}, {fixed.data.resolution_min}-minute intervals. `fixed`: the "
             "paper's 32 offers (built for SA1); `fleet`: the region's real generators with "
             "the bands of the fleet config.",
             "",
             "| region | stack | median abs error $/MWh | correlation | within $10 | model "
             "median | real median | unserved |",
             "|---|---|---|---|---|---|---|---|"]
    for region, by in result.items():
        for name, m in by.items():
            lines.append(
                f"| {region} | {name} | {m['median_abs_error_aud_per_mwh']:.1f} | "
                f"{m['correlation']:.2f} | {m['share_within_10_aud_per_mwh']:.0%} | "
                f"{m['model_median_aud_per_mwh']:.1f} | {m['real_median_aud_per_mwh']:.1f} | "
                f"{m['unserved_share']:.1%} |")
    lines += ["", "Constant offers cannot follow the daily and seasonal swings of real bids; "
              "interconnectors are not modelled. The figures say how far the emulated market "
              "is from the real one before any battery enters it.", ""]
    (out_dir / "players.md").write_text("\n".join(lines))
    return result
