"""``pricemaker run``'s loop as OS processes: for each controller, the emulator, the
bidder, the trainer (learned controllers) and the live view.

Each service runs in its own process (:mod:`foundation.processes`: a fresh interpreter,
its own process group, dead with its parent), opens its Zenoh session there, and stops
cleanly on SIGINT or SIGTERM (the emulator then writes what it has cleared, marked
incomplete). :func:`run_loop` waits for them, and stops them all on Ctrl-C, SIGTERM or
when one fails.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from bidder.registry import ACTION_CONTROLLERS, LEARNED_CONTROLLERS, SPECS
from gateway.session import free_tcp_port
from foundation.processes import Child, start

__all__ = ["RunFailed", "live_loop", "run_loop"]

log = logging.getLogger(__name__)

STRICT_PUBLISH_EVERY = 10
"""How often the trainer of a controller in ``ACTION_CONTROLLERS`` publishes its weights
in a run (its strict bidder acts on the actions; the weights are its fallback, the view's
version panel's and a late joiner's)."""


class RunFailed(RuntimeError):
    """A service of the loop failed; the text says which and how."""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "pricemaker.cli", *args]


def _start_view(name: str, out: Path, common: list[str], flags: list[str],
                view: Sequence[str], baseline: Path | None) -> tuple[Child | None, str | None]:
    """The live view of one loop, listening; ``(None, None)`` when it does not come up
    (the run goes on without it)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ready = out / ".view-ready"
    out.mkdir(parents=True, exist_ok=True)
    ready.unlink(missing_ok=True)
    words = list(view) or ["save", str(out / "recording.rrd")]
    spec = SPECS.get(name)
    about = ["--learns", spec.learns, *(["--supervisor", spec.supervisor]
                                        if spec.supervisor else [])] if spec else []
    proc = start("view", _cli(
        *flags, "view", *common, "--listen", endpoint, "--label", name, "--exit-on-finish",
        *about,
        "--ready-file", str(ready), "--rerun", *words,
        *(["--baseline", str(baseline)] if baseline else [])))
    # Only the start waits for the view (so that it sees the first interval), and not long.
    deadline = time.monotonic() + 20.0
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            log.warning("%s: the live view did not start (exit %s): running without it",
                        name, proc.poll())
            proc.stop(2.0)
            return None, None
        time.sleep(0.02)
    ready.unlink(missing_ok=True)
    return proc, endpoint


def _start_trainer(name: str, out: Path, common: list[str], flags: list[str], market_ep: str,
                   to_view: list[str]) -> tuple[Child, str]:
    """The trainer of learned controller ``name``, listening on a free port, its
    checkpoint ``out/trainer.ckpt`` (resumed from when it is there); (it, its endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # The bidder runs strict: the paper learner's acts on the trainer's actions, so its
    # weights (28 KB to encode, send, check and load) go out every tenth version (and on
    # a query, and at the end), not every one.
    every = ["--publish-every", str(STRICT_PUBLISH_EVERY)] if name in ACTION_CONTROLLERS else []
    return start("trainer", _cli(
        *flags, "trainer", *common, "--controller", name, "--listen", endpoint,
        "--connect", market_ep, *to_view, "--checkpoint", str(out / "trainer.ckpt"),
        *every)), endpoint


def _supervise(name: str, what: str, market: Child, bid: Child, trainer: Child | None,
               viewer: Child | None, poll_s: float) -> int:
    """Wait for one loop: the market process (``what``: the emulator or the feed) ends it;
    the bidder then ends by itself once it has seen the run finish (15 s at most), the
    trainer is stopped (writing its last checkpoint), and the view ends by itself once it
    has seen the finish (15 s at most). The market's exit code; :class:`RunFailed` when a
    service exits before its time or the market fails; on that or Ctrl-C, every process
    of the loop is stopped first."""
    try:
        rc = _wait_loop(name, what, market, bid, trainer, poll_s)
    except BaseException:
        for p in (market, bid, trainer, viewer):
            if p is not None:
                p.stop()
        raise
    if viewer is not None:
        try:
            viewer.wait(15.0)
        except subprocess.TimeoutExpired:
            viewer.stop()
    return rc


def _wait_loop(name: str, what: str, market: Child, bid: Child, trainer: Child | None,
               poll_s: float) -> int:
    while True:
        rc_market, rc_bid = market.poll(), bid.poll()
        if rc_market is not None:
            if rc_market != 0:
                for p in (bid, trainer):
                    if p is not None:
                        p.stop()
                raise RunFailed(f"{name}: the {what} exited with code {rc_market}")
            try:
                bid.wait(15.0)
            except subprocess.TimeoutExpired:
                bid.stop()
            if trainer is not None:
                trainer.stop()
            return rc_market
        if rc_bid is not None and rc_bid != 0:
            for p in (market, trainer):
                if p is not None:
                    p.stop()
            raise RunFailed(f"{name}: the bidder exited with code {rc_bid} before the run "
                            "finished")
        if trainer is not None and trainer.poll() is not None:
            market.stop()
            bid.stop()
            raise RunFailed(f"{name}: the trainer exited with code "
                            f"{trainer.popen.returncode} before the run finished")
        # rc_bid == 0: the bidder saw the run finish; the market is writing its outputs.
        time.sleep(poll_s)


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
            trainer, trainer_ep = _start_trainer(name, out, common, flags, endpoint, to_view)
            connects += ["--connect", trainer_ep]
        emu = start("emulator", _cli(
            *flags, "emulator", *common, "--controller", name, "--out", str(out), "--overwrite",
            "--listen", endpoint, *to_view, *([] if figures else ["--no-figures"])))
        bid = start("bidder", _cli(
            *flags, "bidder", *common, "--controller", name, *connects, "--exit-on-finish"))
        _supervise(name, "emulator", emu, bid, trainer, viewer, poll_s)
        if viewer is not None:
            if viewer.popen.returncode != 0:
                log.warning("%s: the live view exited with code %d (the run is unaffected)",
                            name, viewer.popen.returncode)
        outputs[name] = out
    return outputs


def live_loop(config: Path, controller: str, source: str, out: Path, *,
              feed_args: Sequence[str] = (), service_args: Sequence[str] = (),
              verbose: bool = False, view: Sequence[str] | None = None,
              poll_s: float = 0.05) -> int:
    """``pricemaker live``: the feed adapter, the bidder, the trainer (a learned
    controller) and the live view, wired as :func:`run_loop` wires the emulator's loop
    (the bidder connects to every other process, every process to the view), into
    ``out``. The feed resumes from its state file in ``out`` and the trainer from
    ``out/trainer.ckpt``. Returns the feed's exit code once every service has stopped:
    the bidder ends when it sees the feed finish, the trainer is then stopped (writing
    its checkpoint), the view ends by itself. :class:`RunFailed` when a service fails."""
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["--config", str(config), *service_args]
    flags = ["-v"] if verbose else []
    viewer, view_ep = (None, None) if view is None else \
        _start_view(controller, out, common, flags, list(view), None)
    to_view = ["--connect", view_ep] if view_ep else []
    connects = ["--connect", endpoint, *to_view]
    trainer = None
    if controller in LEARNED_CONTROLLERS:
        trainer, trainer_ep = _start_trainer(controller, out, common, flags, endpoint,
                                             to_view)
        connects += ["--connect", trainer_ep]
    feed = start("feed", _cli(*flags, "feed", *common, "--source", source, "--out", str(out),
                              "--listen", endpoint, *to_view, *feed_args))
    bid = start("bidder", _cli(*flags, "bidder", *common, "--controller", controller,
                               *connects, "--exit-on-finish"))
    return _supervise(controller, "feed", feed, bid, trainer, viewer, poll_s)
