"""The viewer's layout, built in code: one blueprint that opens ready.

Rows: the market (prices, demand, merit order); the battery (power, state of energy,
money); learning (risk factor, the learner's losses on a signed-log scale, the policy
versions); health (which services are alive, rejections, latency, events). Every view
names the entities it shows (the paths of :mod:`viewer.model`), so an entity that never
arrives (no trainer, a real feed without a merit order) leaves its view empty and
nothing else changes.

Every time series shows the whole run on the ``interval`` timeline (or, with ``window``,
the last ``window`` intervals up to the cursor), live and from a file; their time axes
are linked, so zooming one zooms all. Panels whose values are bounded by the battery
(power, state of energy, k) have fixed vertical ranges, so an outlier cannot flatten them.
Rerun 0.41 has no axis titles: each panel's title names its quantity and unit, and the
legends name the series.
"""

from __future__ import annotations

from foundation.config import BatteryConfig
from gateway.keys import Keys

__all__ = ["MERIT_ORDER", "TIMELINE", "blueprint", "view_contents"]

MERIT_ORDER = "Merit order, $/MWh by MW (orange battery, red demand, green learned)"
TIMELINE = "interval"
"""The timeline the viewer opens on (``nem_time`` is the other)."""


def view_contents(keys: Keys, agent_id: str, label: str) -> dict[str, list[str]]:
    """The entities of each view (also what the recording test expects to find)."""
    m = f"{keys.prefix}/market/{keys.market_id}"
    bid, disp = keys.bid(agent_id), keys.dispatch(agent_id)
    tel, met = keys.telemetry(agent_id), keys.metrics(agent_id)
    pol = keys.policy_published(agent_id)
    return {
        "Market price ($/MWh)": [f"{m}/clearing/clearing_price_aud_per_mwh",
                                 f"{bid}/price_aud_per_mwh",
                                 f"{m}/state/price_forecast_aud_per_mwh",
                                 f"{bid}/predicted_price_aud_per_mwh"],
        "Demand (MW)": [f"{m}/clearing/demand_mw", f"{m}/state/demand_forecast_mw",
                        f"{m}/clearing/unserved_mw"],
        MERIT_ORDER: [f"{keys.merit_order}/offers", f"{keys.merit_order}/battery",
                      f"{keys.merit_order}/demand", f"{keys.response(agent_id)}/bars"],
        "Battery power (MW, + discharge)": [f"{bid}/power_mw", f"{disp}/dispatched_power_mw",
                                            f"{bid}/supervisor_bid_power_mw",
                                            f"{bid}/actor_bid_power_mw", f"{bid}/shield_fired",
                                            f"{bid}/controller_failed"],
        "State of energy (MWh)": [f"{tel}/soe_mwh", f"{tel}/soe_min_mwh", f"{tel}/soe_max_mwh"],
        "Cumulative revenue ($)": [f"{disp}/cumulative_revenue_aud/**"],
        "Risk factor k, or authority (0 = supervisor, 1 = learner)": [f"{bid}/k"],
        "Learner vs its supervisor (AUD over the trust window)": [
            f"{bid}/trust_score_aud"],
        "Learning (signed log10(1 + |x|))": [f"{met}/signed_log10/supervised_loss",
                                             f"{met}/signed_log10/critic_loss",
                                             f"{met}/signed_log10/actor_loss",
                                             f"{met}/signed_log10/delta"],
        "Policy version (line: in use, +: published)": [f"{bid}/policy_version",
                                                        f"{pol}/version"],
        "Services alive": [f"{keys.prefix}/alive/**"],
        "Rejected messages, missed gates (count)": [f"{m}/error/**",
                                                    f"{disp}/intervals_without_bid",
                                                    f"{keys.prefix}/view/{label}/**"],
        "State to bid (ms)": [f"{m}/clearing/state_to_bid_ms"],
    }


def blueprint(keys: Keys, agent_id: str, label: str, *, battery: BatteryConfig | None = None,
              window: int = 0):  # -> rerun.blueprint.Blueprint
    """The layout. ``battery`` fixes the power and energy panels' ranges to its limits;
    ``window`` > 0 shows only the last ``window`` intervals up to the cursor (live: the
    newest), 0 the whole run."""
    import rerun.blueprint as rrb

    c = view_contents(keys, agent_id, label)
    if window > 0:
        span = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seq=-window),
                             end=rrb.TimeRangeBoundary.cursor_relative(seq=0))
    else:
        span = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.infinite())
    axis_x = rrb.TimeAxis(link="LinkToGlobal", view_range=span)

    def series(name: str, y_range: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=name, origin="/", contents=c[name], axis_x=axis_x,
            axis_y=rrb.ScalarAxis(range=y_range) if y_range else None,
            plot_legend=rrb.PlotLegend("LeftTop"))

    power = energy = None
    if battery is not None:
        margin = 0.1 * max(battery.max_discharge_mw, battery.max_charge_mw)
        power = (-battery.max_charge_mw - margin, battery.max_discharge_mw + margin)
        energy = (min(0.0, battery.soe_min_mwh), battery.energy_capacity_mwh * 1.05)
    m = f"{keys.prefix}/market/{keys.market_id}"
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(series("Market price ($/MWh)"), series("Demand (MW)"),
                           rrb.BarChartView(name=MERIT_ORDER,
                                            origin="/",
                                            contents=c[MERIT_ORDER],
                                            # Bar charts take no series names: the title
                                            # says which colour is what.
                                            plot_legend=rrb.PlotLegend(visible=False))),
            rrb.Horizontal(series("Battery power (MW, + discharge)", power),
                           series("State of energy (MWh)", energy),
                           series("Cumulative revenue ($)")),
            rrb.Horizontal(series("Risk factor k, or authority (0 = supervisor, 1 = learner)",
                                  (-0.02, 1.02)),
                           series("Learner vs its supervisor (AUD over the trust window)"),
                           series("Learning (signed log10(1 + |x|))"),
                           series("Policy version (line: in use, +: published)")),
            rrb.Horizontal(rrb.StateTimelineView(name="Services alive", origin="/",
                                                 contents=c["Services alive"],
                                                 time_view=axis_x),
                           series("Rejected messages, missed gates (count)"),
                           series("State to bid (ms)"),
                           rrb.TextLogView(name="Events", origin="/",
                                           contents=[f"{m}/status", f"{m}/error/**",
                                                     f"{keys.prefix}/alive"])),
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="following"),
    )
