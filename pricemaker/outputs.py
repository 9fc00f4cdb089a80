"""Output directories: checked before any work starts, never half-mixed with an earlier
run's files.

A command that writes into ``--out`` calls :func:`prepare_out` first: a path that is a
file, a parent that is a file, or a directory it cannot write is an :class:`OutputError`
with the reason (before the market runs, not after). A directory that already holds an
earlier run's outputs is refused unless the command says what to do with it: resume it
(its journal continues) or overwrite it (the earlier outputs are removed first, so no
stale figure or controller directory stays beside the new results).
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

from foundation.config import ConfigError

__all__ = ["OutputError", "prepare_out"]


class OutputError(ConfigError):
    """An output directory that cannot be used as asked (the text says why and what to do)."""


def prepare_out(out: Path, *, outputs: Sequence[str], resume: bool = False,
                overwrite: bool = False, journal: str | None = None) -> None:
    """Make ``out`` ready: created and writable; an earlier run's ``outputs`` (file or
    directory names in it) refused, kept for ``resume`` (which needs ``journal``), or
    removed for ``overwrite``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, not a directory")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"--out {out}: {parent} is a file, not a directory")
    earlier = [name for name in (*outputs, *([journal] if journal else ()))
               if (out / name).exists()]
    if resume:
        if journal is None or not (out / journal).exists():
            raise OutputError(f"--resume: {out} holds no journal ({journal}) to continue from")
    elif earlier and not overwrite:
        raise OutputError(f"--out {out} holds an earlier run ({', '.join(earlier)}): "
                          "--overwrite replaces it"
                          + (", --resume continues it" if journal and journal in earlier
                             else ""))
    elif overwrite:
        for name in earlier:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".pricemaker-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot write there ({exc.strerror})") from exc
