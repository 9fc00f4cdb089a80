"""The learned bidder across processes: emulator, bidder and trainer on loopback."""

from __future__ import annotations

import collections
import csv
import io
import json
import queue
import re
import threading
import time
from datetime import datetime

import msgspec
import pytest
import torch
from safetensors.torch import save as st_save

from foundation.config import load_config
from gateway.keys import Keys
from gateway.messages import (
    MarketState,
    PolicyAction,
    PolicyWeights,
    Transition,
    decode,
    encode,
)
from gateway.session import QOS, ZenohConfig, free_tcp_port, open_session
from tests.conftest import REPO
from tests.services.helpers import (
    simulate_csv_controller,
    start,
    wait_for,
    write_config,
)

KEYS = Keys()


def _config(tmp_path, end: str, **sac):
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = write_config(tmp_path, end=end)
    raw = msgspec.yaml.decode(path.read_bytes())
    raw["supervised_ac"] = {"k_hold_intervals": 50, **sac}
    # The residual learner warm and trusted within the short run (its defaults wait days).
    raw["residual"] = {"warmup": 32, "batch_size": 16, "trust_window": 16, "trust_min": 16,
                       "trust_z": 0.0}
    path.write_bytes(msgspec.yaml.encode(raw))
    load_config(path)
    return path


def _ep() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.mark.parametrize("controller", ["supervised_ac", "supervised_ac_pm", "residual_ac"])
def test_strict_mode_equals_the_in_process_learner(tmp_path, controller) -> None:
    """Three processes, strict mode: every bid is made on weights that include every
    earlier transition, so the run equals `simulate --controller supervised_ac` bit for
    bit (learning, blending from interval 50, exploration and all); the same with the
    price-maker supervisor, whose price response the bidder learns as it goes."""
    cfg = _config(tmp_path, "2018-06-06T00:00:00")  # 193 intervals
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", controller,
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(300) == 0, run.output()
    got = (tmp_path / "run" / controller / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", controller)
    rows = got.splitlines()
    assert rows[0].endswith("actor_bid_power_mw,k,policy_version")
    assert rows[-1].split(",")[-1] == "192"  # the last bid acted on 192 learned transitions
    summary = json.loads((tmp_path / "run" / controller / "summary.json").read_text())
    assert summary["violations_after_shield"] == 0 and summary["controller"] == controller
    # The paper learner's trainer sends the actor's mean for the bidder's next state,
    # which the bidder acts on when it comes before the weights (the same numbers): the
    # equality above holds over both paths. The residual learner sends none.
    acts = int(re.search(r"(\d+) acts on the trainer's action", run.output()).group(1))
    assert (acts == 0) if controller == "residual_ac" else (acts > 0), run.output()
    if controller != "residual_ac":
        # Every act, the first too (no transition precedes it: the bidder asked for it):
        # the bidder never runs the actor, and never loads torch.
        assert "193 acts on the trainer's action (1 asked for)" in run.output(), run.output()
        assert "torch never loaded" in run.output(), run.output()
    if controller == "residual_ac":  # the trust rule did hand over the battery, and back
        k = [float(r.split(",")[-2]) for r in rows[1:]]
        assert 0 < sum(k) < len(k)
        assert summary["learns"] == "policy" and summary["supervisor"] == "mpc_dp_learned"


def test_residual_learner_async_over_zenoh(tmp_path) -> None:
    """Async: the bidder acts on the newest weights it has; every transition is learned
    once and the run completes with no violation after the shield."""
    cfg = _config(tmp_path, "2018-06-06T00:00:00")
    emu_ep, trainer_ep = _ep(), _ep()
    common = ["--config", str(cfg), "--controller", "residual_ac"]
    trainer = start("trainer", tmp_path, "trainer", *common, "--listen", trainer_ep,
                    "--connect", emu_ep)
    emu = start("emulator", tmp_path, "emulator", *common, "--out", str(tmp_path / "out"),
                "--no-figures", "--listen", emu_ep)
    bidder = start("bidder", tmp_path, "bidder", *common, "--connect", emu_ep, "--connect",
                   trainer_ep, "--learning", "async", "--exit-on-finish")
    try:
        assert emu.wait(300) == 0, emu.output()[-3000:]
        assert bidder.wait(120) == 0, bidder.output()[-3000:]
        wait_for(lambda: "192 transitions sent (192 acknowledged" in bidder.output(), 30,
                 "every transition acknowledged")
    finally:
        for p in (trainer, emu, bidder):
            p.stop()
    assert re.search(r"trainer: 192 transitions learned, 0 duplicates", trainer.output())
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["complete"] and summary["violations_after_shield"] == 0
    assert summary["service"]["intervals_without_bid"] == 0


@pytest.mark.parametrize("controller", ["mpc_pm_known", "mpc_pm_learned", "mpc_dp_known",
                                        "mpc_dp_learned", "mpc_dp_bands"])
def test_price_maker_mpc_over_zenoh_equals_the_in_process_run(tmp_path, controller) -> None:
    cfg = _config(tmp_path, "2018-06-04T00:00:00")  # 97 intervals
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", controller,
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(300) == 0, run.output()
    got = (tmp_path / "run" / controller / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", controller)


def test_history_market_with_a_learned_forecast_equals_the_in_process_run(tmp_path) -> None:
    """Real prices and a forecast known at bid time, across processes: the emulator's
    learned forecaster (past its two weeks of warm-up, so its trees forecast) and the
    residual learner on it give the in-process run's intervals.csv bit for bit."""
    raw = msgspec.yaml.decode((REPO / "configs" / "history.yaml").read_bytes())
    raw["data"]["end"] = datetime(2018, 6, 17, 12)  # 745 intervals (ends inclusive)
    raw["residual"] = {"warmup": 32, "batch_size": 16, "trust_window": 16, "trust_min": 16,
                       "trust_z": 0.0}
    cfg = tmp_path / "history.yaml"
    cfg.write_bytes(msgspec.yaml.encode(raw))
    load_config(cfg)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "residual_ac",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(600) == 0, run.output()
    got = (tmp_path / "run" / "residual_ac" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "residual_ac")
    rows = list(csv.DictReader(io.StringIO(got)))
    assert len(rows) == 745
    # The forecast is known at bid time (not the no-battery price), by the trees at the end.
    assert any(r["forecast_price_aud_per_mwh"] != r["no_battery_price_aud_per_mwh"] for r in rows)
    from market_emulator.scenario import build_scenario

    assert build_scenario(load_config(cfg)).forecast_source[-100:] == ("learned",) * 100
    summary = json.loads((tmp_path / "run" / "residual_ac" / "summary.json").read_text())
    assert summary["violations_after_shield"] == 0


def test_bad_weights_are_rejected_by_a_running_bidder(tmp_path) -> None:
    """A publisher on the weights key answers each state with NaN, wrong-shape,
    bad-checksum, unreadable and stale payloads (versions far ahead, except the stale
    one), and on the action key with another agent's, a non-finite, a stale one and one
    for another observation; and each of the bidder's transitions with an action for
    exactly the state the bidder awaits but a mean of 3e38, and with transitions of the
    next interval ahead of the bidder's own (a reward of 1e39, finite on the wire; no
    participant): the bidder refuses every action, the trainer every transition (the
    real one is learned, not dropped as their duplicate), and the run still equals the
    in-process one."""
    cfg = _config(tmp_path, "2018-06-04T00:00:00")  # 97 intervals
    emu_ep, trainer_ep, own = _ep(), _ep(), _ep()
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", emu_ep,
                "--controller", "supervised_ac")
    trainer = start("trainer", tmp_path, "trainer", "--config", str(cfg), "--listen", trainer_ep,
                    "--connect", emu_ep)
    from trainer.supervised_ac import SupervisedAC
    from trainer.weights import policy_tensors

    sac = load_config(cfg).supervised_ac
    good = policy_tensors(*(lambda a: (a.norm, a.actor_net))(SupervisedAC(sac, seed=5)))
    # Weights a trainer really made (a valid checksum), to replay with another version: it
    # was accepted, and every later real update refused as stale (the checksum did not
    # cover the version).
    from trainer.weights import encode_weights

    genuine = [encode_weights(SupervisedAC(sac, seed=5), "battery", "x")]
    with open_session(ZenohConfig(listen=(own,), connect=(emu_ep, trainer_ep))) as session:
        states: queue.Queue = queue.Queue()
        arrived: dict[int, float] = {}  # (each state's arrival, by the callback's clock)
        session.declare_subscriber(KEYS.state, lambda s: states.put(
            (time.monotonic(), s.payload.to_bytes())))
        heard: queue.Queue = queue.Queue()  # the bidder's own transitions
        session.declare_subscriber(KEYS.transition("battery"),
                                   lambda s: heard.put(s.payload.to_bytes()))
        forge = session.declare_publisher(KEYS.transition("battery"),
                                          **QOS["transition"].publisher_kwargs())
        # Blocking, like the trainer's: the default (drop) loses large samples under load.
        pub = session.declare_publisher(KEYS.policy("battery"), **QOS["weights"].publisher_kwargs())
        act_pub = session.declare_publisher(KEYS.action("battery"),
                                            **QOS["action"].publisher_kwargs())
        done = threading.Event()
        sent = collections.Counter()

        def payload(tensors, version, sha=None) -> bytes:
            from trainer.weights import weights_digest

            blob = tensors if isinstance(tensors, bytes) else st_save(tensors)
            return encode(PolicyWeights(agent_id="battery", version=version, epoch="x",
                                        safetensors=blob,
                                        sha256=sha or weights_digest("battery", version, "x",
                                                                     1, blob)))

        # Every payload made before the run: the attacker only puts them, a millisecond a
        # state, so it keeps pace with the run (made per state, it fell behind the run's end
        # and its last payloads came after the bidder had gone: a flaky count).
        nan = {k: v.clone() for k, v in good.items()}
        nan["actor.0.weight"][0, 0] = float("nan")
        wrong = dict(good, **{"actor.0.weight": torch.zeros(2, 2)})
        weights = (("non_finite", payload(nan, 10**6)), ("shape", payload(wrong, 10**6)),
                   ("checksum", payload(good, 10**6, sha="0" * 64)),
                   ("unreadable", payload(b"\x80\x04pickle?", 10**6)),
                   ("stale", payload(good, 1)))
        replayed = encode(msgspec.structs.replace(genuine[-1], version=10**6))
        attacked: list[int] = []
        finished: dict[int, float] = {}

        def ahead() -> None:
            # Each transition the bidder sends (t): the state t + 1 it now awaits is in it.
            while True:
                try:
                    msg = decode(heard.get_nowait(), Transition)
                except queue.Empty:
                    return
                if msg.interval_id in forged or not 5 <= msg.interval_id <= 50:
                    continue  # (a resent one)
                forged.add(msg.interval_id)
                act_pub.put(encode(PolicyAction(
                    agent_id="battery", epoch=msg.epoch, interval_id=msg.interval_id + 1,
                    version=10**6, observation=msg.next_observation,
                    actor_mean=(3e38, 0.0))))
                sent["action_out_of_bounds"] += 1
                nxt = msgspec.structs.replace(msg, interval_id=msg.interval_id + 1)
                forge.put(encode(msgspec.structs.replace(nxt, reward=1e39)))
                sent["transition_out_of_bounds"] += 1
                forge.put(encode(msgspec.structs.replace(nxt, participant="")))
                sent["transition_participant"] += 1

        forged: set[int] = set()

        def attack() -> None:
            while not done.is_set():
                ahead()
                try:
                    at, raw = states.get(timeout=0.01)
                except queue.Empty:
                    continue
                st = decode(raw, MarketState)
                arrived.setdefault(st.interval_id, at)
                if not 5 <= st.interval_id <= 50:
                    continue  # after the real weights arrive; well before the run ends
                for kind, p in weights:
                    pub.put(p)
                    sent[kind] += 1
                def action(**fields) -> bytes:
                    return encode(PolicyAction(**{
                        "agent_id": "battery", "epoch": st.epoch, "interval_id": st.interval_id,
                        "version": 10**6, "observation": (1.0, 2.0, 3.0, 4.0, 5.0),
                        "actor_mean": (5.0, -5.0), **fields}))

                for kind, p in (("other_agent", action(agent_id="intruder")),
                                ("observation", action()),
                                ("stale", action(version=0, observation=())),
                                ("non_finite", action().replace(b"-5.0", b"1e999"))):
                    act_pub.put(p)
                    sent[f"action_{kind}"] += 1
                pub.put(replayed)
                sent["replayed"] += 1
                attacked.append(st.interval_id)
                finished[st.interval_id] = time.monotonic()

        worker = threading.Thread(target=attack, daemon=True)
        worker.start()
        bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--controller",
                       "supervised_ac", "--connect", emu_ep, "--connect", trainer_ep,
                       "--connect", own, "--exit-on-finish")
        assert emu.wait(300) == 0, emu.output()
        assert bidder.wait(60) == 0, bidder.output()
        done.set()
        worker.join(5)
    trainer.stop()
    learned = trainer.output().split("trainer:")[-1]
    assert sorted(forged) == list(range(5, 51)), forged
    t_rejected = eval(re.search(r"rejected (\{.*?\})", learned).group(1))  # noqa: S307
    assert t_rejected == {"out_of_bounds": 46, "participant_mismatch": 46}, t_rejected
    assert re.search(r"(\d+) transitions learned", learned).group(1) == "96", learned
    # What was sent first: one attack for each of the 46 states, the last done before
    # the run's state 60 arrived (it kept pace: every payload reached the bidder while it
    # still ran, which the counts below then hold it to).
    assert attacked == list(range(5, 51)), attacked
    assert finished[50] < arrived[60], ("the attacker fell behind the run",
                                        finished[50] - arrived[60])
    out = bidder.output()
    rejected = re.search(r"rejected (\{.*?\})", out.split("transitions sent")[-1]).group(1)
    counts = eval(rejected)  # noqa: S307 - the bidder printed a dict of str -> int
    for kind in ("non_finite", "shape", "unreadable", "stale"):
        assert counts.get(kind, 0) == sent[kind] == 46, (kind, counts, sent)
    # A replayed genuine payload fails the checksum, which covers the version.
    assert sent["replayed"] == 46
    assert counts.get("checksum", 0) == sent["checksum"] + sent["replayed"], (counts, sent)
    # Actions: another agent's refused as such, a non-finite one unreadable; the stale one
    # and the one for another observation refused for that, or as not awaited when they
    # came outside the bidder's wait (a genuine action that came after the weights is
    # counted there too).
    refused = eval(re.search(r"acts on the trainer's action \(\d+ asked for\), refused "  # noqa: S307
                             r"(\{.*?\})", out).group(1))
    bad = eval(re.search(r"bad input (\{.*?\})", out).group(1))  # noqa: S307
    assert refused.get("other_agent", 0) == sent["action_other_agent"] == 46, (refused, sent)
    assert bad.get("action_undecodable", 0) == sent["action_non_finite"] == 46, (bad, sent)
    assert refused.get("stale", 0) + refused.get("observation", 0) + \
        refused.get("not_awaited", 0) >= sent["action_stale"] + sent["action_observation"] == 92
    # The 3e38 action is for exactly the act awaited: refused for its bounds when it
    # comes before the act, as not awaited when after (mostly, the trainer's own action
    # is quicker: tests/bidder/test_service.py holds the refusal itself); never acted on
    # (the run below is the in-process one).
    assert sent["action_out_of_bounds"] == 46
    assert refused.get("out_of_bounds", 0) + refused.get("not_awaited", 0) >= 46, refused
    assert (tmp_path / "out" / "intervals.csv").read_text() == \
        simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")


def test_trainer_killed_and_restarted_in_async_mode(tmp_path) -> None:
    """kill -9 the trainer mid-run (async): the bidder keeps bidding on its last good
    weights and the emulator never waits; the restarted trainer resumes from its
    checkpoint, and every transition is learned exactly once (the bidder resends what was
    not acknowledged, the trainer drops what it already has)."""
    cfg = _config(tmp_path, "2018-06-22T00:00:00")  # 961 intervals
    emu_ep, trainer_ep = _ep(), _ep()
    ckpt = tmp_path / "trainer.ckpt"
    emu = start("emulator", tmp_path, "emulator", "--config", str(cfg), "--out",
                str(tmp_path / "out"), "--no-figures", "--listen", emu_ep,
                "--controller", "supervised_ac")
    trainer_args = ("trainer", "--config", str(cfg), "--listen", trainer_ep, "--connect", emu_ep,
                    "--checkpoint", str(ckpt), "--checkpoint-every", "50", "--publish-every", "10")
    first = start("trainer1", tmp_path, *trainer_args)
    bidder = start("bidder", tmp_path, "bidder", "--config", str(cfg), "--controller",
                   "supervised_ac", "--learning", "async", "--connect", emu_ep, "--connect",
                   trainer_ep, "--exit-on-finish", "--resend-s", "0.5")
    wait_for(ckpt.exists, 60, "the first checkpoint")
    first.kill9()
    second = start("trainer2", tmp_path, *trainer_args)
    assert emu.wait(300) == 0, emu.output()
    assert bidder.wait(120) == 0, bidder.output()
    second.stop()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["service"]["intervals_without_bid"] == 0
    assert summary["violations_after_shield"] == 0
    sent = int(re.search(r"(\d+) transitions sent \((\d+) acknowledged", bidder.output()).group(1))
    acked = int(re.search(r"(\d+) transitions sent \((\d+) acknowledged", bidder.output()).group(2))
    assert sent == acked == 960  # every interval but the last has a transition
    assert "resumed at" in second.output() and "resumed at None" not in second.output()
    from trainer.checkpoint import load_checkpoint
    from trainer.supervised_ac import SupervisedAC

    learner = SupervisedAC(load_config(cfg).supervised_ac, seed=0)
    learned = load_checkpoint(ckpt, learner)
    assert learner.version == len(learned) == 960


@pytest.mark.parametrize("policy", ["shared", "per_agent"])
def test_two_bidders_on_two_markets_stream_to_one_trainer(tmp_path, policy) -> None:
    """Two emulators (markets m1 and m2, batteries b1 and b2), two bidders (async) and one
    trainer: it learns every transition of both, and a shared policy carries what one
    battery learned into the other's bids."""

    trainer_ep = _ep()
    configs, emus, bidders = [], [], []
    for i in (1, 2):
        path = _config(tmp_path / f"m{i}", "2018-06-04T00:00:00")  # 97 intervals each
        raw = msgspec.yaml.decode(path.read_bytes())
        raw["services"]["market_id"], raw["services"]["agent_id"] = f"m{i}", f"b{i}"
        path.write_bytes(msgspec.yaml.encode(raw))
        configs.append(path)
    trainer = start("trainer", tmp_path, "trainer", "--config", str(configs[0]), "--listen",
                    trainer_ep, "--agents", "b1,b2", "--policy", policy, "--checkpoint",
                    str(tmp_path / "t.ckpt"))
    for i, path in enumerate(configs, 1):
        ep = _ep()
        emus.append(start(f"emulator{i}", tmp_path, "emulator", "--config", str(path), "--out",
                          str(tmp_path / f"out{i}"), "--no-figures", "--listen", ep,
                          "--controller", "supervised_ac"))
        bidders.append(start(f"bidder{i}", tmp_path, "bidder", "--config", str(path),
                             "--controller", "supervised_ac", "--learning", "async",
                             "--connect", ep, "--connect", trainer_ep, "--exit-on-finish",
                             "--resend-s", "0.5"))
    for e in emus:
        assert e.wait(300) == 0, e.output()
    for b in bidders:
        assert b.wait(120) == 0, b.output()
    # The trainer serves until it is stopped (it listens on a port picked free before it
    # started: one taken meanwhile would end it here, and its log says so).
    assert trainer.popen.poll() is None, trainer.output()[-3000:]
    trainer.stop()
    sent = [int(re.search(r"(\d+) transitions sent \((\d+) acknowledged", b.output()).group(2))
            for b in bidders]
    # Every log's tail on failure: a run that lost the trainer says why only there.
    assert sent == [96, 96], "\n".join([f"trainer:\n{trainer.output()[-3000:]}"] + [
        f"bidder {i}:\n{b.output()[-2000:]}" for i, b in enumerate(bidders, 1)])
    assert "192 transitions learned" in trainer.output()
    for i, b in enumerate(bidders, 1):
        summary = json.loads((tmp_path / f"out{i}" / "summary.json").read_text())
        assert summary["violations_after_shield"] == 0
        assert summary["service"]["intervals_without_bid"] == 0
        assert int(re.search(r"(\d+) weights loaded", b.output()).group(1)) > 1
    from trainer.checkpoint import load_checkpoint
    from trainer.supervised_ac import SupervisedAC

    def restored(name: str) -> tuple[int, set]:
        learner = SupervisedAC(load_config(configs[0]).supervised_ac)
        learned = load_checkpoint(tmp_path / name, learner)
        return learner.version, learned

    if policy == "shared":  # one learner took in both batteries' transitions
        version, learned = restored("t.ckpt")
        assert version == len(learned) == 192
        assert {e.split("/")[0] for e, _ in learned} == {"b1", "b2"}
    else:
        for name in ("t-b1.ckpt", "t-b2.ckpt"):
            version, learned = restored(name)
            assert version == len(learned) == 96


def test_the_adaptive_risk_rule_runs_as_services_as_in_one_process(tmp_path) -> None:
    """The adaptive rule compares the learner's revenue with its supervisor's bid cleared in
    shadow: the market's shadow clearing in both loops, so three processes in strict mode
    equal the in-process run bit for bit (refused by the bidder service before)."""
    cfg = _config(tmp_path, "2018-06-04T00:00:00", k_schedule="adaptive", k_hold_intervals=10,
                  k_every=4)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "supervised_ac",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(300) == 0, run.output()
    got = (tmp_path / "run" / "supervised_ac" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "supervised_ac")


@pytest.mark.parametrize(("controller", "bids"), [("mpc_dp_known", "curve"),
                                                   ("mpc_dp_learned", "curve"),
                                                   ("mpc_dp_learned", "bands")])
def test_curve_bids_over_zenoh_equal_the_in_process_run(tmp_path, controller, bids) -> None:
    """An offer curve at the value of stored energy (``mpc.bids: curve``, or in the NEM's
    day bands: ``bands``) crosses the wire, passes the market's gate (the NEM's rules for
    bands: prices fixed for the day, rebids with a reason) and clears as in one process,
    bit for bit."""
    cfg = _config(tmp_path, "2018-06-04T00:00:00")  # 97 intervals
    raw = msgspec.yaml.decode(cfg.read_bytes())
    raw["market"]["battery_load_rule"] = "demand_bid"
    raw["mpc"]["bids"] = bids
    cfg.write_bytes(msgspec.yaml.encode(raw))
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", controller,
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(300) == 0, run.output()
    got = (tmp_path / "run" / controller / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", controller)
    summary = json.loads((tmp_path / "run" / controller / "summary.json").read_text())
    assert summary["service"]["bids_rejected_total"] == 0
    assert summary["violations_after_shield"] == 0 and summary["cleared_share"] > 0.1


@pytest.mark.parametrize(("bids", "uncertainty"), [("pair", "none"), ("curve", "none"),
                                                   ("curve", "error_scenarios")])
def test_aemos_predispatch_across_processes_equals_the_in_process_run(tmp_path, bids,
                                                                      uncertainty) -> None:
    """January 2021 on AEMO's own pre-dispatch forecast (configs/history-2021-01.yaml,
    prices without demand): the learned price-maker DP, as a schedule, as a curve and as a
    curve on the forecast's error scenarios (built in the bidder from the prices it is
    sent), gives the in-process run's intervals.csv bit for bit."""
    raw = msgspec.yaml.decode((REPO / "configs" / "history-2021-01.yaml").read_bytes())
    raw["data"]["end"] = datetime(2021, 1, 11, 0, 0)  # 144 intervals
    raw["mpc"]["bids"] = bids
    raw["mpc"]["uncertainty"] = uncertainty
    raw["mpc"]["scenario_days"] = 2
    cfg = tmp_path / "predispatch.yaml"
    cfg.write_bytes(msgspec.yaml.encode(raw))
    load_config(cfg)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc_dp_learned",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(600) == 0, run.output()
    got = (tmp_path / "run" / "mpc_dp_learned" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "mpc_dp_learned")
    rows = list(csv.DictReader(io.StringIO(got)))
    assert len(rows) == 144
    assert {r["forecast_price_aud_per_mwh"] for r in rows} != {r["no_battery_price_aud_per_mwh"]
                                                              for r in rows}


def test_the_value_learner_across_processes_equals_the_in_process_run(tmp_path) -> None:
    """``mpc_dp_value`` (its value fitted after a day, judged daily against its
    supervisor with the other curve cleared in shadow from its own state of energy): the
    shadow curve crosses the wire with its state, the emulator clears it as in one
    process, and intervals.csv and the learner's figures are bit for bit the same."""
    raw = msgspec.yaml.decode((REPO / "configs" / "history.yaml").read_bytes())
    raw["data"]["end"] = datetime(2018, 6, 7, 0, 0)  # 240 intervals
    raw["mpc"]["bids"] = "curve"
    raw["value"] = {"warmup_days": 1, "trust_days": 2, "trust_z": 0.0, "sweeps": 4}
    cfg = tmp_path / "value.yaml"
    cfg.write_bytes(msgspec.yaml.encode(raw))
    load_config(cfg)
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc_dp_value",
                "--out", str(tmp_path / "run"), "--no-figures", "--no-report", "--no-view")
    assert run.wait(600) == 0, run.output()
    got = (tmp_path / "run" / "mpc_dp_value" / "intervals.csv").read_text()
    assert got == simulate_csv_controller(cfg, tmp_path / "sim", "mpc_dp_value")
    ran = json.loads((tmp_path / "run" / "mpc_dp_value" / "summary.json").read_text())
    assert ran["violations_after_shield"] == 0
    # The learner fitted, was judged, and bid with authority on some day: the rows above
    # hold its curves and depend on every shadow clearing that judged it.
    v = json.loads((tmp_path / "sim" / "summary.json").read_text())["value_learner"]
    assert v["fits"] >= 3 and v["days_judged"] >= 3 and v["authority_share"] > 0
