"""The paper's MPC run end to end: outputs that agree with each other and with the
physics, the faithful accounting, and the CLI as a user runs it."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from foundation.records import INTERVAL_COLUMNS
from tests.conftest import PAPER_CONFIG, REPO


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == INTERVAL_COLUMNS
        return list(reader)


def num(cell: str) -> float:
    return float(cell) if cell != "" else math.nan


def test_summary_agrees_with_the_rows_it_came_from(paper_run):
    result, out = paper_run
    rows = read_rows(out / "intervals.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert len(rows) == summary["intervals"] == 5809
    assert rows[0]["interval_end"] == "2018-06-02T00:00:00"
    assert rows[-1]["interval_end"] == "2018-10-01T00:00:00"
    assert summary["days"] == pytest.approx(5809 * 0.5 / 24)
    price = [num(r["clearing_price_aud_per_mwh"]) for r in rows]
    dispatched = [num(r["dispatched_power_mw"]) for r in rows]
    bid = [num(r["bid_power_mw"]) for r in rows]
    # revenue = clearing price x dispatched MW x interval hours, row by row and in total
    for r, p, d in zip(rows, price, dispatched, strict=True):
        assert num(r["revenue_aud"]) == pytest.approx(p * d * 0.5, rel=1e-12, abs=1e-9)
    revenue = sum(p * d * 0.5 for p, d in zip(price, dispatched, strict=True))
    assert summary["revenue_aud"] == pytest.approx(revenue, rel=1e-9)
    assert summary["revenue_per_day_aud"] == pytest.approx(revenue / summary["days"], rel=1e-9)
    assert summary["cleared_share"] == pytest.approx(
        sum(map(abs, dispatched)) / sum(map(abs, bid)), rel=1e-9)
    with_bid = [b for b in bid if b != 0]
    assert summary["generator_bid_share"] == pytest.approx(
        sum(b > 0 for b in with_bid) / len(with_bid))
    assert summary["paper_figure"] == pytest.approx(
        2 * sum(p * d for p, d in zip(price, dispatched, strict=True)) / len(rows), rel=1e-9)
    assert summary["violations_before_shield_share"] == pytest.approx(
        sum(int(r["violation_before_shield"]) for r in rows) / len(rows))
    assert summary["violations_after_shield"] == 0
    assert summary["controller"] == "mpc" and summary["scenario"] == "paper"
    assert summary["versions"]["proxsuite"] and summary["seed"] == 0
    assert summary["mpc_failures"] == 0 and summary["market_rejected_bids"] == 0
    assert revenue > 0  # the MPC makes money on the paper's scenario


def test_rows_obey_the_plant_and_the_market(paper_run):
    result, out = paper_run
    rows = read_rows(out / "intervals.csv")
    soe = 0.0
    for r in rows:
        bid, d = num(r["bid_power_mw"]), num(r["dispatched_power_mw"])
        soe -= d * 0.5  # efficiency 1: the plant's only rule
        assert num(r["soe_mwh"]) == pytest.approx(soe, abs=1e-6)
        soe = num(r["soe_mwh"])
        assert -1e-6 <= soe <= 1029 + 1e-6
        assert abs(d) <= abs(bid) + 1e-9 and d * bid >= 0  # never more, never the other way
        if bid > 0:  # the paper's bid: the forecast price, sold at the clearing price or not
            assert num(r["bid_price_aud_per_mwh"]) == num(r["forecast_price_aud_per_mwh"])
            assert num(r["bid_price_aud_per_mwh"]) <= num(r["clearing_price_aud_per_mwh"]) or d == 0
        if bid < 0:  # load added to demand: always served, never lowers the price
            assert d == bid
            assert num(r["clearing_price_aud_per_mwh"]) >= num(r["forecast_price_aud_per_mwh"])
        assert int(r["shield_fired"]) == 0 and int(r["violation_before_shield"]) == 0
    assert {p.name for p in (out / "figures").iterdir()} == {
        "two_days.png", "clearing_price_distribution.png", "soe_distribution.png",
        "bid_distribution.png"}
    assert all(p.stat().st_size > 10_000 for p in (out / "figures").iterdir())


def test_faithful_accounting_moves_one_hour_of_energy_per_step(paper_config):
    import msgspec

    from pricemaker.simulate import simulate

    config = msgspec.structs.replace(paper_config, accounting="faithful")
    result = simulate(config, "mpc", None)
    soe = 0.0
    for r in result.records:
        soe = min(max(soe - r.dispatched_power_mw * 1.0, 0.0), 1029.0)
        assert r.soe_mwh == pytest.approx(soe, abs=1e-6)
    s = result.summary
    assert s["accounting"] == "faithful" and s["violations_after_shield"] == 0
    # revenue is still price x MW x interval hours (0.5 h): the authors' accounting is beside it
    assert s["revenue_aud"] == pytest.approx(
        sum(r.clearing_price_aud_per_mwh * r.dispatched_power_mw * 0.5 for r in result.records))
    assert s["authors_code_revenue_per_day"] == pytest.approx(
        sum(r.clearing_price_aud_per_mwh * r.dispatched_power_mw for r in result.records) / s["days"])


def short_config(tmp_path: Path) -> Path:
    text = PAPER_CONFIG.read_text().replace("end: 2018-10-01T00:00:00", "end: 2018-06-04T00:00:00")
    path = tmp_path / "short.yaml"
    path.write_text(text)
    return path


def pricemaker(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pricemaker.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


def test_cli_simulate_writes_the_outputs(tmp_path):
    out = tmp_path / "run"
    proc = pricemaker("simulate", "--config", str(short_config(tmp_path)), "--controller", "mpc",
                      "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    # The terminal shows the summary as a table; its figures are the file's.
    line = next(x for x in proc.stdout.splitlines() if x.startswith("revenue per day"))
    assert line.split()[-2] == f"{summary['revenue_per_day_aud']:,.2f}"
    assert f"{summary['intervals']} ({summary['days']:.2f})" in proc.stdout
    assert summary["intervals"] == 97
    assert len(read_rows(out / "intervals.csv")) == 97
    assert len(list((out / "figures").glob("*.png"))) == 4


def test_cli_reports_a_bad_config_and_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PAPER_CONFIG.read_text().replace("seed: 0", "seed: 0\nsede: 1"))
    proc = pricemaker("simulate", "--config", str(bad), "--controller", "mpc",
                      "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert "unknown field `sede`" in proc.stderr and "Traceback" not in proc.stderr
