"""Sampling profiles of a multi-process run, summarised per process (py-spy).

``profile(cmd)`` runs ``cmd`` under ``py-spy record --subprocesses`` and returns, for each
service process (emulator, bidder, trainer, view), where its main loop spends its
samples: the callees of the service's ``run`` method, by share of that method's samples
(waiting for input included: ``BidGate.collect``, ``BidderService._drain``...). Used by
``make bench`` to print the top entries beside each figure.
"""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["available", "profile", "print_profile"]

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
    callees: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    totals: collections.Counter[str] = collections.Counter()
    for line in lines:
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        procs = [f for f in frames if f.startswith("process ")]
        m = re.search(r"pricemaker\.cli (\w+)", procs[-1]) if procs else None
        role = m.group(1) if m else None
        loop = _LOOPS.get(role or "")
        names = [re.sub(r" \((.*?):\d+\)$", r" (\1)", f) for f in frames
                 if not f.startswith(("process ", "thread "))]
        at = next((i for i, f in enumerate(names) if f.startswith(loop + " ")), None) \
            if loop else None
        if at is None:
            continue
        totals[role] += int(n)
        callees[role][names[at + 1].split(" (")[0] if at + 1 < len(names) else "(its own code)"] \
            += int(n)
    return {role: [(100.0 * c / totals[role], name) for name, c in callees[role].most_common()]
            for role in totals}


def print_profile(title: str, prof: dict[str, list[tuple[float, str]]], top: int = 5) -> None:
    if not prof:
        print(f"   profile ({title}): py-spy not installed (pip install -e '.[bench]')")
        return
    print(f"   profile ({title}; share of each loop's samples, py-spy):")
    for role in ("emulator", "bidder", "trainer", "view"):
        if role in prof:
            entries = ", ".join(f"{name} {pct:.0f} %" for pct, name in prof[role][:top])
            print(f"     {role:8s} {entries}")
