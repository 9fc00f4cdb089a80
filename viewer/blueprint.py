"""The viewer's layout, built in code: one blueprint that opens ready.

Rows: the market (prices, demand, merit order); the battery (power, state of energy);
money and learning; health. Every view names the entities it shows (the paths of
:mod:`viewer.model`), so an entity that never arrives (no trainer, a real feed without a
merit order) leaves its view empty and nothing else changes.
"""

from __future__ import annotations

from gateway.keys import Keys

__all__ = ["blueprint", "view_contents"]


def view_contents(keys: Keys, agent_id: str, label: str) -> dict[str, list[str]]:
    """The entities of each view (also what the recording test expects to find)."""
    m = f"{keys.prefix}/market/{keys.market_id}"
    bid, disp = keys.bid(agent_id), keys.dispatch(agent_id)
    tel, met, pol = keys.telemetry(agent_id), keys.metrics(agent_id), keys.policy(agent_id)
    return {
        "Market price ($/MWh)": [f"{m}/clearing/clearing_price_aud_per_mwh",
                                 f"{bid}/price_aud_per_mwh",
                                 f"{m}/state/price_forecast_aud_per_mwh"],
        "Demand (MW)": [f"{m}/clearing/demand_mw", f"{m}/state/demand_forecast_mw",
                        f"{m}/clearing/unserved_mw"],
        "Merit order ($/MWh against MW)": [f"{keys.merit_order}/offers",
                                           f"{keys.merit_order}/battery",
                                           f"{keys.merit_order}/demand"],
        "Battery power (MW, + discharge)": [f"{bid}/power_mw", f"{disp}/dispatched_power_mw",
                                            f"{bid}/supervisor_bid_power_mw",
                                            f"{bid}/actor_bid_power_mw", f"{bid}/shield_fired",
                                            f"{bid}/controller_failed"],
        "State of energy (MWh)": [f"{tel}/soe_mwh", f"{tel}/soe_min_mwh", f"{tel}/soe_max_mwh"],
        "Cumulative revenue ($)": [f"{disp}/cumulative_revenue_aud/**"],
        "Risk factor k": [f"{bid}/k"],
        "Learning": [f"{met}/supervised_loss", f"{met}/critic_loss", f"{met}/actor_loss",
                     f"{met}/delta"],
        "Policy version (in use, published)": [f"{bid}/policy_version", f"{pol}/version"],
        "Alive": [f"{keys.prefix}/alive/**"],
        "Rejected, missed gates": [f"{m}/error/**", f"{disp}/intervals_without_bid",
                                   f"{keys.prefix}/view/{label}/**"],
        "State to bid (ms)": [f"{m}/clearing/state_to_bid_ms"],
    }


def blueprint(keys: Keys, agent_id: str, label: str):  # -> rerun.blueprint.Blueprint
    import rerun.blueprint as rrb

    c = view_contents(keys, agent_id, label)

    def series(name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=c[name])

    m = f"{keys.prefix}/market/{keys.market_id}"
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(series("Market price ($/MWh)"), series("Demand (MW)"),
                           rrb.BarChartView(name="Merit order ($/MWh against MW)", origin="/",
                                            contents=c["Merit order ($/MWh against MW)"])),
            rrb.Horizontal(series("Battery power (MW, + discharge)"),
                           series("State of energy (MWh)"), series("Cumulative revenue ($)")),
            rrb.Horizontal(series("Risk factor k"), series("Learning"),
                           series("Policy version (in use, published)")),
            rrb.Horizontal(series("Alive"), series("Rejected, missed gates"),
                           series("State to bid (ms)"),
                           rrb.TextLogView(name="Events", origin="/",
                                           contents=[f"{m}/status", f"{m}/error/**",
                                                     f"{keys.prefix}/alive"])),
        ),
        collapse_panels=True,
    )
