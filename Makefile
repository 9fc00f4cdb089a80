# The two commands of the README: `make run` (the paper scenario end to end: emulator
# and bidder as separate processes over Zenoh) and `make test`. Both create the virtual
# environment and install on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RUN_DIR ?= runs/paper

.PHONY: run test test-browser test-slow bench soak scale beyond uncertainty value predispatch replay data clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --upgrade pip
	# torch first, pinned: the CPU build (a plain or newer torch pulls a multi-GB CUDA build).
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/pricemaker run --config configs/paper.yaml --out $(RUN_DIR) --overwrite

test: $(STAMP)
	$(BIN)/python -m pytest -n 2

# The live view in a real browser: Debian's chromium (installed with apt-get where it is
# missing) driven by Playwright from PyPI (no browser download); screenshots in runs/browser/.
test-browser: $(STAMP)
	@command -v chromium >/dev/null || { \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get install -y -qq chromium >/dev/null 2>&1 || \
		{ $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium; }; }
	$(BIN)/pip install --quiet -e '.[test,browser]'
	$(BIN)/python -m pytest -m browser tests/browser

test-slow: $(STAMP)
	$(BIN)/python -m pytest -n 2 -m slow

bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,bench]'
	$(BIN)/python benchmarks/bench_foundation.py
	$(BIN)/python benchmarks/bench_services.py

# A hostile flood beside the running loop, alternated with clean runs (a few minutes).
soak: $(STAMP)
	$(BIN)/python benchmarks/bench_soak.py

# N batteries on N markets streaming to one trainer, N = 1, 2, 4, 8 (a few minutes).
scale: $(STAMP)
	$(BIN)/python benchmarks/bench_scale.py

# Beyond the paper (README, docs/beyond.md): the decomposition from the secant MPC to the
# oracle, every controller over 3 seeds with the report (three processes each), the
# held-out months, the market-power sweeps (paper stack, SA1; fleet stack, four regions,
# learners over 3 seeds) and the other players against history. About 90 minutes on 2 cores.
beyond: $(STAMP)
	$(BIN)/pricemaker decompose --config configs/paper.yaml --out runs/decompose
	$(BIN)/pricemaker run --config configs/paper.yaml --no-view --seeds 3 --out runs/beyond \
		--controllers mpc supervised_ac mpc_pm_known mpc_pm_learned supervised_ac_pm \
		mpc_dp_known mpc_dp_learned residual_ac
	$(BIN)/pricemaker heldout --config configs/paper.yaml --out runs/heldout
	$(BIN)/pricemaker sweep --config configs/paper.yaml --out runs/sweep \
		--controllers mpc mpc_pm_known mpc_pm_learned mpc_dp_known mpc_dp_learned
	$(BIN)/pricemaker sweep --config configs/paper.yaml --out runs/sweep-learners \
		--power-mw 100 300 600 --duration-h 3.43 --seeds 3 \
		--controllers supervised_ac residual_ac mpc_pm_learned
	$(BIN)/pricemaker sweep --config configs/fleet.yaml --out runs/sweep-fleet \
		--regions SA1 VIC1 NSW1 QLD1 --power-mw 100 300 600 --duration-h 3.43 \
		--controllers mpc mpc_pm_known mpc_pm_learned mpc_dp_known mpc_dp_learned
	$(BIN)/pricemaker sweep --config configs/fleet.yaml --out runs/sweep-fleet-learners \
		--regions SA1 VIC1 NSW1 QLD1 --power-mw 300 --duration-h 3.43 --seeds 3 \
		--controllers supervised_ac residual_ac mpc_pm_learned
	$(BIN)/pricemaker players --out runs/players

# Real prices, real uncertainty (docs/history.md): the history-anchored market's forecasts
# and price impact, then every controller under each forecast in SA1 and under the learned
# forecast in the four mainland regions, and the exact MPCs on price scenarios (about 110
# minutes on 2 cores).
ALL_CONTROLLERS := mpc supervised_ac mpc_pm_known mpc_pm_learned supervised_ac_pm \
	mpc_dp_known mpc_dp_learned residual_ac
uncertainty: $(STAMP)
	$(BIN)/pricemaker forecasts --config configs/history.yaml --out runs/uncertainty/forecasts
	$(BIN)/pricemaker impact --config configs/history.yaml --out runs/uncertainty/impact
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/uncertainty/sa1 \
		--regions SA1 --power-mw 300 --duration-h 3.43 --seeds 3 \
		--forecasts no_battery_clearing_price persistence seasonal_day seasonal_week learned \
		--controllers $(ALL_CONTROLLERS)
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/uncertainty/regions \
		--regions NSW1 QLD1 SA1 VIC1 --power-mw 300 --duration-h 3.43 --seeds 3 \
		--forecasts learned \
		--controllers mpc supervised_ac mpc_dp_known mpc_dp_learned residual_ac
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/uncertainty/scenarios \
		--regions SA1 --power-mw 300 --duration-h 3.43 --forecasts learned seasonal_day \
		--bids pair curve --uncertainty none error_scenarios \
		--controllers mpc_dp_learned mpc_dp_known
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/uncertainty/scenario-regions \
		--regions NSW1 QLD1 VIC1 --power-mw 300 --duration-h 3.43 --forecasts learned \
		--bids pair curve --uncertainty none error_scenarios \
		--controllers mpc_dp_learned mpc_dp_known

# January 2021 on AEMO's own pre-dispatch forecasts (docs/history.md#aemos-own-forecasts):
# the forecasts' errors, then every controller under pre-dispatch, the learned and the
# seasonal forecasts and perfect foresight, as a schedule (pair) and as a curve, in the
# four mainland regions.
# Every controller the feed offers on the 2018 reports (June-October, SA1), settled in
# shadow as the feed settles them: as a price-taker, then with the estimated impact.
REPORTS ?= ../shared/data/aemo/PUBLIC_PRICES
FEED_CONTROLLERS = mpc supervised_ac mpc_pm_learned supervised_ac_pm mpc_dp_learned \
	mpc_dp_bands residual_ac
replay: $(STAMP)
	$(BIN)/pricemaker replay --config configs/history.yaml --source $(REPORTS) \
		--controllers $(FEED_CONTROLLERS) --out runs/replay-2018/price-taker --impact 0
	$(BIN)/pricemaker replay --config configs/history.yaml --source $(REPORTS) \
		--controllers $(FEED_CONTROLLERS) --out runs/replay-2018/impact --impact 0.067
	$(BIN)/pricemaker replay --config configs/paper.yaml --source $(REPORTS) \
		--controllers mpc mpc_dp_learned --out runs/replay-2018/paper-config --impact 0

# The learner of the value of stored energy against its supervisor (docs/history.md), SA1
# and the other mainland regions, and all three again with the curve's purchase limit, about 90
# minutes.
value: $(STAMP)
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/value/sa1 \
		--regions SA1 --power-mw 300 --duration-h 3.43 \
		--forecasts learned seasonal_day no_battery_clearing_price --bids pair curve bands \
		--controllers mpc_dp_learned mpc_dp_value
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/value/sa1-scenarios \
		--regions SA1 --power-mw 300 --duration-h 3.43 --forecasts learned seasonal_day \
		--bids curve bands --uncertainty error_scenarios \
		--controllers mpc_dp_learned mpc_dp_value
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/value/regions \
		--regions NSW1 QLD1 VIC1 --power-mw 300 --duration-h 3.43 --forecasts learned \
		--bids curve --controllers mpc_dp_learned mpc_dp_value
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/value/sa1-limited \
		--regions SA1 --power-mw 300 --duration-h 3.43 \
		--forecasts learned seasonal_day no_battery_clearing_price --bids curve bands \
		--set mpc.curve_purchase_limit=0.1 --controllers mpc_dp_learned mpc_dp_value
	$(BIN)/pricemaker sweep --config configs/history.yaml \
		--out runs/value/sa1-scenarios-limited --regions SA1 --power-mw 300 --duration-h 3.43 \
		--forecasts learned seasonal_day --bids curve bands --uncertainty error_scenarios \
		--set mpc.curve_purchase_limit=0.1 --controllers mpc_dp_learned mpc_dp_value
	$(BIN)/pricemaker sweep --config configs/history.yaml --out runs/value/regions-limited \
		--regions NSW1 QLD1 VIC1 --power-mw 300 --duration-h 3.43 --forecasts learned \
		--bids curve --set mpc.curve_purchase_limit=0.1 \
		--controllers mpc_dp_learned mpc_dp_value

predispatch: $(STAMP)
	$(BIN)/pricemaker forecasts --config configs/history-2021-01.yaml \
		--out runs/predispatch/forecasts \
		--forecasts predispatch predispatch_corrected learned seasonal_day persistence
	$(BIN)/pricemaker sweep --config configs/history-2021-01.yaml --out runs/predispatch/sweep \
		--regions NSW1 QLD1 SA1 VIC1 --power-mw 300 --duration-h 3.43 \
		--forecasts predispatch predispatch_corrected learned seasonal_day \
		no_battery_clearing_price \
		--bids pair curve --controllers $(ALL_CONTROLLERS) mpc_dp_bands

# Rebuild the shipped dataset from the raw AEMO reports (needs ../shared/data/aemo).
data: $(STAMP)
	$(BIN)/pricemaker data build --source ../shared/data/aemo/PUBLIC_PRICES

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
