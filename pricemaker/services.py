"""Process entry points of the services, and ``pricemaker run``: the loop as OS processes.

Each service runs in its own process, opens its Zenoh session there, and stops cleanly on
SIGINT or SIGTERM (the emulator then writes what it has cleared, marked incomplete).
``run_loop`` starts the emulator and the bidder as separate processes (a fresh
interpreter each: no Zenoh state crosses a ``fork``), waits for them, and stops both on
Ctrl-C or when either fails.
"""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunFailed", "free_tcp_port", "install_stop_handlers", "run_loop"]

log = logging.getLogger(__name__)


class RunFailed(RuntimeError):
    """A service of the loop failed; the text says which and how."""


class StopEvent(threading.Event):
    """Set by SIGINT or SIGTERM; remembers which (exit with ``128 + signum``)."""

    signum: int | None = None

    @property
    def exit_code(self) -> int:
        return 128 + self.signum if self.signum else 0


def install_stop_handlers() -> StopEvent:
    """SIGINT and SIGTERM set the returned event (the service finishes its step and stops)."""
    stop = StopEvent()

    def handler(signum, frame) -> None:  # noqa: ARG001
        log.info("signal %d: stopping", signum)
        stop.signum = signum
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class _Proc:
    name: str
    popen: subprocess.Popen

    def stop(self, grace_s: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s: killed", self.name, grace_s)
                self.popen.kill()
                self.popen.wait()
        return int(self.popen.returncode)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "pricemaker.cli", *args]


def _start_view(name: str, out: Path, common: list[str], flags: list[str],
                view: Sequence[str], baseline: Path | None) -> tuple[_Proc | None, str | None]:
    """The live view of one loop, listening; ``(None, None)`` when it does not come up
    (the run goes on without it)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ready = out / ".view-ready"
    out.mkdir(parents=True, exist_ok=True)
    ready.unlink(missing_ok=True)
    words = list(view) or ["save", str(out / "recording.rrd")]
    proc = _Proc("view", subprocess.Popen(_cli(
        *flags, "view", *common, "--listen", endpoint, "--label", name, "--exit-on-finish",
        "--ready-file", str(ready), "--rerun", *words,
        *(["--baseline", str(baseline)] if baseline else []))))
    # Only the start waits for the view (so that it sees the first interval), and not long.
    deadline = time.monotonic() + 20.0
    while not ready.exists():
        if proc.popen.poll() is not None or time.monotonic() > deadline:
            log.warning("%s: the live view did not start (exit %s): running without it",
                        name, proc.popen.poll())
            proc.stop(2.0)
            return None, None
        time.sleep(0.02)
    ready.unlink(missing_ok=True)
    return proc, endpoint


def run_loop(config: Path, controllers: Sequence[str], out_dir: Path, *,
             extra_args: Sequence[str] = (), verbose: bool = False,
             figures: bool = True, poll_s: float = 0.05,
             view: Sequence[str] | None = None) -> dict[str, Path]:
    """Run each controller's loop (emulator + bidder processes) into ``out_dir/<name>``.

    ``view``: the live view's ``--rerun`` words (``[]``: its default, a recording in each
    controller's directory; ``None``: no view). The view never fails the run: if it does
    not start, or dies, the loop goes on without it."""
    outputs: dict[str, Path] = {}
    for name in controllers:
        out = out_dir / name
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        common = ["--config", str(config), *extra_args]
        flags = ["-v"] if verbose else []
        from pricemaker.simulate import LEARNED_CONTROLLERS

        learns = name in LEARNED_CONTROLLERS
        viewer, view_ep = None, None
        if view is not None:
            baseline = out_dir / "mpc" / "intervals.csv" if name != "mpc" and \
                "mpc" in outputs else None
            words = list(view)
            if words[:1] == ["save"] and len(words) == 2 and len(controllers) > 1:
                file = Path(words[1])  # one recording per loop
                words[1] = str(file.with_name(f"{file.stem}-{name}{file.suffix}"))
            viewer, view_ep = _start_view(name, out, common, flags, words, baseline)
        # Peers do not route for each other: the bidder connects to every other process,
        # and every process to the view.
        to_view = ["--connect", view_ep] if view_ep else []
        connects = ["--connect", endpoint, *to_view]
        trainer = None
        if learns:
            # A new run learns from scratch: a checkpoint left by an earlier one is not resumed.
            (out / "trainer.ckpt").unlink(missing_ok=True)
            trainer_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
            trainer = _Proc("trainer", subprocess.Popen(_cli(
                *flags, "trainer", *common, "--listen", trainer_ep, "--connect", endpoint,
                *to_view, "--checkpoint", str(out / "trainer.ckpt"))))
            connects += ["--connect", trainer_ep]
        emu = _Proc("emulator", subprocess.Popen(_cli(
            *flags, "emulator", *common, "--controller", name, "--out", str(out),
            "--listen", endpoint, *to_view, *([] if figures else ["--no-figures"]))))
        bid = _Proc("bidder", subprocess.Popen(_cli(
            *flags, "bidder", *common, "--controller", name, *connects, "--exit-on-finish")))
        procs = tuple(p for p in (emu, bid, trainer) if p is not None)
        try:
            while True:
                rc_emu, rc_bid = emu.popen.poll(), bid.popen.poll()
                if rc_emu is not None:
                    if rc_emu != 0:
                        for p in procs[1:]:
                            p.stop()
                        raise RunFailed(f"{name}: the emulator exited with code {rc_emu}")
                    try:  # the bidder ends by itself once it sees the run finished
                        bid.popen.wait(15.0)
                    except subprocess.TimeoutExpired:
                        bid.stop()
                    if trainer is not None:
                        trainer.stop()  # writes its last checkpoint
                    break
                if rc_bid is not None and rc_bid != 0:
                    for p in (emu, trainer):
                        if p is not None:
                            p.stop()
                    raise RunFailed(f"{name}: the bidder exited with code {rc_bid} "
                                    "before the run finished")
                if trainer is not None and trainer.popen.poll() is not None:
                    emu.stop()
                    bid.stop()
                    raise RunFailed(f"{name}: the trainer exited with code "
                                    f"{trainer.popen.returncode} before the run finished")
                # rc_bid == 0: the bidder saw the run finish; the emulator is writing.
                time.sleep(poll_s)
        except BaseException:
            for p in (*procs, *([viewer] if viewer else [])):
                p.stop()
            raise
        if viewer is not None:
            try:  # it ends by itself once it has seen the run finish
                viewer.popen.wait(15.0)
            except subprocess.TimeoutExpired:
                viewer.stop()
            if viewer.popen.returncode != 0:
                log.warning("%s: the live view exited with code %d (the run is unaffected)",
                            name, viewer.popen.returncode)
        outputs[name] = out
    return outputs
