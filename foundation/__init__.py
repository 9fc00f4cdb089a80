"""The shared vocabulary every service and the application build on (floor 2, above
:mod:`gateway` only): the typed scenario config (:mod:`.config`), the battery's energy
model (:mod:`.battery`), the feasibility of a bid (:mod:`.feasibility`) and the records a
run writes (:mod:`.records`: ``intervals.csv`` and ``summary.json``).

Sign convention, used everywhere: power_mw > 0 generates (discharges the battery),
power_mw < 0 consumes (charges it). Money is AUD, energy MWh, power MW, prices $/MWh.
"""
