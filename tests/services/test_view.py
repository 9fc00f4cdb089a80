"""The live view with real processes: a recording that holds every entity, and a view
that is never in the way (a viewer that is not there, a view killed mid-run)."""

from __future__ import annotations

import json
import re
import signal
import socket

import numpy as np

from gateway.keys import Keys
from gateway.session import free_tcp_port
from pricemaker.launch import STRICT_PUBLISH_EVERY
from tests.services.helpers import (
    simulate_csv,
    simulate_csv_controller,
    start,
    wait_for,
    write_config,
)
from viewer.blueprint import view_contents
from viewer.readback import read_recording

K = Keys()
# Entities that have a row only when something happens (a shield event, a failure, a
# rejection): the model tests cover them.
EVENTS = ("shield_fired", "controller_failed", "error/**", "beyond_panel")
# Learning entities exist only in the learned run.
LEARNING = ("actor_bid_power_mw", "/k", "policy_version", "metrics/", "policy_published/")
# Only model-based controllers (the exact MPC and the residual learner on it) have these.
MODEL = ("predicted_price_aud_per_mwh", "trust_score_aud", "/response/")


def _per_interval(label: str, learned: bool) -> list[str]:
    out = []
    for paths in view_contents(K, "battery", label).values():
        for p in paths:
            if p.endswith("/**") or "merit_order/" in p or "offer_curve/" in p \
                    or any(e in p for e in EVENTS + MODEL):
                continue
            if not learned and any(x in p for x in LEARNING):
                continue
            out.append(p)
    return out


def test_recording_holds_every_entity_once_per_interval(tmp_path) -> None:
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00")
    out = tmp_path / "run"
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "supervised_ac", "--out", str(out), "--no-figures", "--no-report",
                "--rerun", "save", str(tmp_path / "live.rrd"))
    assert run.wait(240) == 0, run.output()[-3000:]
    # The view wakes once a flush, and ten times a flush in the grace after the finish:
    # it never looks at its empty buffers in between (it did every 10 ms: hundreds of
    # wake-ups in a run this short).
    views = re.findall(r"^view: (\S+), .* in (\d+) flushes .*; CPU [\d.]+ s after ready, "
                       r"(\d+) wake-ups", run.output(), re.M)
    assert sorted(v[0] for v in views) == ["mpc", "supervised_ac"], run.output()[-3000:]
    for label, flushes, wakeups in views:
        assert int(wakeups) <= int(flushes) + 40, (label, flushes, wakeups)
    # The view changes nothing: the MPC loop still equals the in-process run.
    assert (out / "mpc" / "intervals.csv").read_text() == simulate_csv(cfg, tmp_path / "sim")
    for label in ("mpc", "supervised_ac"):
        summary = json.loads((out / label / "summary.json").read_text())
        n = summary["intervals"]
        rec = read_recording(tmp_path / f"live-{label}.rrd")
        assert rec.blueprints == 1 and {"interval", "nem_time"} <= rec.timelines
        learned = label == "supervised_ac"
        for entity in _per_interval(label, learned):
            if entity.endswith("/policy_published/version"):
                # The weights as published: every 10th version in `pricemaker run`'s
                # strict paper learner (its bidder acts on the trainer's actions), and the
                # last (n - 1 transitions learned).
                every = STRICT_PUBLISH_EVERY
                versions = set(rec.scalars[entity].tolist())
                assert set(range(every, n - 1, every)) | {n - 1} <= versions, entity
                assert versions <= set(range(0, n - 1, every)) | {n - 1}, entity
                continue
            if "/metrics/" in entity:
                # The training metrics are best effort (../shared/DESIGN.md: "lost is
                # fine"; QOS["metrics"] drops under congestion, which a loaded 2-core
                # machine does reach): each one drawn is for its own learned interval, and
                # on loopback nearly all arrive.
                got = rec.intervals[entity].tolist()
                assert len(set(got)) == len(got) and set(got) <= set(range(n - 1)), entity
                assert len(got) >= 0.9 * (n - 1), (entity, len(got), n)
                continue
            # The first interval's latency times the start-up: the view leaves it out.
            first = 1 if entity.endswith("state_to_bid_ms") else 0
            assert rec.rows.get(entity) == n - first, (entity, rec.rows.get(entity), n)
            np.testing.assert_array_equal(rec.intervals[entity], np.arange(first, n),
                                          err_msg=entity)
            assert len(rec.nem_time[entity]) == n - first, entity
        cum = f"{K.dispatch('battery')}/cumulative_revenue_aud/{label}"
        assert rec.scalars[cum][-1] == summary["revenue_aud"]
        for bars in ("offers", "demand"):
            assert 1 <= rec.rows[f"{K.merit_order}/{bars}"] <= n
        alive = {e: s for e, s in rec.states.items() if e.startswith("pm/alive/")}
        # Each service a state: alive first, gone once the run ends.
        for role in ("emulator", "bidder", "view"):
            assert alive[f"pm/alive/{role}"][0] == "alive", (role, alive)
        assert rec.scalars[f"pm/view/{label}/samples_missed"][-1] == 0
        assert rec.scalars[f"pm/view/{label}/samples_rejected"][-1] == 0
    rec = read_recording(tmp_path / "live-supervised_ac.rrd")
    assert rec.states["pm/alive/trainer"][0] == "alive"
    # The MPC baseline beside the learner, equal to the MPC run's own revenue.
    mpc = json.loads((out / "mpc" / "summary.json").read_text())
    assert rec.scalars[f"{K.dispatch('battery')}/cumulative_revenue_aud/mpc"][-1] == \
        mpc["revenue_aud"]
    versions = rec.scalars[f"{K.bid('battery')}/policy_version"]
    assert np.all(np.diff(versions) >= 0) and versions[-1] > versions[0]


def _closed_port() -> int:
    port = free_tcp_port()
    with socket.socket() as s:  # nothing listens there
        assert s.connect_ex(("127.0.0.1", port)) != 0
    return port


def test_a_missing_viewer_never_stops_a_run(tmp_path) -> None:
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00")
    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report",
                "--rerun", "connect", url)
    assert run.wait(120) == 0, run.output()[-3000:]
    assert (tmp_path / "run" / "mpc" / "intervals.csv").read_text() == \
        simulate_csv(cfg, tmp_path / "sim")
    assert "Rerun could not send everything" in run.output()


def test_a_killed_view_never_stops_a_run(tmp_path) -> None:
    # Real time at 1/30000 of a 30-minute interval: ~60 ms a gate, ~6 s for the run.
    cfg = write_config(tmp_path, end="2018-06-04T00:00:00",
                       clock={"mode": "realtime", "speed": 30000.0})
    view_ep, emu_ep = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(2))
    ready = tmp_path / "ready"
    view = start("view", tmp_path, "view", "--config", str(cfg), "--listen", view_ep,
                 "--rerun", "save", str(tmp_path / "v.rrd"), "--ready-file", str(ready))
    wait_for(ready.exists, 60, "the view")
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "emu"), "--listen", emu_ep, "--connect", view_ep, "--no-figures")
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--connect", emu_ep,
                   "--connect", view_ep, "--exit-on-finish")
    try:
        wait_for(lambda: "the market is running" in view.output(), 60, "the view to see the market")
        view.kill9()
        assert emu.wait(120) == 0, emu.output()[-3000:]
        assert bidder.wait(30) == 0, bidder.output()[-3000:]
    finally:
        for p in (view, emu, bidder):
            p.stop()
    summary = json.loads((tmp_path / "emu" / "summary.json").read_text())
    assert summary["complete"] and summary["intervals"] == 97
    assert summary["service"]["bids_received"] >= 90  # the bidder kept bidding throughout


def test_a_stalled_view_changes_no_learned_run(tmp_path) -> None:
    """A view that stops reading (SIGSTOP: hung, or swapped out) holds no publisher of the
    loop: the strict learner's run stays the in-process one bit for bit. It did not while
    the view subscribed to the weights, which travel with congestion control "block":
    once the stalled view's socket buffers were full (28 KB a version, every version
    here), the trainer's put waited on it and the bidder missed gates."""
    # 1,633 intervals: 46 MB of weights, more than a stalled reader's socket buffers hold
    # on this machine (TCP's receive buffer may grow to 32 MB, its send buffer to 4 MB).
    # A lease longer than the run: when Zenoh expires a stalled peer's session mid-run, the
    # others can stall for seconds (the note in docs/view.md); that is not this test's.
    cfg = write_config(tmp_path, end="2018-07-06T00:00:00", zenoh={"lease_ms": 120_000})
    view_ep, emu_ep, trainer_ep = (f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(3))
    common = ["--config", str(cfg), "--controller", "supervised_ac"]
    ready = tmp_path / "ready"
    view = start("view", tmp_path, "view", *common, "--listen", view_ep, "--rerun", "save",
                 str(tmp_path / "v.rrd"), "--ready-file", str(ready))
    wait_for(ready.exists, 60, "the view")
    trainer = start("trainer", tmp_path, "trainer", *common, "--listen", trainer_ep,
                    "--connect", view_ep, "--publish-every", "1")
    emu = start("emulator", tmp_path, "emulator", *common, "--out", str(tmp_path / "emu"),
                "--listen", emu_ep, "--connect", view_ep, "--no-figures")
    bidder = start("bidder", tmp_path, "bidder", *common, "--connect", emu_ep, "--connect",
                   trainer_ep, "--connect", view_ep, "--exit-on-finish")
    try:
        wait_for(lambda: "the market is running" in view.output(), 60, "the view to see the market")
        view.popen.send_signal(signal.SIGSTOP)
        assert emu.wait(300) == 0, emu.output()[-3000:]
        assert bidder.wait(60) == 0, bidder.output()[-3000:]
    finally:
        view.popen.send_signal(signal.SIGCONT)
        for p in (view, trainer, emu, bidder):
            p.stop()
    summary = json.loads((tmp_path / "emu" / "summary.json").read_text())
    assert summary["service"]["intervals_without_bid"] == 0, summary["service"]
    assert (tmp_path / "emu" / "intervals.csv").read_text() == \
        simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")
