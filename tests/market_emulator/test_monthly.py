"""AEMO's monthly tables: the same rows from NEMOSIS's parquet and AEMO's zipped MMS CSV,
with their provenance; duplicates, a cut file and a half-hour short of prices refused; the
pre-dispatch gate rule (no run published after the gate changes a bid); a dataset of
prices alone drives only the history-anchored market."""

from __future__ import annotations

import json
import shutil
import zipfile

import msgspec
import numpy as np
import pandas as pd
import pytest

from foundation.config import load_config
from market_emulator.dataset import (
    DatasetError,
    load_dataset,
    predispatch_path,
    shipped_dataset_path,
)
from market_emulator.monthly import (
    MonthlyTableError,
    dispatch_prices,
    load_predispatch,
    predispatch_runs,
    read_table,
    trading_prices,
)
from tests.conftest import AEMO_DIR, REPO

DATA = REPO / "tests" / "data" / "mmsdm"
DISPATCH, PREDISPATCH = (f"PUBLIC_DVD_{t}_202101010000" for t in ("DISPATCHPRICE",
                                                                   "PREDISPATCHPRICE"))
CONFIG = REPO / "configs" / "history-2021-01.yaml"


def test_the_parquet_and_the_mms_csv_give_the_same_rows_with_their_provenance() -> None:
    for stem, table, read in ((DISPATCH, "DISPATCHPRICE", dispatch_prices),
                              (PREDISPATCH, "PREDISPATCHPRICE", predispatch_runs)):
        nemosis, aemo = (read_table(DATA / f"{stem}{ext}", table) for ext in (".parquet", ".zip"))
        pd.testing.assert_frame_equal(read(nemosis), read(aemo))
        assert nemosis.provenance["format"] == "parquet (NEMOSIS)"
        assert nemosis.provenance["version"] is None  # (the parquet does not record it)
        assert aemo.provenance["format"] == "MMS CSV (AEMO)"
        assert aemo.provenance["version"] == (4 if table == "DISPATCHPRICE" else 5)
        for t, ext in ((nemosis, ".parquet"), (aemo, ".zip")):
            import hashlib

            raw = (DATA / f"{stem}{ext}").read_bytes()
            assert t.provenance["sha256"] == hashlib.sha256(raw).hexdigest()
            assert t.provenance["bytes"] == len(raw)
    runs = predispatch_runs(read_table(DATA / f"{PREDISPATCH}.zip", "PREDISPATCHPRICE"))
    # As AEMO published them (float32 in the parquet, read back to its decimals)
    assert runs["rrp_aud_per_mwh"].iloc[0] == 34.58605
    assert runs["published"].iloc[0] == np.datetime64("2021-01-07T23:31:27")


def test_the_trading_price_is_the_mean_of_six_five_minute_prices() -> None:
    five = dispatch_prices(read_table(DATA / f"{DISPATCH}.zip", "DISPATCHPRICE"))
    half = trading_prices(five)
    assert len(half) == 4 and half["interval_end"].iloc[0] == pd.Timestamp("2021-01-08 00:30")
    first_six = five["rrp_aud_per_mwh"].iloc[:6].to_numpy()
    assert half["rrp_aud_per_mwh"].iloc[0] == pytest.approx(first_six.sum() / 6, rel=1e-15)
    with pytest.raises(MonthlyTableError, match="5 five-minute prices, not 6"):
        trading_prices(five.iloc[1:])


def _rewrite_zip(src, dst, edit) -> None:
    with zipfile.ZipFile(src) as z:
        (name,) = z.namelist()
        text = z.read(name).decode()
    with zipfile.ZipFile(dst, "w") as z:
        z.writestr(name, edit(text))


def test_duplicates_a_cut_file_and_a_foreign_file_are_refused(tmp_path) -> None:
    def twice(text: str) -> str:
        lines = text.splitlines()
        lines.insert(3, lines[2])  # the first data row again
        lines[-1] = f'C,"END OF REPORT",{len(lines)}'
        return "\n".join(lines) + "\n"

    dup = tmp_path / f"{DISPATCH}.zip"
    _rewrite_zip(DATA / f"{DISPATCH}.zip", dup, twice)
    with pytest.raises(MonthlyTableError, match="share their key .*interval_end 2021-01-08 00:05"):
        dispatch_prices(read_table(dup, "DISPATCHPRICE"))
    cut = tmp_path / f"{PREDISPATCH}.zip"
    cut.write_bytes((DATA / f"{PREDISPATCH}.zip").read_bytes()[:5000])
    with pytest.raises(MonthlyTableError, match="unreadable zip"):
        read_table(cut, "PREDISPATCHPRICE")
    short = tmp_path / f"{DISPATCH}.csv"  # the footer's count says lines are missing
    with zipfile.ZipFile(DATA / f"{DISPATCH}.zip") as z:
        text = z.read(z.namelist()[0]).decode()
    lines = text.splitlines()
    short.write_text("\n".join(lines[:10] + lines[-1:]) + "\n")
    with pytest.raises(MonthlyTableError, match="footer declares"):
        read_table(short, "DISPATCHPRICE")
    cut_parquet = tmp_path / f"{DISPATCH}.parquet"
    cut_parquet.write_bytes((DATA / f"{DISPATCH}.parquet").read_bytes()[:3000])
    with pytest.raises(MonthlyTableError, match="not a readable parquet"):
        read_table(cut_parquet, "DISPATCHPRICE")
    with pytest.raises(MonthlyTableError, match="no PREDISPATCHPRICE table"):
        read_table(DATA / f"{DISPATCH}.zip", "PREDISPATCHPRICE")


def test_the_shipped_month_is_the_source_tables_rebuilt(tmp_path) -> None:
    """`pricemaker data monthly` on the real tables gives the shipped files byte for
    byte (when the source is on this machine)."""
    src = AEMO_DIR / "predispatch_2021_01"
    if not src.is_dir():
        pytest.skip(f"the January 2021 tables are not at {src}")
    from market_emulator.monthly import build_monthly

    build_monthly(src / f"{DISPATCH}.parquet", src / f"{PREDISPATCH}.parquet", tmp_path,
                  stem="aemo_prices_2021_01")
    shipped = shipped_dataset_path("aemo_prices_2021_01")
    for name in (shipped.name, predispatch_path("aemo_prices_2021_01").name):
        assert (tmp_path / name).read_bytes() == (shipped.parent / name).read_bytes(), name
    prov = json.loads((shipped.parent / (shipped.name + ".provenance.json")).read_text())
    assert prov["source_files"][0]["sha256"] == \
        "051849c7045cbce75375a373862d70435378dc9ac48b7dec713cacf028e92f1f"


def test_a_dataset_of_prices_alone_drives_only_the_history_market() -> None:
    d = load_dataset("aemo_prices_2021_01")
    assert not d.has_demand and load_dataset().has_demand
    cfg = load_config(CONFIG)
    paper = load_config(REPO / "configs" / "paper.yaml")
    fixed = msgspec.structs.replace(cfg, market=msgspec.structs.replace(
        paper.market, battery_load_rule="demand_bid"))
    from market_emulator.scenario import build_scenario

    with pytest.raises(DatasetError, match="has prices but no demand"):
        build_scenario(fixed)


@pytest.mark.parametrize("forecast", ["predispatch", "predispatch_corrected"])
def test_each_bid_knows_the_latest_run_published_before_its_gate(tmp_path, forecast) -> None:
    """The run used for an interval is the latest published at or before its start
    (on January 2021's data: the one whose first period ends there); every run
    published after an interval's gate changed (prices x 10) changes neither that
    interval's forecast nor any bid up to it (pre-dispatch as published, and with its
    error learned by level: that learns from earlier runs and cleared prices only)."""
    from market_emulator.scenario import build_scenario
    from pricemaker.simulate import simulate

    cfg = load_config(CONFIG)
    cfg = msgspec.structs.replace(cfg, mpc=msgspec.structs.replace(cfg.mpc, forecast=forecast))
    short = msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, end=cfg.data.start.replace(hour=12)))  # 24 intervals
    s = build_scenario(short)
    table = load_predispatch(predispatch_path(cfg.data.dataset), "SA1")
    gates = (s.interval_end[:s.n_intervals] - np.timedelta64(30, "m")).astype("datetime64[s]")
    used = np.searchsorted(table.published, gates, side="right") - 1
    assert np.array_equal(table.run_end[used], gates)  # the run ending at the gate
    assert np.all(table.published[used] <= gates)
    assert np.all(table.published[used + 1] > gates)  # the next one came after
    first = s.price_forecast_aud_per_mwh[0, 0]
    assert first == table.rrp_aud_per_mwh[used[0]][1]  # its second period: this interval
    # (the correction has learned nothing at the first interval: nothing had cleared)

    # The same month with every run published after interval 11's gate altered.
    i = 11
    src = shipped_dataset_path("aemo_prices_2021_01")
    for f in (src, src.with_name(src.name + ".provenance.json")):
        shutil.copy(f, tmp_path / f.name)
    frame = pd.read_csv(predispatch_path(cfg.data.dataset), dtype=str, keep_default_na=False)
    late = pd.to_datetime(frame["published"]).to_numpy() > gates[i]
    prices = frame["rrp_aud_per_mwh"].astype(float)
    frame.loc[late, "rrp_aud_per_mwh"] = (prices[late] * 10 + 7).map(repr)
    altered = tmp_path / predispatch_path(cfg.data.dataset).name
    frame.to_csv(altered, index=False, compression={"method": "gzip", "mtime": 0})
    import hashlib

    (altered.parent / (altered.name + ".provenance.json")).write_text(json.dumps(
        {"file_sha256": hashlib.sha256(altered.read_bytes()).hexdigest()}))
    moved = msgspec.structs.replace(short, data=msgspec.structs.replace(
        short.data, dataset=str(tmp_path / src.name)))
    t = build_scenario(moved)
    assert np.array_equal(t.price_forecast_aud_per_mwh[:i + 1], s.price_forecast_aud_per_mwh[:i + 1],
                          equal_nan=True)
    assert not np.array_equal(t.price_forecast_aud_per_mwh[i + 1:],
                              s.price_forecast_aud_per_mwh[i + 1:], equal_nan=True)
    a = simulate(short, "mpc_dp_learned", None).records
    b = simulate(moved, "mpc_dp_learned", None).records
    assert a[:i + 1] == b[:i + 1]
