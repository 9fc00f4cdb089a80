"""The NEMWEB client against a real HTTP server on loopback serving real AEMO reports,
including a server that fails, stalls and truncates."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest

from market_emulator.nemweb import DirectorySource, NemwebClient, parse_listing
from tests.market_emulator.nemweb_server import NemwebServer

REPORTS = Path(__file__).resolve().parents[1] / "data" / "aemo_reports"
PP = "Reports/Current/Public_Prices/"
DIS = "Reports/Current/DispatchIS_Reports/"
DAYS = sorted(p.name for p in REPORTS.glob("PUBLIC_PRICES_*.zip"))


def dispatchis_zip() -> tuple[str, bytes]:
    """The real DISPATCHIS report zipped as NEMWEB serves it."""
    csv = REPORTS / "PUBLIC_DISPATCHIS_202512270005_0000000495867501.CSV"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(csv.name, csv.read_bytes())
    return csv.with_suffix(".zip").name, buf.getvalue()


@pytest.fixture()
def server():
    with NemwebServer() as s:
        for name in DAYS:
            s.publish(PP, name, (REPORTS / name).read_bytes())
        s.publish(DIS, *dispatchis_zip())
        yield s


def client(server, **kw) -> tuple[NemwebClient, list[float]]:
    sleeps: list[float] = []
    kw.setdefault("prefix", "PUBLIC_PRICES_")
    c = NemwebClient(base_url=server.url, timeout_s=0.5, attempts=4, backoff_s=0.2,
                     sleep=sleeps.append, **kw)
    return c, sleeps


def test_listing_in_nemweb_layout_and_every_report_once(server):
    c, sleeps = client(server)
    got = c.poll()
    assert [n for n, _ in got] == DAYS
    assert all(data == (REPORTS / n).read_bytes() for n, data in got)
    assert c.poll() == []  # nothing new: nothing fetched again
    assert sum(1 for r in server.requests if r.endswith(".zip")) == len(DAYS)
    d, _ = client(server, prefix="PUBLIC_DISPATCHIS_")
    assert [n for n, _ in d.poll()] == ["PUBLIC_DISPATCHIS_202512270005_0000000495867501.zip"]
    html = server.listing(PP, {n: b"" for n in DAYS})
    assert parse_listing(html, "PUBLIC_PRICES_") == DAYS
    assert parse_listing(html, "PUBLIC_DISPATCHIS_") == []


def test_a_new_report_is_picked_up_on_the_next_poll(server):
    c, _ = client(server, backfill=1)
    assert [n for n, _ in c.poll()] == DAYS[-1:]  # first poll: the newest only
    server.publish(PP, "PUBLIC_PRICES_201806040000_20180605040525.zip",
                   (REPORTS / DAYS[0]).read_bytes())
    assert [n for n, _ in c.poll()] == ["PUBLIC_PRICES_201806040000_20180605040525.zip"]


def test_failing_stalling_and_truncating_server_is_retried_with_backoff(server):
    f = server.faults
    f.fail[DAYS[0]] = 2
    f.stall[DAYS[1]] = 1
    f.stall_s = 2.0
    f.truncate[DAYS[2]] = 1
    c, sleeps = client(server)
    got = c.poll()
    assert [n for n, _ in got] == DAYS
    assert all(data == (REPORTS / n).read_bytes() for n, data in got)
    assert dict(c.errors) == {"http_503": 2, "timeout": 1, "truncated": 1}
    assert c.retries == 4 and c.failed == {}
    # Backoff: 0.2 s doubling per retry of a file, times a jitter in [0.5, 1.5).
    assert len(sleeps) == 4 and all(s > 0 for s in sleeps)
    assert 0.1 <= sleeps[0] < 0.3 and 0.2 <= sleeps[1] < 0.6


def test_a_cut_zip_with_an_honest_length_is_caught_by_its_crc(server):
    server.faults.short_zip[DAYS[0]] = 1
    c, _ = client(server)
    got = dict(c.poll())
    assert got[DAYS[0]] == (REPORTS / DAYS[0]).read_bytes()
    assert c.errors["bad_zip"] == 1


def test_a_file_that_keeps_failing_is_given_up_and_the_rest_kept(server):
    server.faults.fail[DAYS[1]] = 100
    c, sleeps = client(server)
    got = [n for n, _ in c.poll()]
    assert got == [DAYS[0], DAYS[2]]
    assert DAYS[1] in c.failed and "gave up after 4 attempts" in c.failed[DAYS[1]]
    assert c.errors["http_503"] == 4 and len(sleeps) == 3
    before = len(server.requests)
    assert c.poll() == []  # given up: not hammered again
    assert len(server.requests) == before + 1  # only the listing


def test_an_unreachable_listing_gives_nothing_and_no_error(server):
    server.faults.listing_fail = 4
    c, sleeps = client(server)
    assert c.poll() == [] and c.errors["http_503"] == 4 and len(sleeps) == 3
    assert len(c.poll()) == len(DAYS)  # the server is back


def test_nothing_listening_is_a_connection_error_not_a_crash():
    c = NemwebClient(base_url="http://127.0.0.1:9", timeout_s=0.5, attempts=2, backoff_s=0.01,
                     sleep=lambda s: None)
    assert c.poll() == [] and c.errors["connection"] == 2


def test_directory_source_hands_out_each_report_once(tmp_path):
    for name in DAYS[:2]:
        (tmp_path / name).write_bytes((REPORTS / name).read_bytes())
    (tmp_path / "notes.txt").write_text("not a report")
    src = DirectorySource(tmp_path)
    assert [n for n, _ in src.poll()] == DAYS[:2]
    assert src.poll() == []


def test_a_report_that_came_truncated_is_fetched_again_when_asked(server):
    """A zip that is intact but holds a CSV cut short (AEMO still writing it, say): the
    feed asks for it again; the next poll fetches the copy now there, up to ``attempts``
    times, then it is given up with the reason."""
    import io
    import zipfile

    name = "PUBLIC_DISPATCHIS_202512270010_0000000495867999.zip"
    text = (REPORTS / "PUBLIC_DISPATCHIS_202512270005_0000000495867501.CSV").read_bytes()

    def zipped(csv: bytes) -> bytes:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:  # a fixed time: the same bytes every time
            z.writestr(zipfile.ZipInfo(name.replace(".zip", ".CSV"), (2025, 12, 27, 0, 5, 0)),
                       csv)
        return buf.getvalue()

    c, _ = client(server, prefix="PUBLIC_DISPATCHIS_")
    server.publish(DIS, name, zipped(text[:5000]))
    first = dict(c.poll())
    assert name in first
    assert c.retry(name) is True
    server.publish(DIS, name, zipped(text))  # the complete copy
    again = dict(c.poll())
    assert again[name] == zipped(text) and c.errors["truncated_report"] == 1
    for _ in range(c.attempts - 1):
        assert c.retry(name) is True
    assert c.retry(name) is False and "truncated" in c.failed[name]
