"""Zenoh session set-up from config, and the QoS of each stream.

Default: a peer on loopback with explicit endpoints and multicast scouting off, so a
test or a laptop run never talks to anything it did not name. Client or router mode,
remote endpoints and a Zenoh JSON5 file (authentication, access control, TLS) come from
config: the same services then run across hosts through a router with no code change.

Open sessions only inside the process that uses them (never across ``fork``) and close
them with ``with``. A process's first session also sets up Zenoh's threads in it
(:attr:`ZenohConfig.runtime`).
"""

from __future__ import annotations

import json
import logging
import os
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

__all__ = ["QOS", "TWO_THREADS", "Qos", "Runtime", "SessionError", "ZenohConfig", "direct",
           "free_tcp_port", "open_session", "zenoh_config"]

log = logging.getLogger(__name__)

TWO_THREADS = "(rx: (handover: app), net: (handover: app), acc: (handover: app))"
"""Zenoh's ``ZENOH_RUNTIME`` setting that hands its receiving, accepting and network pools
over to its application runtime (one worker thread), and keeps its sending pool (one
worker) apart."""

Runtime = Literal["two-threads", "zenoh-default"]

_RUNTIME_ENV = "ZENOH_RUNTIME"
_runtime: str | None = None
"""The runtime this process's first session asked for (Zenoh reads it once)."""


class SessionError(RuntimeError):
    """A Zenoh session could not be opened (bad config, nothing to connect to, refused)."""


class ZenohConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a process joins the Zenoh network."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    """Endpoints to listen on, e.g. ``tcp/127.0.0.1:7447``."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (a router, or a peer that listens)."""
    multicast_scouting: bool = False
    """Zenoh's multicast discovery; off by default (explicit endpoints only)."""
    config_file: str | None = None
    """A Zenoh JSON5 file applied first (authentication, access control, TLS); the fields
    above then override its mode and endpoints when they are given."""
    user: str | None = None
    """User name for Zenoh user-password authentication (``password`` with it)."""
    password: str | None = None
    credentials_file: str | None = None
    """Router or listening peer: the ``user:password`` file it authenticates others with."""
    lease_ms: Annotated[int, Meta(ge=500)] | None = None
    """Transport lease: how soon a dead peer is noticed (Zenoh's default is 10 s)."""
    max_message_bytes: Annotated[int, Meta(ge=1024)] | None = None
    """The largest message this process takes in: Zenoh drops a larger one before it
    is reassembled (uncounted: Zenoh does not report it). None: Zenoh's default (1 GiB)."""
    runtime: Runtime | None = None
    """Zenoh's threads in this process. ``two-threads`` (:data:`TWO_THREADS`): one worker
    thread sends; one receives, runs the callbacks on Zenoh's thread (:func:`direct`),
    accepts and does the rest: fewer threads to wake per message on a 2-core machine.
    ``zenoh-default``: Zenoh's own pools (two receiving workers; one each for sending,
    accepting, the network and the application). None: each service's own choice
    (:func:`open_session`'s ``runtime``): the market and a router keep Zenoh's pools, the
    bidder, the trainer and the view take two threads (``docs/services.md`` has the
    measurements behind it). A ``ZENOH_RUNTIME`` in the environment wins over all of
    these. Zenoh reads it once per process, at its first session."""

    def __post_init__(self) -> None:
        if (self.user is None) != (self.password is None):
            raise ValueError("zenoh.user and zenoh.password go together")

    def with_endpoints(self, *, mode: str | None = None, listen: tuple[str, ...] | None = None,
                       connect: tuple[str, ...] | None = None) -> ZenohConfig:
        changes: dict[str, object] = {}
        if mode is not None:
            changes["mode"] = mode
        if listen is not None:
            changes["listen"] = tuple(listen)
        if connect is not None:
            changes["connect"] = tuple(connect)
        return msgspec.convert(msgspec.structs.asdict(msgspec.structs.replace(self, **changes)),
                               ZenohConfig)


def zenoh_config(cfg: ZenohConfig):  # -> zenoh.Config (imported lazily)
    import zenoh

    if cfg.config_file:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise SessionError(f"zenoh config file {path} does not exist")
        try:
            zc = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError
            raise SessionError(f"zenoh config file {path}: {exc}") from exc
    else:
        zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.listen or not cfg.config_file:
        zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.connect or not cfg.config_file:
        zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    if cfg.connect and not cfg.config_file:
        # A peer that starts before the one it connects to (or outlives it) retries soon:
        # Zenoh's default first retry is after 1 s, doubling to 4 s.
        zc.insert_json5("connect/retry", json.dumps(
            {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}))
    if cfg.user is not None:
        zc.insert_json5("transport/auth/usrpwd",
                        json.dumps({"user": cfg.user, "password": cfg.password}))
    if cfg.credentials_file is not None:
        if not Path(cfg.credentials_file).is_file():
            raise SessionError(f"credentials file {cfg.credentials_file} does not exist")
        zc.insert_json5("transport/auth/usrpwd/dictionary_file",
                        json.dumps(str(Path(cfg.credentials_file).resolve())))
    if cfg.lease_ms is not None:
        zc.insert_json5("transport/link/tx/lease", json.dumps(cfg.lease_ms))
    if cfg.max_message_bytes is not None:
        zc.insert_json5("transport/link/rx/max_message_size", json.dumps(cfg.max_message_bytes))
    return zc


def open_session(cfg: ZenohConfig, *, runtime: Runtime = "two-threads"):  # -> zenoh.Session
    """Open a session (use it as a context manager); :class:`SessionError` says why not.

    ``runtime``: the calling service's choice of Zenoh's threads where ``cfg.runtime`` is
    None. Two threads (one of them sending) suit a process whose peers are the loop's own:
    the strict learner loop ran faster in 10 of 12 alternated pairs with its bidder and
    trainer so set (median about +7 %; the MPC loop within the noise). The market keeps
    Zenoh's pools: it takes in whatever anyone publishes on its bid keys, and under
    ``make soak``'s flood its two receiving workers keep the loop at more than half its
    clean rate where one kept it at a fifth to a third. A router keeps them too: its
    receiving side pushes into the other links' send queues and blocks while one is
    full, which only the sender drains (with that on the same thread as the receiver, a
    router stalled and the loop through it lost bids)."""
    import zenoh

    try:
        zc = zenoh_config(cfg)
        with _runtime_for(cfg.runtime or runtime):
            return zenoh.open(zc)
    except SessionError:
        raise
    except Exception as exc:
        raise SessionError(f"cannot open a Zenoh {cfg.mode} session "
                           f"(listen {list(cfg.listen)}, connect {list(cfg.connect)}): "
                           f"{_why_not(cfg) or exc}") from exc
    except BaseException as exc:
        # A malformed ZENOH_RUNTIME makes Zenoh panic (pyo3's PanicException derives
        # from BaseException); anything else (KeyboardInterrupt, SystemExit) goes on.
        if type(exc).__name__ != "PanicException":
            raise
        raise SessionError(f"Zenoh refused its runtime setting {_RUNTIME_ENV}="
                           f"{os.environ.get(_RUNTIME_ENV, _runtime)!r}: {exc}") from exc


@contextmanager
def _runtime_for(runtime: Runtime) -> Iterator[None]:
    """Puts ``runtime`` in the environment for Zenoh to read at the process's first
    session, and takes it out again after, so that the processes this one starts make
    their own choice (the environment is the user's, and a user's value wins)."""
    global _runtime
    wanted = TWO_THREADS if runtime == "two-threads" else ""  # "": Zenoh's own pools
    if _RUNTIME_ENV in os.environ:
        if _runtime is None:
            log.info("Zenoh's runtime from the environment: %s=%s", _RUNTIME_ENV,
                     os.environ[_RUNTIME_ENV])
            _runtime = os.environ[_RUNTIME_ENV]
        yield
    elif _runtime is not None:
        if _runtime != wanted:
            log.warning("this process's Zenoh runtime was set by its first session (%r); "
                        "a later session's runtime setting cannot change it", _runtime)
        yield
    else:
        _runtime = wanted
        if wanted:
            os.environ[_RUNTIME_ENV] = wanted
        try:
            yield
        finally:
            if wanted:
                os.environ.pop(_RUNTIME_ENV, None)


def _why_not(cfg: ZenohConfig) -> str | None:
    """Tell "nothing listens there" from "something listens but refused us" (a wrong
    password reads like no router to Zenoh): a plain TCP connect to each endpoint."""
    reasons = []
    for ep in cfg.connect:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if proto != "tcp" or not port.isdigit():
            continue
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=1.0):
                pass
        except OSError:
            reasons.append(f"nothing listens at {ep}")
            continue
        reasons.append(f"something listens at {ep} but refused this session: "
                       + ("wrong user or password?" if cfg.user is not None else
                          "does it need credentials (--user, --password-file)?"))
    return "; ".join(reasons) or None


@dataclass(frozen=True)
class Qos:
    """The delivery of one stream (``../shared/DESIGN.md``, "Delivery, per stream")."""

    priority: str
    congestion: str
    express: bool = False

    def publisher_kwargs(self) -> dict[str, object]:
        import zenoh

        return {
            "encoding": zenoh.Encoding.APPLICATION_JSON,
            "priority": getattr(zenoh.Priority, self.priority),
            "congestion_control": getattr(zenoh.CongestionControl, self.congestion),
            "express": self.express,
        }


QOS: dict[str, Qos] = {
    # The control loop: never dropped by congestion; a gap is still detected by
    # (epoch, interval id) and repaired by query.
    "market": Qos("DATA_HIGH", "BLOCK", express=True),
    # Bids are small and on the critical path: interactive priority, sent at once.
    "bid": Qos("INTERACTIVE_HIGH", "BLOCK", express=True),
    # Learning streams: transitions are acknowledged (the bidder resends); metrics may
    # drop. In strict mode a transition and the weights it gives are on the loop's
    # critical path (the bidder waits for them): sent at once, not batched. So is the
    # trainer's action for the next state (PolicyAction), which the bidder waits for
    # instead of the weights when it comes first.
    "transition": Qos("DATA", "BLOCK", express=True),
    "action": Qos("DATA", "BLOCK", express=True),
    "weights": Qos("DATA_LOW", "BLOCK", express=True),
    "metrics": Qos("DATA_LOW", "DROP"),
    # What only the live view reads (the merit order): never worth blocking the market.
    "view": Qos("DATA_LOW", "DROP"),
    # Rejections are advisory: their count in the summary is what is authoritative.
    "error": Qos("DATA", "DROP"),
}


def direct(callback: Callable[[Any], None]):  # -> zenoh.handlers.Callback
    """``callback`` run on Zenoh's own receiving thread. zenoh-python's default hands each
    sample to a Python thread of the subscriber's own, one more thread to wake per
    message on the loop's critical path. Only for callbacks that never block and never
    call Zenoh: the services' callbacks only size a sample and queue it."""
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def free_tcp_port() -> int:
    """A TCP port on loopback that nothing listens on now (for a local endpoint)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
