"""The MMS C/I/D reader, on real AEMO reports and on damaged copies of them."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from market_emulator.mms import MmsFormatError, read_report, read_reports

DAY = "PUBLIC_PRICES_201806020000_20180603040524.zip"


def _day_text(aemo_dir: Path) -> str:
    with zipfile.ZipFile(aemo_dir / "PUBLIC_PRICES" / DAY) as z:
        return z.read(z.namelist()[0]).decode()


def test_public_prices_has_every_table_version(aemo_dir):
    report = read_report(aemo_dir / "PUBLIC_PRICES" / DAY, strict=True)
    assert report.header[:3] == ("C", "NEMP.WORLD", "PRICES")
    assert [(t.key, t.version) for t in report.tables] == [
        ("DREGION", 2), ("DREGION", 3), ("TREGION", 1), ("TREGION", 2)]
    assert [t.version for t in report.versions("DREGION")] == [2, 3]
    assert report.table("DREGION").version == 3  # newest by default
    assert len(report.table("TREGION").rows) == 240  # 48 intervals x 5 regions
    assert report.footer_line_count == 3366 and not report.problems
    v2, v3 = report.table("DREGION", 2), report.table("DREGION", 3)
    assert len(v3.columns) > len(v2.columns)  # AEMO added columns between versions
    # Columns are found by name: the same values whatever their position.
    assert v2.column("RRP") == v3.column("RRP")
    assert v2.column("TOTALDEMAND") == v3.column("TOTALDEMAND")
    t1, t2 = report.table("TREGION", 1), report.table("TREGION", 2)
    assert t1.column("RRP") == t2.column("RRP")
    assert not t1.has_column("INTERVENTION") and v3.has_column("INTERVENTION")


def test_dispatchis_report_tables(aemo_dir):
    report = read_report(aemo_dir / "nemweb_reports" / "sample_dispatchis.csv", strict=True)
    price = report.table("DISPATCH.PRICE")
    assert price.version == 5 and len(price.rows) == 5
    assert sorted(price.column("REGIONID")) == ["NSW1", "QLD1", "SA1", "TAS1", "VIC1"]
    regionsum = report.table("DISPATCH.REGIONSUM")
    assert regionsum.version == 9
    nsw = regionsum.column("REGIONID").index("NSW1")
    assert float(regionsum.column("TOTALDEMAND")[nsw]) == 6257.51  # SOURCES.md rounds it to 6,257.5
    assert report.footer_line_count == 985


def test_unknown_table_and_column_are_named(aemo_dir):
    report = read_report(aemo_dir / "PUBLIC_PRICES" / DAY)
    with pytest.raises(KeyError, match="no table NOPE"):
        report.table("NOPE")
    with pytest.raises(KeyError, match="no column 'NOPE'"):
        report.table("DREGION").column("NOPE")


def test_truncated_report_is_flagged_not_silently_short(aemo_dir, tmp_path):
    lines = _day_text(aemo_dir).splitlines(keepends=True)
    cut = tmp_path / "cut.CSV"
    cut.write_text("".join(lines[:1000]))
    report = read_report(cut)
    assert any("no \"END OF REPORT\" footer" in p.reason for p in report.problems)
    assert len(report.table("DREGION", 2).rows) == 998  # the rows that are there are kept
    with pytest.raises(MmsFormatError, match="truncated"):
        read_report(cut, strict=True)


def test_malformed_rows_are_rejected_with_line_and_reason(aemo_dir, tmp_path):
    lines = _day_text(aemo_dir).splitlines(keepends=True)
    lines[5] = lines[5].rstrip("\n").rsplit(",", 3)[0] + "\n"  # three values short
    lines.insert(2, "D,NOTABLE,,1,x,y\n")                      # D row with no I row
    bad = tmp_path / "bad.CSV"
    bad.write_text("".join(lines))
    report = read_report(bad)
    reasons = {p.line: p.reason for p in report.problems}
    assert "before its I row" in reasons[3]
    assert "values, header has" in reasons[7]
    assert any("footer declares 3366 lines" in r for r in reasons.values())
    good = read_report(aemo_dir / "PUBLIC_PRICES" / DAY)
    assert len(report.table("DREGION", 2).rows) == len(good.table("DREGION", 2).rows) - 1


def test_damaged_zip_is_a_clear_error(aemo_dir, tmp_path):
    data = (aemo_dir / "PUBLIC_PRICES" / DAY).read_bytes()
    broken = tmp_path / "broken.zip"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(MmsFormatError, match="broken.zip"):
        list(read_reports(broken))


def test_not_an_mms_file(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(MmsFormatError):
        read_report(f, strict=True)
