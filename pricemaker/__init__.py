"""pricemaker: a price-maker battery bidding into an electricity market.

Sign convention, used everywhere: power_mw > 0 generates (discharges the battery),
power_mw < 0 consumes (charges it). Money is AUD, energy MWh, power MW, prices $/MWh.
"""

__version__ = "0.1.0"
