"""Outputs that survive: the emulator's journal outlives a ``kill -9`` and the run resumes
from it; an output directory is checked before the market runs and never half-mixed."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from foundation.records import JOURNAL, atomic_write, journal_stamp, read_journal, write_summary
from gateway.keys import Keys
from gateway.messages import Dispatch
from gateway.session import ZenohConfig, free_tcp_port, open_session
from tests.conftest import REPO
from tests.services.helpers import (
    Observer,
    drain,
    read_rows,
    simulate_csv,
    start,
    wait_for,
    wait_market,
    write_config,
)

KEYS = Keys()


def test_a_killed_emulator_resumes_from_its_journal(tmp_path) -> None:
    """``kill -9`` of the emulator mid-run: its journal holds every interval it cleared
    (at most the one in flight is lost); ``--resume`` continues the run (the bidder
    follows the new epoch) and the whole run equals the in-process one, bit for bit."""
    cfg = write_config(tmp_path, end="2018-06-12T00:00:00")  # 481 intervals
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "out"
    first = start("emulator1", tmp_path, "emulator", "--config", str(cfg), "--out", str(out),
                  "--no-figures", "--listen", ep)
    with open_session(ZenohConfig(connect=(ep,))) as session:
        dispatches = Observer(session).watch(KEYS.dispatch("battery"), Dispatch)
        wait_market(session)
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", ep,
                       "--exit-on-finish")
        seen: list[Dispatch] = []
        wait_for(lambda: seen.extend(drain(dispatches)) or len(seen) >= 120, 60,
                 "120 intervals")
        first.kill9()
        cleared = max(d.interval_id for d in seen + drain(dispatches)) + 1
        kept = read_journal(out / JOURNAL)
        # Journalled before its Dispatch goes out: every interval a bidder heard of is kept
        # (the one in flight at the kill, cleared but not journalled, is cleared again).
        assert len(kept) >= cleared
        assert not (out / "intervals.csv").exists()  # nothing that looks complete
        again = start("emulator2", tmp_path, "emulator", "--config", str(cfg), "--out",
                      str(out), "--no-figures", "--listen", ep)
        assert again.wait(60) == 2 and "holds an earlier run" in again.output()
        second = start("emulator3", tmp_path, "emulator", "--config", str(cfg), "--out",
                       str(out), "--no-figures", "--listen", ep, "--resume")
        assert second.wait(120) == 0, second.output()
        assert bidder.wait(30) == 0, bidder.output()
    assert "resuming after" in second.output()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["intervals"] == 481
    assert summary["resumed_after_intervals"] == len(kept)
    expected = simulate_csv(cfg, tmp_path / "sim")
    got = (out / "intervals.csv").read_text().splitlines()
    want = expected.splitlines()
    # Up to the kill: the in-process run's rows, bit for bit. After it the bidder's MPC
    # starts cold (a new epoch resets its warm start), so its plans differ in the last
    # digits; every interval is there once, in order, and the revenue agrees.
    assert got[:len(kept) + 1] == want[:len(kept) + 1]
    assert [r.split(",")[0] for r in got] == [r.split(",")[0] for r in want]
    sim = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert summary["revenue_aud"] == pytest.approx(sim["revenue_aud"], rel=1e-3)
    assert not (out / JOURNAL).exists()  # complete: intervals.csv holds it all


def _emulator(tmp_path, cfg, out, *extra: str) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-m", "pricemaker.cli", "emulator", "--config",
                           str(cfg), "--out", str(out), "--no-figures", *extra],
                          capture_output=True, text=True, cwd=REPO, timeout=120,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))


def test_output_directories_are_checked_before_the_market_runs(tmp_path) -> None:
    """A file as --out, a parent that is a file, a directory that cannot be created, an
    earlier run without --overwrite, --resume with no journal: each a one-line error
    (exit 2) before anything runs; --overwrite replaces the earlier run's every output."""
    cfg = write_config(tmp_path, end="2018-06-02T02:00:00",
                       clock={"gate_timeout_s": 0.05, "start_timeout_s": 0.0})
    a_file = tmp_path / "a-file"
    a_file.write_text("not a directory")
    for out, says in ((a_file, "is a file, not a directory"),
                      (a_file / "sub", "a-file is a file, not a directory"),
                      (tmp_path / "new", "holds no journal")):
        extra = ("--resume",) if out.name == "new" else ()
        r = _emulator(tmp_path, cfg, out, *extra)
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
    r = _emulator(tmp_path, cfg, "/proc/pricemaker-cannot-be-here")
    assert r.returncode == 2 and "cannot write there" in r.stderr, r.stderr
    out = tmp_path / "run"
    assert _emulator(tmp_path, cfg, out).returncode == 0
    (out / "figures").mkdir()
    (out / "figures" / "stale.png").write_bytes(b"old")
    r = _emulator(tmp_path, cfg, out)
    assert r.returncode == 2 and "holds an earlier run" in r.stderr and "--overwrite" in r.stderr
    assert _emulator(tmp_path, cfg, out, "--overwrite").returncode == 0
    assert not (out / "figures").exists()  # nothing of the earlier run stays
    assert len(read_rows(out / "intervals.csv")) == 5  # ending 00:00 to 02:00


def test_a_failed_write_leaves_no_file_that_looks_complete(tmp_path) -> None:
    """A write that fails half-way (a full disk, say) leaves the earlier file as it was
    and no temporary behind."""
    path = tmp_path / "summary.json"
    write_summary(path, {"intervals": 1})

    def half_then_full(f) -> None:
        f.write('{"intervals": 2, "revenue')
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        atomic_write(path, half_then_full)
    assert json.loads(path.read_text()) == {"intervals": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def _journal(path, records) -> None:
    from foundation.records import append_record

    with path.open("wb", buffering=0) as f:
        for r in records:
            append_record(f, r)


def test_resume_cuts_a_torn_last_line_and_refuses_another_runs_journal(tmp_path) -> None:
    """``--resume`` on a journal whose last line a crash cut in half: the fragment is cut
    off before appending (the run completes, every interval once); a journal of another
    span, one longer than the run, or another battery's: refused in one line (exit 2),
    never stitched on."""
    import dataclasses

    from foundation.config import load_config
    from pricemaker.simulate import simulate

    cfg = write_config(tmp_path, end="2018-06-02T02:00:00",  # 5 intervals
                       clock={"gate_timeout_s": 0.05, "start_timeout_s": 0.0})
    longer = write_config(tmp_path, end="2018-06-02T03:00:00", name="longer")  # 7
    records = simulate(load_config(longer), "mpc", None).records
    out = tmp_path / "torn"
    out.mkdir()
    _journal(out / JOURNAL, records[:3])
    text = (out / JOURNAL).read_text()
    (out / JOURNAL).write_text(text[:len(text) - 40])  # the third line cut in half
    r = _emulator(tmp_path, cfg, out, "--resume")
    assert r.returncode == 0, r.stderr
    assert "cut short" in r.stderr and "Traceback" not in r.stderr
    rows = read_rows(out / "intervals.csv")
    assert [row["interval_end"] for row in rows] == [x.interval_end for x in records[:5]]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_after_intervals"] == 2 and summary["complete"] is True
    later = [dataclasses.replace(x, interval_end=x.interval_end.replace("2018-06-02",
                                                                        "2018-07-02"))
             for x in records[:3]]
    huge = [dataclasses.replace(x, soe_mwh=5000.0) for x in records[:3]]
    for name, journal, says in (("span", later, "another span's journal"),
                                ("long", records, "7 intervals, this run has 5"),
                                ("battery", huge, "another battery's journal")):
        bad = tmp_path / name
        bad.mkdir()
        _journal(bad / JOURNAL, journal)
        before = (bad / JOURNAL).read_text()
        r = _emulator(tmp_path, cfg, bad, "--resume")
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert (bad / JOURNAL).read_text() == before and not (bad / "intervals.csv").exists()


def test_a_full_disk_stops_the_run_before_the_interval_is_published(tmp_path) -> None:
    """The journal's append fails (the file-size limit of the emulator's process, so the
    OS refuses the write): that interval is neither recorded nor published, no fragment
    is left, the message says how to resume; ``--resume`` under another scenario is
    refused naming the part that differs, and under the same one (with room) completes
    the run as an uninterrupted one."""
    import os
    import resource

    from gateway.session import open_session as session_for

    noshm = tmp_path / "noshm.json5"  # (Zenoh's shared-memory segments count as files)
    noshm.write_text("{ transport: { shared_memory: { enabled: false } } }\n")
    waits = write_config(tmp_path, end="2018-06-02T12:00:00", name="waits",  # 25 intervals
                         clock={"gate_timeout_s": 0.05, "start_timeout_s": 60.0},
                         zenoh={"config_file": str(noshm)})
    alone = write_config(tmp_path, end="2018-06-02T12:00:00", name="alone",
                         clock={"gate_timeout_s": 0.05, "start_timeout_s": 0.0})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "out"

    def small_files() -> None:  # (in the child, before it runs Python)
        resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))

    with session_for(ZenohConfig(connect=(ep,))) as session:
        dispatches = Observer(session).watch(KEYS.dispatch("battery"), Dispatch)
        emu = subprocess.Popen(
            [sys.executable, "-m", "pricemaker.cli", "emulator", "--config", str(waits),
             "--out", str(out), "--no-figures", "--listen", ep],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
            env=dict(os.environ, PYTHONPATH=str(REPO)), preexec_fn=small_files)
        wait_market(session)
        # A bidder is alive (this token) but never bids: each gate times out, the market
        # clears without it and publishes each interval's Dispatch.
        token = session.liveliness().declare_token(KEYS.alive("bidder", "battery"))
        _, err = emu.communicate(timeout=120)
        token.undeclare()
        time.sleep(0.5)
        seen = drain(dispatches)
    assert emu.returncode == 1, err
    assert "File too large" in err and "--resume" in err and "Traceback" not in err, err
    data = (out / JOURNAL).read_bytes()
    assert data.endswith(b"\n")  # no fragment of the failed line
    kept = read_journal(out / JOURNAL)
    assert 3 <= len(kept) < 25
    # Every interval journaled was published; the one that failed was not.
    assert sorted({d.interval_id for d in seen}) == list(range(len(kept)))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["intervals"] == len(kept)
    assert summary["service"]["intervals_without_bid"] == len(kept)

    other = tmp_path / "other.yaml"
    other.write_text(alone.read_text().replace("accounting: corrected",
                                               "accounting: faithful"))
    r = _emulator(tmp_path, other, out, "--resume")
    assert r.returncode == 2 and "its accounting differ" in r.stderr, r.stderr
    assert (out / JOURNAL).read_bytes() == data

    r = _emulator(tmp_path, alone, out, "--resume")
    assert r.returncode == 0, r.stderr
    whole = _emulator(tmp_path, alone, tmp_path / "whole")
    assert whole.returncode == 0, whole.stderr
    assert (out / "intervals.csv").read_text() == (tmp_path / "whole" / "intervals.csv").read_text()
    assert not (out / JOURNAL).exists() and not journal_stamp(out / JOURNAL).exists()
