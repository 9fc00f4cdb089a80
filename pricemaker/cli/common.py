"""What several subcommands share: the network and clock flags of the services, the
``--rerun`` flag, and the scenario config with the command line's overrides applied."""

from __future__ import annotations

import argparse
import math
import os
from datetime import datetime
from pathlib import Path

import msgspec

from foundation.config import ConfigError, ScenarioConfig, load_config

__all__ = ["add_clock_args", "add_credential_args", "add_network_args", "add_rerun_args",
           "config_setting", "non_negative_float", "non_negative_int", "password",
           "peak_rss_mb", "positive_float", "positive_int", "service_config",
           "settings_overrides"]


def _number(kind: type, test, what: str):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and test(value)):
            raise argparse.ArgumentTypeError(f"{text!r} must be {what}")
        return value
    parse.__name__ = what  # argparse names the type in its message
    return parse


positive_int = _number(int, lambda v: v >= 1, "a whole number of at least 1")
non_negative_int = _number(int, lambda v: 0 <= v < 2**32, "a whole number from 0 to 2^32 - 1")
positive_float = _number(float, lambda v: v > 0, "a positive number")
non_negative_float = _number(float, lambda v: v >= 0, "zero or a positive number")


def config_setting(text: str) -> tuple[str, str, object]:
    """``--set SECTION.FIELD=VALUE`` (the value read as YAML): (section, field, value)."""
    key, eq, value = text.partition("=")
    section, dot, name = key.partition(".")
    if not (eq and dot and section and name) or "." in name:
        raise argparse.ArgumentTypeError(f"{text!r} is not SECTION.FIELD=VALUE "
                                         "(for example mpc.curve_purchase_limit=0.1)")
    try:
        decoded = msgspec.yaml.decode(value.encode()) if value.strip() else None
    except msgspec.DecodeError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not YAML ({exc})") from None
    return section, name, decoded


def settings_overrides(settings: list[tuple[str, str, object]] | None) -> dict[str, dict]:
    """The ``--set`` settings as :func:`foundation.config.load_config`'s overrides (a
    setting given twice is refused)."""
    out: dict[str, dict] = {}
    for section, name, value in settings or ():
        if name in out.setdefault(section, {}):
            raise ConfigError(f"--set {section}.{name} given twice")
        out[section][name] = value
    return out


def add_network_args(p: argparse.ArgumentParser, *, controller: bool = True) -> None:
    """The flags every service takes; ``controller=False``: a service with no use for
    ``--controller`` and ``--accounting`` (the feed: its bidder names the controller, its
    settlement is the shadow one) does not accept them."""
    p.add_argument("--config", required=True, type=Path)
    from bidder.registry import CONTROLLERS

    if controller:
        p.add_argument("--controller", default="mpc", choices=CONTROLLERS)
        p.add_argument("--accounting", choices=("corrected", "faithful"), default=None)
    p.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                   help="Zenoh mode (default: the config's, peer)")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None,
                   help="Zenoh JSON5 file (authentication, access control)")
    add_credential_args(p)
    p.add_argument("--lease-ms", type=positive_int, default=None)
    p.add_argument("--seed", type=non_negative_int, default=None,
                   help="override the config's seed")
    add_clock_args(p)
    p.add_argument("--start-timeout-s", type=non_negative_float, default=None)


PASSWORD_ENV = "PRICEMAKER_ZENOH_PASSWORD"


def add_credential_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--user", default=None, help="Zenoh user (user-password authentication)")
    p.add_argument("--password-file", type=Path, default=None,
                   help=f"a file holding the user's password (or set ${PASSWORD_ENV}); "
                        "a password on the command line shows in `ps`")
    p.add_argument("--password", default=None, help=argparse.SUPPRESS)


def password(args: argparse.Namespace) -> str | None:
    """The user's password: from ``--password-file``, else ``$PRICEMAKER_ZENOH_PASSWORD``,
    else the deprecated ``--password`` (which every user of the machine can read in
    ``ps``); :class:`ConfigError` when a user has none."""
    if getattr(args, "password_file", None) is not None:
        try:
            secret = args.password_file.read_text().strip()
        except OSError as exc:
            raise ConfigError(f"--password-file {args.password_file}: cannot read "
                              f"({exc.strerror})") from exc
    else:
        secret = os.environ.get(PASSWORD_ENV) or args.password
        if args.password:
            import logging

            logging.getLogger(__name__).warning(
                "--password is visible to every user of this machine (ps); use "
                "--password-file or $%s", PASSWORD_ENV)
    if args.user and not secret:
        raise ConfigError(f"--user {args.user} needs a password: --password-file FILE or "
                          f"${PASSWORD_ENV}")
    if secret and not args.user:
        raise ConfigError("a password was given without --user")
    return secret or None


def add_clock_args(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--gate-timeout-s", type=positive_float, default=None)
    p.add_argument("--speed", type=positive_float, default=None, help="real-time speed factor")


def add_rerun_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rerun", nargs="+", metavar="HOW", default=None,
                   help="where the live view goes: save FILE.rrd | spawn (a local viewer) | "
                        "connect URL (a viewer elsewhere) | serve-web [PORT] (a web viewer); "
                        "default: spawn with a display, else save DIR/recording.rrd")
    p.add_argument("--web-listen", default="127.0.0.1", metavar="ADDRESS",
                   help="the address the viewer (serve-web, spawn) listens on: loopback by "
                        "default; 0.0.0.0 lets other hosts connect (anyone who can reach "
                        "the port sees the run)")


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
    secret = password(args)
    if args.user:
        changes["user"], changes["password"] = args.user, secret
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


def memory_line() -> str:
    """``peak RSS N MB (M MB of it this process's own)``: the peak resident set counts
    the pages of shared libraries the process maps (torch's alone are 80-180 MB, more
    on a freshly installed environment, whose files sit in the page cache in larger
    pieces); the anonymous memory it holds now is what it costs the machine by itself."""
    line = f"peak RSS {peak_rss_mb():.0f} MB"
    try:
        with open("/proc/self/status") as f:
            anon = next(int(w.split()[1]) for w in f if w.startswith("RssAnon:"))
        line += f" ({anon / 1024.0:.0f} MB of it its own)"
    except (OSError, StopIteration, ValueError, IndexError):
        pass  # (not Linux)
    return line


def add_every_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--every", type=non_negative_int, default=1, metavar="N",
                   help="print a trader's line every N settled intervals (time, price, "
                        "forecast, bid, dispatch, state of energy, running revenue; a "
                        "warning always); 0: none")


def trader_printer(every: int):
    """The callback that prints :func:`market_emulator.shadow.trader_line` every
    ``every`` settled intervals, and at every warning (None: ``every`` is 0)."""
    if every == 0:
        return None
    from market_emulator.shadow import trader_line

    seen = [0]

    def show(row: dict, revenue_aud: float, warning: str) -> None:
        seen[0] += 1
        if warning or seen[0] % every == 0:
            print(trader_line(row, revenue_aud, warning), flush=True)

    return show
