"""The ``pricemaker`` command line: argument parsing that calls the application.

    pricemaker data build --source DIR [--out FILE]
    pricemaker simulate --config FILE --controller mpc --out DIR [--accounting faithful]
    pricemaker run --config FILE --controllers mpc --out DIR      (emulator + bidder processes)
    pricemaker emulator --config FILE --out DIR [--listen EP] [--connect EP] [--mode M]
    pricemaker bidder --config FILE [--connect EP] [--mode M] [--exit-on-finish]
    pricemaker trainer --config FILE [--connect EP] [--checkpoint FILE]
    pricemaker feed --config FILE --source URL|DIR --out DIR     (the real market, shadow)
    pricemaker replay --config FILE --source DIR --controller C --out DIR   (the feed, in process)
    pricemaker live --config FILE --source URL|DIR --out DIR     (feed, bidder, trainer, view)
    pricemaker view --config FILE [--rerun save FILE|spawn|connect URL|serve-web [PORT]]
    pricemaker router --listen EP [--zenoh-config FILE]
    pricemaker sweep --config FILE --out DIR [--regions ..] [--power-mw ..] [--duration-h ..]
    pricemaker heldout --config FILE --out DIR [--split 2018-08-01T00:00:00] [--seeds 3]
    pricemaker decompose --config FILE --out DIR [--seeds 3]
    pricemaker players --out DIR [--config FILE] [--fleet-config FILE]
    pricemaker forecasts --out DIR [--config FILE] [--regions ..] [--forecasts ..]
    pricemaker impact --out DIR [--config FILE] [--regions ..] [--power-mw ..]

One module per group of subcommands: :mod:`.data`, :mod:`.simulate`, :mod:`.run`,
:mod:`.services` (the processes of the loop), :mod:`.studies` (sweep, held-out, decompose,
players, forecasts, impact).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

__all__ = ["main"]

_DESCRIPTION = ("A price-maker battery that bids into an electricity market and learns "
                "online, safely, from a model-based supervisor.")


def _parser() -> argparse.ArgumentParser:
    from pricemaker.cli import data, run, services, simulate, studies

    p = argparse.ArgumentParser(prog="pricemaker", description=_DESCRIPTION,
                                epilog=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)
    for module in (data, simulate, run, services, studies):
        module.register(sub)
    return p


def _single_threaded_numerics() -> None:
    """One thread for OpenMP, BLAS and torch in every command (unless the user says
    otherwise).

    The loop alternates between two processes on a 2-core machine: OpenMP threads that
    spin-wait after proxsuite's parallel regions steal the other process's core
    (measured: 420 intervals/s with the defaults, 500 with one thread). The learners'
    networks are a few thousand weights: threads only add contention (three in-process
    learner runs on 2 cores took minutes each instead of 30 s), and the sweep and the
    held-out evaluation run one process per core anyway. Must run before numpy, torch or
    proxsuite is imported."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def main(argv: Sequence[str] | None = None) -> int:
    _single_threaded_numerics()  # before the parser imports numpy
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from foundation.config import ConfigError
    from foundation.records import JournalError
    from gateway.session import SessionError
    from market_emulator.dataset import DatasetError
    from pricemaker.executor import ExecutorError

    try:
        return int(args.func(args))
    except (ConfigError, DatasetError, SessionError, ExecutorError, JournalError) as exc:
        print(f"pricemaker: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stderr.close()
        return 0
    except OSError as exc:  # a full disk, a directory that went away: the reason, no traceback
        where = f" {exc.filename}" if exc.filename else ""
        print(f"pricemaker: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 1
