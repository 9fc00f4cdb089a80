"""The viewer's layout, built in code: one blueprint that opens ready.

Rows: the market (prices, demand, merit order); the battery (power, state of energy,
money, the offer curve of a curve or band bid); learning (risk factor, the learner's losses on a signed-log scale, the policy
versions); health (which services are alive, rejections, latency, events). Every view
names the entities it shows (the paths of :mod:`viewer.model`), so an entity that never
arrives (no trainer, a real feed without a merit order) leaves its view empty and
nothing else changes.

Every time series shows the whole run on the ``interval`` timeline (or, with ``window``,
the last ``window`` intervals up to the cursor), live and from a file; live, their time
axes are linked, so zooming one zooms all (a saved recording's are not: Rerun's linked
range opens on a window around the cursor). Panels whose values are bounded by the
battery (power, state of energy, k) have fixed vertical ranges, so an outlier cannot
flatten them; the price panel has a fixed range too (``price_range``), a price beyond it
marked at its edge and told in Events; the merit order is drawn around the demand. A
controller that learns no policy gets no learning row.
Rerun 0.41 has no axis titles: each panel's title names its quantity and unit, and the
legends name the series.
"""

from __future__ import annotations

from foundation.config import BatteryConfig
from gateway.keys import Keys

__all__ = ["LEARNING_PANELS", "MERIT_ORDER", "OFFER_CURVE", "PRICE", "TIMELINE", "blueprint", "view_contents"]

PRICE = "Market price ($/MWh; + beyond the panel, its value in Events)"
LEARNING_PANELS = ("Risk factor k, or authority (0 = supervisor, 1 = learner)",
                   "Learner vs its supervisor (AUD over the trust window)",
                   "Learning (signed log10(1 + |x|))",
                   "Policy version (line: in use, +: published)")
"""The row of a controller that learns a policy (hidden for the others: they have none
of it)."""

MERIT_ORDER = ("Merit order around the demand, $/MWh by MW (orange battery, red demand, "
               "green learned; heights within the price panel's range)")
OFFER_CURVE = ("Offer curve, $/MWh by MW (orange sell, blue buy; red: dispatched, as tall "
               "as the price that cleared)")
"""A curve or NEM band bid's bands for the newest dispatched interval (empty for a pair)."""
TIMELINE = "interval"
"""The timeline the viewer opens on (``nem_time`` is the other)."""


def view_contents(keys: Keys, agent_id: str, label: str) -> dict[str, list[str]]:
    """The entities of each view (also what the recording test expects to find)."""
    m = f"{keys.prefix}/market/{keys.market_id}"
    bid, disp = keys.bid(agent_id), keys.dispatch(agent_id)
    tel, met = keys.telemetry(agent_id), keys.metrics(agent_id)
    pol = keys.policy_published(agent_id)
    return {
        PRICE: [f"{m}/clearing/clearing_price_aud_per_mwh",
                                 f"{m}/clearing/beyond_panel_aud_per_mwh",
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
        OFFER_CURVE: [f"{bid}/offer_curve/sell", f"{bid}/offer_curve/buy",
                      f"{bid}/offer_curve/cleared"],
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
              window: int = 0, price_range: tuple[float, float] | None = None,
              learning: bool = True, recording: bool = False):  # -> rerun.blueprint.Blueprint
    """The layout. ``battery`` fixes the power and energy panels' ranges to its limits;
    ``price_range`` the price panel's (a spike beyond it is marked at the edge);
    ``window`` > 0 shows only the last ``window`` intervals up to the cursor (live: the
    newest), 0 the whole run; ``learning`` False leaves out the learning row (a controller
    that learns no policy has nothing to show there); ``recording``: a file to look at
    afterwards opens on the whole run in every panel (their axes then not linked), the
    cursor on its last interval; live, the linked panels follow the newest interval."""
    import rerun.blueprint as rrb

    c = view_contents(keys, agent_id, label)
    if window > 0:
        span = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seq=-window),
                             end=rrb.TimeRangeBoundary.cursor_relative(seq=0))
    else:
        span = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.infinite())
    # Linked to the global range, a view ignores its own range, and Rerun 0.41 opens the
    # global one on a window around the cursor (a 6,000-interval file showed its last
    # thousand and empty space past the end): a recording to look at afterwards has each
    # panel on its own range, the whole run; live, the panels are linked.
    axis_x = rrb.TimeAxis(link="Independent" if recording else "LinkToGlobal",
                          view_range=span)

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
    price = None
    if price_range is not None:
        lo, hi = price_range
        pad = 0.04 * (hi - lo)
        price = (lo - pad, hi + pad)
    rows = [
        rrb.Horizontal(series(PRICE, price), series("Demand (MW)"),
                       rrb.BarChartView(name=MERIT_ORDER, origin="/", contents=c[MERIT_ORDER],
                                        # Bar charts take no series names: the title says
                                        # which colour is what.
                                        plot_legend=rrb.PlotLegend(visible=False))),
        rrb.Horizontal(series("Battery power (MW, + discharge)", power),
                       series("State of energy (MWh)", energy),
                       series("Cumulative revenue ($)"),
                       rrb.BarChartView(name=OFFER_CURVE, origin="/", contents=c[OFFER_CURVE],
                                        plot_legend=rrb.PlotLegend(visible=False)))]
    if learning:
        rows.append(rrb.Horizontal(series(LEARNING_PANELS[0], (-0.02, 1.02)),
                                   *(series(n) for n in LEARNING_PANELS[1:])))
    rows.append(rrb.Horizontal(
        rrb.StateTimelineView(name="Services alive", origin="/", contents=c["Services alive"],
                              time_view=axis_x),
        series("Rejected messages, missed gates (count)"),
        series("State to bid (ms)"),
        rrb.TextLogView(name="Events", origin="/",
                        contents=[f"{m}/status", f"{m}/error/**", f"{keys.prefix}/alive",
                                  f"{m}/clearing/spikes"])))
    return rrb.Blueprint(
        rrb.Vertical(*rows),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed",
                      play_state="following"),
    )
