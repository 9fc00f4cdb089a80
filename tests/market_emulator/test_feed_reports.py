"""Today's reports, as the feed adapter reads them file by file: real 2024 NEMWEB files
of kinds it does not take are counted rejections that say why (they were "read" in
silence), line numbers are exact, and a truncated file publishes nothing."""

from __future__ import annotations

import io
import zipfile
from datetime import datetime
from pathlib import Path

import msgspec
import pytest

from foundation.config import load_config
from market_emulator.feed_service import FeedService
from market_emulator.mms import read_report, reports_from_bytes
from market_emulator.nemweb import DirectorySource
from tests.conftest import PAPER_CONFIG

REPORTS = Path(__file__).resolve().parents[1] / "data" / "aemo_reports"
TRADINGIS = "PUBLIC_TRADINGIS_202403031335_0000000412683134.zip"
IRSR = "PUBLIC_TRADING_IRSR_202403031935_0000000412705721.zip"
ROOFTOP = "PUBLIC_ROOFTOP_PV_ACTUAL_MEASUREMENT_20240303200000_0000000412707330.zip"
NETWORK = "PUBLIC_NETWORK_20240310200009_0000000413336789.zip"
DISPATCH = "PUBLIC_DISPATCH_202403151945_20240315194011_LEGACY.zip"
DISPATCHIS = REPORTS / "PUBLIC_DISPATCHIS_202512270005_0000000495867501.CSV"


def _feed(tmp_path: Path, resolution_min: int, source=None, region: str | None = None
          ) -> FeedService:
    cfg = load_config(PAPER_CONFIG)
    cfg = msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, resolution_min=resolution_min))
    return FeedService(cfg, source or DirectorySource(tmp_path), tmp_path / "out", live=False,
                       region=region)


@pytest.mark.parametrize("name, resolution, says", [
    (TRADINGIS, 5, "TRADING.PRICE has SA1's 5-minute price but the report carries no "
                   "regional demand"),
    (TRADINGIS, 30, "TRADING.PRICE here is 5-minute data (TRADING.PRICE has been "
                    "five-minute data since five-minute settlement began on 1 October 2021)"),
    (IRSR, 5, "no table this adapter reads (it has TRADING.IRSR v2"),
    (ROOFTOP, 30, "no table this adapter reads (it has ROOFTOP.ACTUAL v2"),
    (NETWORK, 5, "no table this adapter reads (it has NETWORK.OUTAGECONSTRAINTSET v1, "
                 "NETWORK.OUTAGEDETAIL v4"),
    (DISPATCH, 30, "DREGION here is 5-minute data; the adapter runs at 30 minutes"),
])
def test_a_file_that_yields_no_interval_is_a_rejection_that_says_why(tmp_path, name,
                                                                     resolution, says):
    """Each gave no interval, no warning and no rejection (or a misleading "line None: no
    demand for SA1"): now the file is rejected, named, with the reason."""
    got, items, rejected = _feed(tmp_path, resolution)._parse(name, (REPORTS / name).read_bytes())
    assert got == name and items == []
    assert [kind for kind, _ in rejected] == ["file"]
    assert says in rejected[0][1] and name in rejected[0][1], rejected
    assert "line None" not in rejected[0][1]


def test_a_network_report_renamed_as_dispatch_is_still_refused(tmp_path):
    """The name does not decide what is read: the tables do."""
    data = (REPORTS / NETWORK).read_bytes()
    _, items, rejected = _feed(tmp_path, 5)._parse("PUBLIC_DISPATCHIS_202403102000_1.zip", data)
    assert items == [] and rejected[0][0] == "file"
    assert "no table this adapter reads" in rejected[0][1]


def test_todays_dispatch_report_is_read_exactly(tmp_path):
    """A 2024 DISPATCH report: SA1's price and demand from its own DREGION row."""
    _, items, rejected = _feed(tmp_path, 5)._parse(DISPATCH, (REPORTS / DISPATCH).read_bytes())
    assert rejected == [] and len(items) == 1
    t = read_report(REPORTS / DISPATCH).table("DREGION")
    row = next(r for r in t.rows if r[t.columns.index("REGIONID")] == "SA1"
               and r[t.columns.index("INTERVENTION")] == "0")
    it = items[0]
    assert it.interval_end == datetime(2024, 3, 15, 19, 45)
    assert it.price_aud_per_mwh == float(row[t.columns.index("RRP")])
    assert it.demand_mw == float(row[t.columns.index("TOTALDEMAND")])


def test_line_numbers_are_exact_after_a_malformed_row(tmp_path):
    """A malformed row of DISPATCH,PRICE before SA1's, then SA1's price not a number: the
    second rejection names SA1's own line (it was one off: lines were counted from the
    table's header over the rows kept)."""
    lines = DISPATCHIS.read_text().split("\n")
    sa1 = next(i for i, r in enumerate(lines) if r.startswith("D,DISPATCH,PRICE,")
               and ",SA1," in r)
    malformed = ",".join(lines[sa1].split(",")[:-3])  # three fields short
    lines.insert(sa1, malformed)
    fields = lines[sa1 + 1].split(",")
    rrp = read_report(DISPATCHIS).table("DISPATCH.PRICE").columns.index("RRP") + 4
    fields[rrp] = "not-a-price"
    lines[sa1 + 1] = ",".join(fields)
    footer = next(i for i, r in enumerate(lines) if r.startswith('C,"END OF REPORT"'))
    lines[footer] = f'C,"END OF REPORT",{footer + 1}'
    data = "\n".join(lines).encode()
    _, items, rejected = _feed(tmp_path, 5)._parse("x.CSV", data)
    rows = [reason for kind, reason in rejected if kind == "row"]
    assert any(f"line {sa1 + 1}:" in r and "values" in r for r in rows), rows  # the malformed
    assert any(f"line {sa1 + 2}:" in r and "not-a-price" in r for r in rows), rows  # SA1's


def _zip(name: str, csv: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(name, csv)
    return buf.getvalue()


def test_a_truncated_report_in_an_intact_zip_publishes_nothing(tmp_path):
    """A CSV cut inside an intact zip (no END OF REPORT footer): it was a row rejection
    and its intervals were published; now the file is rejected and nothing of it goes out.
    Cut after SA1's rows, so that its price and demand are in the part that came."""
    text = DISPATCHIS.read_bytes()
    cut = text[: text.index(b"D,DISPATCH,REGIONSUM") + 3000]
    assert b"END OF REPORT" not in cut
    assert reports_from_bytes("x.CSV", cut)[0].complete is False
    data = _zip(DISPATCHIS.name, cut)
    _, items, rejected = _feed(tmp_path, 5)._parse("PUBLIC_DISPATCHIS_x.zip", data)
    assert items == [] and [k for k, _ in rejected] == ["file"]
    assert 'truncated (no "END OF REPORT" footer): nothing of it is published' in rejected[0][1]

    class Live:  # a source that can fetch the file again (NEMWEB: NemwebClient.retry)
        asked: list[str] = []

        def poll(self):
            return []

        def retry(self, name):
            self.asked.append(name)
            return True

    live = Live()
    _, items, rejected = _feed(tmp_path, 5, live)._parse("PUBLIC_DISPATCHIS_x.zip", data)
    assert items == [] and rejected[0][1].endswith("kept aside, fetched again")
    assert live.asked == ["PUBLIC_DISPATCHIS_x.zip"]
    # The complete copy, when it comes, is read.
    _, items, rejected = _feed(tmp_path, 5, live)._parse(
        "PUBLIC_DISPATCHIS_x.zip", _zip(DISPATCHIS.name, text))
    assert rejected == [] and len(items) == 1


@pytest.mark.parametrize(("column", "value", "says"), [
    ("RRP", "1e308", "outside the floor and cap in force"),
    ("RRP", "-2000", "outside the floor and cap in force"),
])
def test_a_price_outside_the_limits_is_rejected_per_row(tmp_path, column, value, says):
    """Today's DISPATCHIS with SA1's price made absurd: that row is rejected with its
    reason, nothing of it is forecast onward; the other regions' rows do not matter."""
    lines = DISPATCHIS.read_text().split("\n")
    sa1 = next(i for i, r in enumerate(lines) if r.startswith("D,DISPATCH,PRICE,")
               and ",SA1," in r)
    fields = lines[sa1].split(",")
    at = read_report(DISPATCHIS).table("DISPATCH.PRICE").columns.index(column) + 4
    fields[at] = value
    lines[sa1] = ",".join(fields)
    _, items, rejected = _feed(tmp_path, 5)._parse("x.CSV", "\n".join(lines).encode())
    assert items == []
    assert any(kind == "row" and says in reason and "RRP" in reason
               for kind, reason in rejected), rejected


def test_a_demand_that_is_no_demand_is_rejected_per_row(tmp_path):
    """SA1's TOTALDEMAND made -1e308 in today's DISPATCHIS: that row is rejected with its
    reason; another region's interval from the same file is kept."""
    lines = DISPATCHIS.read_text().split("\n")
    sa1 = next(i for i, r in enumerate(lines) if r.startswith("D,DISPATCH,REGIONSUM,")
               and ",SA1," in r)
    fields = lines[sa1].split(",")
    fields[read_report(DISPATCHIS).table("DISPATCH.REGIONSUM").columns.index("TOTALDEMAND")
           + 4] = "-1e308"
    lines[sa1] = ",".join(fields)
    data = "\n".join(lines).encode()
    _, items, rejected = _feed(tmp_path, 5)._parse("x.CSV", data)
    assert items == []
    assert any(kind == "row" and "demand -1e+308 MW outside [0, 100000]" in reason
               for kind, reason in rejected), rejected
    _, vic, _ = _feed(tmp_path, 5, region="VIC1")._parse("x.CSV", data)
    assert len(vic) == 1 and vic[0].region == "VIC1"
