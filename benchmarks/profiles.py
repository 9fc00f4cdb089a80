"""Sampling profiles of a multi-process run, summarised per process (py-spy).

``profile(cmd)`` runs ``cmd`` under ``py-spy record --subprocesses`` and returns, for each
service process (emulator, bidder, trainer, view), where its main loop spends its
samples: the functions below the service's ``run`` method by inclusive share of that
method's samples (start-up and waiting for input included: ``build_scenario``,
``BidGate.collect``, ``BidderService._drain``...). Used by ``make bench`` to print the
top entries beside each figure.
"""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["available", "print_profile", "profile", "summarise"]

_LOOPS = {
    "emulator": "EmulatorService.run",
    "bidder": "BidderService.run",
    "trainer": "TrainerService.run",
    "view": "ViewService.run",
}


def _py_spy() -> str | None:
    here = Path(sys.executable).with_name("py-spy")
    return str(here) if here.exists() else shutil.which("py-spy")


def available() -> bool:
    return _py_spy() is not None


def profile(cmd: list[str], cwd: Path, rate: int = 200) -> dict[str, list[tuple[float, str]]]:
    """{process role: [(share of its loop's samples %, callee), ...] largest first}."""
    spy = _py_spy()
    if spy is None:
        return {}
    with tempfile.TemporaryDirectory() as d:
        raw = Path(d) / "raw.txt"
        subprocess.run([spy, "record", "--subprocesses", "-r", str(rate), "-f", "raw",
                        "-o", str(raw), "--", *cmd], cwd=cwd, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        lines = raw.read_text().splitlines()
    return summarise(lines)


def summarise(lines: list[str]) -> dict[str, list[tuple[float, str]]]:
    """py-spy's raw (collapsed) lines -> :func:`profile`'s summary: the functions below
    each service's loop by inclusive share of the loop's samples, largest first; of a
    chain of wrappers with the same share only the outermost is kept."""
    incl: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    totals: collections.Counter[str] = collections.Counter()
    for line in lines:
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        procs = [f for f in frames if f.startswith("process ")]
        m = re.search(r"pricemaker\.cli (\w+)", procs[-1]) if procs else None
        role = m.group(1) if m else ""
        loop = _LOOPS.get(role)
        names = [f.split(" (")[0] for f in frames if not f.startswith(("process ", "thread "))]
        if loop not in names:
            continue
        totals[role] += int(n)
        for name in dict.fromkeys(names[names.index(loop) + 1:]):
            incl[role][name] += int(n)
    out: dict[str, list[tuple[float, str]]] = {}
    for role, total in totals.items():
        kept: list[tuple[float, str]] = []
        for name, c in incl[role].most_common():
            share = 100.0 * c / total
            if all(abs(share - other) >= 0.5 for other, _ in kept):
                kept.append((share, name))
        out[role] = kept
    return out


def print_profile(title: str, prof: dict[str, list[tuple[float, str]]], top: int = 5) -> None:
    if not prof:
        print(f"   profile ({title}): py-spy not installed (pip install -e '.[bench]')")
        return
    print(f"   profile ({title}; share of each loop's samples, py-spy):")
    for role in ("emulator", "bidder", "trainer", "view"):
        if role in prof:
            entries = ", ".join(f"{name} {pct:.0f} %" for pct, name in prof[role][:top])
            print(f"     {role:8s} {entries}")
