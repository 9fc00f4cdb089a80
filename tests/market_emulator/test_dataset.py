"""The shipped dataset: rebuilt from the raw reports it matches byte for byte, and the
loader rejects every kind of bad data with where and why."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from market_emulator.dataset import (
    COLUMNS,
    DatasetError,
    build_dataset,
    load_dataset,
    shipped_dataset_path,
)


def test_shipped_dataset_loads_alone_and_covers_the_months():
    ds = load_dataset()  # checks the SHA-256 against the provenance file too
    cov = ds.coverage()
    for region in ("NSW1", "QLD1", "SA1", "TAS1", "VIC1"):
        assert cov[f"{region}/5min"] == {"first_interval_end": "2018-06-01T04:05:00",
                                         "last_interval_end": "2018-11-01T04:00:00",
                                         "intervals": 153 * 288}
        assert cov[f"{region}/30min"]["intervals"] == 153 * 48
    sa1 = ds.series("SA1", 30)
    # SCENARIO.md gives SA1 demand "558 to 2,344 MW, mean 1,301 MW": those are the figures of
    # the whole June-October data; the paper's span itself is 568 to 2,344 MW, mean 1,342.
    assert (sa1.demand_mw.min(), sa1.demand_mw.max()) == (558.53, 2343.92)
    assert round(sa1.demand_mw.mean()) == 1301
    i = sa1.index_of(np.datetime64("2018-06-02T00:00"))
    j = sa1.index_of(np.datetime64("2018-10-01T00:00"))
    span = sa1.demand_mw[i:j + 1]
    assert len(span) == 5809
    assert (span.min(), span.max(), round(span.mean())) == (568.15, 2343.92, 1342)
    assert shipped_dataset_path().stat().st_size < 5_000_000


def test_provenance_names_every_source_with_its_hash(aemo_dir):
    prov = json.loads(shipped_dataset_path().with_name(
        shipped_dataset_path().name + ".provenance.json").read_text())
    assert prov["data"] == "AEMO"
    sources = {s["name"]: s["sha256"] for s in prov["source_files"]}
    raw = sorted(p.name for p in (aemo_dir / "PUBLIC_PRICES").glob("PUBLIC_PRICES_*.zip"))
    assert sorted(sources) == raw and len(raw) == 153


def test_rebuild_from_raw_reports_is_byte_identical(aemo_dir, tmp_path):
    out = tmp_path / "rebuilt.csv.gz"
    prov = build_dataset(aemo_dir / "PUBLIC_PRICES", out)
    assert out.read_bytes() == shipped_dataset_path().read_bytes()
    assert prov["table_versions_used"] == {"DREGION": [3], "TREGION": [2]}


def test_intervention_rows_are_dropped(aemo_dir):
    # SOURCES.md: 2018 SA directions add INTERVENTION=1 rows; only INTERVENTION=0 is kept.
    from market_emulator.mms import read_report

    day = sorted((aemo_dir / "PUBLIC_PRICES").glob("PUBLIC_PRICES_*.zip"))
    for path in day:
        table = read_report(path).table("DREGION")
        if "1" in table.column("INTERVENTION"):
            break
    else:
        pytest.fail("no report with intervention rows")
    ds = load_dataset()
    sel = ds.frame[(ds.frame.resolution_min == 5)]
    assert not sel.duplicated(["region", "interval_end"]).any()


# ---------------------------------------------------------------- loader rejects


def _write(tmp_path, lines: list[str]):
    path = tmp_path / "d.csv.gz"
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return path


@pytest.fixture
def sample_lines() -> list[str]:
    with gzip.open(shipped_dataset_path(), "rt") as f:
        head = [next(f).rstrip("\n") for _ in range(1)]
        rows = [line.rstrip("\n") for line in f if ",SA1,30," in line][:10]
    assert head[0] == ",".join(COLUMNS)
    return head + rows


def test_sample_is_valid(tmp_path, sample_lines):
    ds = load_dataset(_write(tmp_path, sample_lines), check_provenance=False)
    assert len(ds.series("SA1", 30).interval_end) == 10


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda L: L[:4] + L[5:], r"gap in SA1 30-min data: no interval between .* \(1 missing; lines 4 and 5\)"),
    (lambda L: L + [L[3]], r"duplicate interval SA1 30-min ending .* \(lines"),
    (lambda L: L[:2] + [L[2].rsplit(",", 2)[0] + ",60000,50.0"] + L[3:], r"line 3: demand_mw = 60000.0 outside"),
    (lambda L: L[:2] + [L[2].rsplit(",", 1)[0] + ",15000"] + L[3:], r"line 3: rrp_aud_per_mwh = 15000.0 outside \[-1000.0, 14200.0\]"),
    (lambda L: L[:2] + [L[2].rsplit(",", 1)[0] + ",-1000.5"] + L[3:], r"line 3: rrp_aud_per_mwh = -1000.5 outside"),
    (lambda L: L[:2] + [L[2].rsplit(",", 1)[0] + ",abc"] + L[3:], r"line 3: rrp_aud_per_mwh = 'abc' is not a finite number"),
    (lambda L: L[:2] + [L[2].rsplit(",", 1)[0] + ",nan"] + L[3:], r"line 3: rrp_aud_per_mwh = 'nan' is not a finite number"),
    (lambda L: L[:2] + [L[2].replace("SA1", "XX9")] + L[3:], r"line 3: region = 'XX9'"),
    (lambda L: L[:2] + [L[2].replace(",30,", ",15,")] + L[3:], r"line 3: resolution_min = '15'"),
    (lambda L: L[:2] + ["2018/06/01 05:00:00" + L[2][19:]] + L[3:], r"line 3: interval_end = '2018/06/01 05:00:00' is not an ISO time"),
    (lambda L: ["interval_end,region,demand_mw"] + L[1:], r"columns \['interval_end', 'region', 'demand_mw'\]"),
])
def test_loader_rejects(tmp_path, sample_lines, mutate, message):
    with pytest.raises(DatasetError, match=message):
        load_dataset(_write(tmp_path, mutate(list(sample_lines))), check_provenance=False)


def test_changed_file_fails_its_provenance(tmp_path, sample_lines):
    path = _write(tmp_path, sample_lines)
    (tmp_path / "d.csv.gz.provenance.json").write_text(json.dumps({"file_sha256": "0" * 64}))
    with pytest.raises(DatasetError, match="does not match its provenance"):
        load_dataset(path)
    (tmp_path / "d.csv.gz.provenance.json").unlink()
    with pytest.raises(DatasetError, match="provenance file .* is missing"):
        load_dataset(path)
