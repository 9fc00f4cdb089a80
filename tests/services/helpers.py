"""Real processes on loopback for the service tests: configs, launch, observe, compare."""

from __future__ import annotations

import csv
import io
import os
import queue
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import msgspec

from foundation.config import ScenarioConfig, load_config
from tests.conftest import PAPER_CONFIG, REPO

START = "2018-06-02T00:00:00"


def write_config(tmp_path: Path, *, end: str = "2018-06-08T00:00:00", name: str = "short",
                 clock: dict | None = None, zenoh: dict | None = None,
                 resolution_min: int = 30) -> Path:
    """The paper's scenario cut to ``[START, end]``, with service settings, as a YAML file."""
    cfg = msgspec.to_builtins(load_config(PAPER_CONFIG), builtin_types=(datetime,))
    cfg["name"] = name
    cfg["data"]["end"] = datetime.fromisoformat(end)
    cfg["data"]["resolution_min"] = resolution_min
    cfg["services"]["clock"].update(clock or {})
    cfg["services"]["zenoh"].update(zenoh or {})
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(msgspec.yaml.encode(cfg))
    msgspec.yaml.decode(path.read_bytes(), type=ScenarioConfig)  # valid, or fail here
    return path


def simulate_csv(config: Path, out: Path) -> str:
    from pricemaker.simulate import simulate

    simulate(load_config(config), "mpc", out, figures=False)
    return (out / "intervals.csv").read_text()


def read_rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@dataclass
class Service:
    name: str
    popen: subprocess.Popen
    log: Path

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def wait(self, timeout: float) -> int:
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"{self.name} still running after {timeout} s; its log:\n"
                                 f"{self.output()[-3000:]}") from exc

    def kill9(self) -> None:
        self.popen.send_signal(signal.SIGKILL)
        self.popen.wait(10)

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


def as_at_a_terminal() -> None:
    """In the child before exec: Ctrl-C's default action, as at a terminal. A test run
    started in the background by a shell (``make test &``) inherits SIGINT ignored,
    and so would every command it starts: the tests of Ctrl-C would test nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(name: str, tmp_path: Path, *args: str, netns: str | None = None) -> Service:
    """``pricemaker <args>`` in a fresh interpreter, its output in ``tmp_path/<name>.log``
    (``netns``: inside that network namespace, ``ip netns exec``)."""
    log = tmp_path / f"{name}.log"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    f = log.open("ab")
    prefix = ["ip", "netns", "exec", netns] if netns else []
    p = subprocess.Popen([*prefix, sys.executable, "-m", "pricemaker.cli", "-v", *args],
                         stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=env,
                         preexec_fn=as_at_a_terminal)
    f.close()
    return Service(name, p, log)


def serves_http(port: int) -> bool:
    """A web server on loopback ``port`` answers 200."""
    import urllib.request

    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as r:
            return r.status == 200
    except OSError:
        return False


def wait_for(predicate, timeout: float, what: str, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Observer:
    """A test's own Zenoh session: collects decoded samples of the keys it is told."""

    def __init__(self, session):
        self.session = session
        self.samples: dict[str, queue.Queue] = {}
        self._subs = []

    def watch(self, key: str, type_) -> queue.Queue:
        from gateway.messages import decode

        q: queue.Queue = queue.Queue()
        self._subs.append(self.session.declare_subscriber(
            key, lambda s: q.put(decode(s.payload.to_bytes(), type_))))
        self.samples[key] = q
        return q


def drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def wait_market(session, timeout: float = 60.0):
    """Block until the emulator answers on its status key (this session is connected)."""
    from gateway.keys import Keys
    from gateway.messages import MarketStatus, decode

    def ask():
        for reply in session.get(Keys().status, timeout=0.5):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), MarketStatus)
        return None

    return wait_for(ask, timeout, "the emulator's status", poll=0.05)


def simulate_csv_controller(config: Path, out: Path, controller: str) -> str:
    from pricemaker.simulate import simulate

    simulate(load_config(config), controller, out, figures=False)
    return (out / "intervals.csv").read_text()
