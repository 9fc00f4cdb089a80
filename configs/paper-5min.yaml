# The paper's scenario at the NEM's settlement interval since 1 October 2021: five
# minutes. Everything else is the paper's (configs/paper.yaml): SA1 2018 demand (AEMO's
# 5-minute DREGION TOTALDEMAND), 32 fixed offers, a 1,029 MWh / 300 MW battery; the MPC
# plans 24 h ahead (288 intervals) with PIQP on the banded form (bidder/mpc.py). The
# learner's k schedule counts intervals, so its hold (400) is 33 hours here instead of
# 8 days.
name: paper-5min
seed: 0
accounting: corrected        # or faithful: the authors' code's accounting (see README)

data:
  region: SA1
  resolution_min: 5
  start: 2018-06-02T00:00:00   # end of the first interval, NEM time (inclusive)
  end: 2018-10-01T00:00:00     # end of the last interval (inclusive): 34,849 intervals
  dataset: null                # null = the dataset shipped with the package

market:
  battery_load_rule: add_to_demand   # the paper: charging MW are added to the demand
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
  forecast: no_battery_clearing_price
  solver: piqp                 # banded QP, O(H) per iteration: ~1 ms a plan at H = 288
