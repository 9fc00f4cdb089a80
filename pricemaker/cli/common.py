"""What several subcommands share: the network and clock flags of the services, the
``--rerun`` flag, and the scenario config with the command line's overrides applied."""

from __future__ import annotations

import argparse
from datetime import datetime
from pathlib import Path

import msgspec

from foundation.config import ConfigError, ScenarioConfig, load_config

__all__ = ["add_clock_args", "add_network_args", "add_rerun_args", "peak_rss_mb",
           "service_config"]


def add_network_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=Path)
    p.add_argument("--controller", default="mpc")
    p.add_argument("--accounting", choices=("corrected", "faithful"), default=None)
    p.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                   help="Zenoh mode (default: the config's, peer)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None,
                   help="Zenoh JSON5 file (authentication, access control)")
    p.add_argument("--user", default=None, help="Zenoh user (user-password authentication)")
    p.add_argument("--password", default=None)
    p.add_argument("--lease-ms", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    add_clock_args(p)
    p.add_argument("--start-timeout-s", type=float, default=None)


def add_clock_args(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--gate-timeout-s", type=float, default=None)
    p.add_argument("--speed", type=float, default=None, help="real-time speed factor")


def add_rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", nargs="+", metavar="HOW", default=None,
                   help="where the live view goes: save FILE.rrd | spawn (a local viewer) | "
                        "connect URL (a viewer elsewhere) | serve-web [PORT] (a web viewer); "
                        "default: spawn with a display, else save DIR/recording.rrd")


def service_config(args: argparse.Namespace) -> ScenarioConfig:
    """The scenario config with the command line's network and clock overrides applied."""
    overrides = {"accounting": args.accounting} if getattr(args, "accounting", None) else {}
    config = load_config(args.config, **overrides)
    svc = config.services
    z = svc.zenoh.with_endpoints(
        mode=args.mode, listen=tuple(args.listen) if args.listen else None,
        connect=tuple(args.connect) if args.connect else None)
    changes: dict[str, object] = {}
    if args.zenoh_config:
        changes["config_file"] = str(args.zenoh_config)
    if args.user:
        changes["user"], changes["password"] = args.user, args.password
    if args.lease_ms:
        changes["lease_ms"] = args.lease_ms
    clock = svc.clock
    for field, value in (("mode", args.clock), ("gate_timeout_s", args.gate_timeout_s),
                         ("speed", args.speed), ("start_timeout_s", args.start_timeout_s)):
        if value is not None:
            clock = msgspec.structs.replace(clock, **{field: value})
    try:
        z = msgspec.convert(msgspec.to_builtins(msgspec.structs.replace(z, **changes)),
                            type(z))
        svc = msgspec.structs.replace(svc, zenoh=z, clock=clock)
        top: dict[str, object] = {"services": svc}
        if getattr(args, "seed", None) is not None:
            top["seed"] = args.seed
        config = msgspec.convert(msgspec.to_builtins(
            msgspec.structs.replace(config, **top), builtin_types=(datetime,)), type(config))
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{args.config}: {exc}") from exc
    return config


def peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
