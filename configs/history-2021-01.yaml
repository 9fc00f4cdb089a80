# AEMO's own forecasts at bid time: the history-anchored market (configs/history.yaml) on
# January 2021, from AEMO's monthly MMSDM tables (market_emulator/data/
# aemo_prices_2021_01*.csv.gz: the realised prices, 30-minute settlement, and every
# pre-dispatch run; built by `pricemaker data monthly`). The forecast is AEMO's
# pre-dispatch: the latest run published before each interval's gate
# (market_emulator/scenario.py). The tables have no demand: the market's "demand" is the
# MW its shape serves at the real price. Change data.region for NSW1, QLD1, VIC1 (or
# TAS1), mpc.forecast for seasonal_day, learned (the first week is their warm-up) or
# no_battery_clearing_price (perfect foresight).
name: history-2021-01
seed: 0
accounting: corrected        # or faithful: the authors' code's accounting (see README)

data:
  region: SA1
  resolution_min: 30
  start: 2021-01-08T00:30:00   # end of the first interval, NEM time (inclusive): a week in
  end: 2021-02-01T00:00:00     # end of the last interval (inclusive): 1,152 intervals
  dataset: aemo_prices_2021_01 # shipped: prices without demand, pre-dispatch beside them

market:
  # A purchase is a bid with a price, as a battery's load is in the NEM: it buys only while
  # the price is at or below its bid. (The paper's add_to_demand buys at any price; on real
  # prices with a forecast that misses, that means charging through $14,000 spikes.)
  battery_load_rule: demand_bid
  # The shape: the region's real 2018-era generators (foundation/stack.py), each
  # offering `availability` x its registered MW in price bands by fuel and technology;
  # anchored every interval on the real price, so that without the battery the market
  # clears at AEMO's RRP.
  other_players: history
  fleet:
    file: null               # null = the list shipped in the package
    rules:
      - {fuel: brown coal, availability: 0.85, bands: [[0.7, 5], [0.2, 40], [0.1, 300]]}
      - {fuel: black coal, availability: 0.85, bands: [[0.6, 35], [0.3, 65], [0.1, 300]]}
      - {fuel: natural gas, technology: combined cycle, availability: 0.85,
         bands: [[0.4, 60], [0.4, 90], [0.2, 300]]}
      - {fuel: natural gas, technology: steam, availability: 0.7,
         bands: [[0.3, 70], [0.4, 110], [0.3, 300]]}
      - {fuel: natural gas, availability: 0.9, bands: [[0.2, 95], [0.4, 150], [0.4, 1000]]}
      - {fuel: coal seam methane, availability: 0.9, bands: [[0.3, 60], [0.5, 120], [0.2, 300]]}
      - {fuel: waste coal mine gas, availability: 0.8, bands: [[1.0, 40]]}
      - {fuel: diesel, availability: 0.9, bands: [[0.5, 300], [0.5, 5000]]}
      - {fuel: kerosene, availability: 0.9, bands: [[0.5, 300], [0.5, 5000]]}
      - {fuel: fuel oil, availability: 0.8, bands: [[0.3, 70], [0.4, 110], [0.3, 300]]}
      - {fuel: water, technology: pump, availability: 0.6, bands: [[0.5, 120], [0.5, 300]]}
      - {fuel: water, availability: 0.7, bands: [[0.4, 20], [0.4, 50], [0.2, 200]]}
      - {fuel: wind, availability: 0.35, bands: [[1.0, -40]]}
      - {fuel: solar, availability: 0.22, bands: [[1.0, -40]]}
      - {fuel: bagasse, availability: 0.5, bands: [[1.0, 0]]}
      - {fuel: landfill, availability: 0.8, bands: [[1.0, 0]]}
      - {fuel: sewerage, availability: 0.8, bands: [[1.0, 0]]}

battery:
  energy_capacity_mwh: 1029
  soe_min_mwh: 0
  max_discharge_mw: 300
  max_charge_mw: 300
  charge_efficiency: 1.0
  discharge_efficiency: 1.0
  initial_soe_mwh: 0           # starts empty

supervised_ac:
  # The paper's architecture, k schedule (0 for 400 intervals, then +0.005 every 10 up to
  # 0.5), gamma 0.98 and Adagrad; the two values below were tuned on the first month only
  # (2018-06-02 .. 07-01, seeds 0-2), as the trainer issue asks: the paper's sigma = 1
  # action unit (300 MW / $100) and the authors' supervised rate 5e-3 lost money there.
  exploration_sigma: 0.1       # paper: 1
  supervised_lr: 0.001         # beta_1; the authors' code: 5e-3

mpc:
  horizon: 48                  # 24 h of 30-minute intervals
  forecast: predispatch        # AEMO's pre-dispatch: the latest run published before the gate
  response: anchored           # the price-maker MPCs anchor the merit order on the forecast
  # The exact MPC offers at the value of the energy it moves (by its own value of the state
  # of energy): with a forecast that misses, its offers clear when the price still pays for
  # the energy, not only when the price lands on the forecast's side (step; docs/history.md).
  offer_pricing: value

feed:
  # On the real-market feed (`pricemaker feed`, `replay`, `live`; docs/feed.md): AEMO's
  # pre-dispatch from its PUBLIC_PREDISPATCHIS reports by the same gate rule as above, and
  # the shape's demand (TRADINGIS and the monthly tables carry no demand).
  forecast: predispatch
  demand: shape
