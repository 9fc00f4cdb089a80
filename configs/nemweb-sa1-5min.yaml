# Today's NEM: the paper's battery on the real SA1 market at five minutes, through the
# feed (`pricemaker live` / `pricemaker feed`): AEMO's DISPATCHIS reports from NEMWEB,
# bids settled in shadow, set up for the recommended controller, mpc_dp_learned (the
# exact price-maker MPC, its price response learned online; docs/feed.md): a charge is a
# price-responsive bid (demand_bid, as the NEM takes a load's bid), a 24 h plan (288
# five-minute intervals) on a forecast known at bid time, offers priced at the value of
# the energy, and a non-zero price impact in the shadow settlement. The market
# section's other players are not used by the feed (prices are AEMO's); only
# `data.region` and `data.resolution_min` are read from `data`.
name: nemweb-sa1-5min
seed: 0
accounting: corrected        # or faithful: the authors' code's accounting (see README)

data:
  region: SA1
  resolution_min: 5
  start: 2018-06-02T00:00:00   # end of the first interval, NEM time (inclusive)
  end: 2018-10-01T00:00:00     # end of the last interval (inclusive): 5,809 intervals
  dataset: null                # null = the dataset shipped with the package

market:
  # A purchase buys only while the price is at or below its bid, as the NEM clears a
  # load's bid (the paper's add_to_demand would buy at any price, spikes included).
  battery_load_rule: demand_bid
  offers:                            # the other players, the same every interval
    - {power_mw: 200, price_aud_per_mwh: 5}
    - {power_mw: 100, price_aud_per_mwh: 9}
    - {power_mw: 100, price_aud_per_mwh: 11}
    - {power_mw: 70,  price_aud_per_mwh: 15}
    - {power_mw: 153, price_aud_per_mwh: 19}
    - {power_mw: 53,  price_aud_per_mwh: 20}
    - {power_mw: 160, price_aud_per_mwh: 22}
    - {power_mw: 53,  price_aud_per_mwh: 23}
    - {power_mw: 100, price_aud_per_mwh: 25}
    - {power_mw: 33,  price_aud_per_mwh: 30}
    - {power_mw: 53,  price_aud_per_mwh: 31}
    - {power_mw: 65,  price_aud_per_mwh: 34}
    - {power_mw: 25,  price_aud_per_mwh: 40}
    - {power_mw: 58,  price_aud_per_mwh: 42}
    - {power_mw: 50,  price_aud_per_mwh: 48}
    - {power_mw: 40,  price_aud_per_mwh: 51}
    - {power_mw: 70,  price_aud_per_mwh: 56}
    - {power_mw: 70,  price_aud_per_mwh: 58}
    - {power_mw: 100, price_aud_per_mwh: 61}
    - {power_mw: 60,  price_aud_per_mwh: 65}
    - {power_mw: 120, price_aud_per_mwh: 72}
    - {power_mw: 120, price_aud_per_mwh: 74}
    - {power_mw: 50,  price_aud_per_mwh: 78}
    - {power_mw: 50,  price_aud_per_mwh: 81}
    - {power_mw: 70,  price_aud_per_mwh: 84}
    - {power_mw: 100, price_aud_per_mwh: 86}
    - {power_mw: 80,  price_aud_per_mwh: 87}
    - {power_mw: 100, price_aud_per_mwh: 89}
    - {power_mw: 100, price_aud_per_mwh: 93}
    - {power_mw: 100, price_aud_per_mwh: 95}
    - {power_mw: 100, price_aud_per_mwh: 96}
    - {power_mw: 100, price_aud_per_mwh: 97}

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
  horizon: 288                 # 24 h of 5-minute intervals
  # The MarketState's forecast on the feed is the feed's (feed.forecast below): known at
  # bid time, made from the reports already in. (This field is the emulator's.)
  forecast: seasonal_day
  solver: piqp                 # the price-taker MPC (mpc): banded QP, O(H) per iteration
  response: anchored           # the price-maker MPCs learn the price change they cause by
                               # price level (the offers move with the price level)
  offer_pricing: value         # offers at the value of the energy they move

feed:
  base_url: https://nemweb.com.au
  report: PUBLIC_DISPATCHIS_   # one 5-minute interval per report
  poll_s: 15
  timeout_s: 10
  attempts: 5
  backoff_s: 0.5
  max_fill_intervals: 0        # never invent a price for a missing interval
  # Estimated from the history-anchored market (`pricemaker impact --config
  # configs/history.yaml`, docs/history.md): SA1 moves by a median 20 $/MWh when this
  # battery sells or buys 300 MW, so 20 / 300 $/MWh per MW. 0 would settle as a
  # price-taker, as if 300 MW moved SA1's price by nothing.
  impact_aud_per_mwh_per_mw: 0.067
  forecast: seasonal_day       # the same 5 minutes a day earlier (learned: trees refitted
                               # weekly; slower to warm up)
