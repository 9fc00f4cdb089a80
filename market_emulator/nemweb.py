"""Where AEMO's reports come from: NEMWEB over HTTP (live), or a directory (replay).

NEMWEB serves each report type as a plain directory listing (an HTML page of ``<A
HREF=...>`` links to zip files named ``PUBLIC_<TYPE>_<YYYYMMDDHHMM>_<id>.zip``), at
``https://nemweb.com.au/Reports/Current/<Directory>/``. :class:`NemwebClient` polls a
listing, downloads each new zip once, and checks it (the length the server announced,
the zip's own CRCs); a failure (HTTP error, timeout, stall, truncated or corrupt file) is
retried with exponential backoff and jitter, and a file that keeps failing is given up
after ``attempts`` and reported. Nothing here ever loops without sleeping.

Both sources hand out ``(name, bytes)`` in name order, which for NEMWEB is time order.
"""

from __future__ import annotations

import http.client
import io
import logging
import random
import re
import socket
import time
import urllib.error
import urllib.request
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

__all__ = [
    "DEFAULT_BASE_URL",
    "DIRECTORIES",
    "DirectorySource",
    "FetchError",
    "NemwebClient",
    "ReportSource",
    "parse_listing",
]

log = logging.getLogger(__name__)

DEFAULT_BASE_URL = "https://nemweb.com.au"
DIRECTORIES = {
    # report prefix -> NEMWEB directory (Reports/Current/...)
    "PUBLIC_DISPATCHIS_": "Reports/Current/DispatchIS_Reports/",
    "PUBLIC_PRICES_": "Reports/Current/Public_Prices/",
    "PUBLIC_TRADINGIS_": "Reports/Current/TradingIS_Reports/",
    "PUBLIC_PREDISPATCHIS_": "Reports/Current/PredispatchIS_Reports/",
}
_HREF = re.compile(r'href\s*=\s*"([^"]+)"', re.IGNORECASE)


class FetchError(RuntimeError):
    """A report could not be fetched (after the retries, or at once for a 404)."""


class ReportSource(Protocol):
    """Report files, oldest first; ``poll`` returns the ones not handed out before;
    ``retry`` asks for one again (a file that came truncated), True when it will be."""

    def poll(self) -> list[tuple[str, bytes]]: ...

    def retry(self, name: str) -> bool: ...


def parse_listing(html: str, prefix: str) -> list[str]:
    """The report file names a NEMWEB directory listing links to (``.zip``, ``prefix``)."""
    names = {h.rsplit("/", 1)[-1] for h in _HREF.findall(html)}
    return sorted(n for n in names if n.upper().startswith(prefix) and n.lower().endswith(".zip"))


def check_zip(data: bytes) -> None:
    """Raise ``zipfile.BadZipFile`` unless ``data`` is a complete, uncorrupted zip."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        bad = z.testzip()
        if bad is not None:
            raise zipfile.BadZipFile(f"member {bad} fails its CRC")


@dataclass
class DirectorySource:
    """Archived reports in a directory (replay): every ``prefix*`` zip or CSV, by name."""

    directory: Path
    prefix: str = "PUBLIC_"
    done: set[str] = field(default_factory=set)
    exclude: tuple[str, ...] = ()
    """Prefixes read by another source (the pre-dispatch reports beside the prices)."""

    def poll(self) -> list[tuple[str, bytes]]:
        if not self.directory.is_dir():
            raise FetchError(f"{self.directory} is not a directory")
        out = []
        for p in sorted(self.directory.iterdir()):
            if p.name in self.done or not p.name.upper().startswith(self.prefix) or \
                    p.name.upper().startswith(self.exclude):
                continue
            if p.suffix.lower() not in (".zip", ".csv"):
                continue
            out.append((p.name, p.read_bytes()))
            self.done.add(p.name)
        return out

    def retry(self, name: str) -> bool:  # noqa: ARG002 - a directory's files do not change
        """An archive is read once: a truncated file in it stays rejected."""
        return False


@dataclass
class NemwebClient:
    """Polls one NEMWEB directory; each new report is downloaded once."""

    base_url: str = DEFAULT_BASE_URL
    prefix: str = "PUBLIC_DISPATCHIS_"
    timeout_s: float = 10.0
    attempts: int = 5
    backoff_s: float = 0.5
    backoff_max_s: float = 30.0
    seed: int = 0
    sleep: Callable[[float], None] = time.sleep
    done: set[str] = field(default_factory=set)
    """Names already handed out (restored after a restart: never fetched again)."""
    failed: dict[str, str] = field(default_factory=dict)
    """Names given up, with the last reason."""
    errors: Counter = field(default_factory=Counter)
    """Every failed attempt, by kind (``http_503``, ``timeout``, ``truncated``, ...)."""
    retries: int = 0
    backfill: int | None = None
    """First poll: only the newest ``backfill`` reports (None: every one listed)."""
    min_stamp: str | None = None
    """Skip reports whose ``YYYYMMDDHHMM`` stamp is older (a restart resumes near where
    it stopped instead of downloading the whole listing again)."""

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self._polled = False
        self._refetched: Counter = Counter()

    def retry(self, name: str) -> bool:
        """Fetch ``name`` again at the next poll (it came truncated: a copy still being
        written, say), up to ``attempts`` times; then it is given up."""
        if self._refetched[name] >= self.attempts:
            self.failed[name] = "truncated every time it was fetched"
            return False
        self._refetched[name] += 1
        self.errors["truncated_report"] += 1
        self.done.discard(name)
        return True

    @property
    def directory_url(self) -> str:
        return f"{self.base_url.rstrip('/')}/{DIRECTORIES[self.prefix]}"

    def _get(self, url: str) -> bytes:
        """One GET with the announced length checked (a short body is a truncation)."""
        req = urllib.request.Request(url, headers={"User-Agent": "pricemaker-feed"})
        with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:  # noqa: S310
            data = resp.read()
            length = resp.headers.get("Content-Length")
            if length is not None and int(length) != len(data):
                raise http.client.IncompleteRead(data, int(length) - len(data))
            return data

    def _with_retries(self, url: str, what: str, check: Callable[[bytes], None] | None) -> bytes:
        last = ""
        for attempt in range(self.attempts):
            if attempt:
                self.retries += 1
                delay = min(self.backoff_max_s, self.backoff_s * 2 ** (attempt - 1))
                self.sleep(delay * (0.5 + self._rng.random()))  # jitter: no thundering herd
            try:
                data = self._get(url)
                if check is not None:
                    check(data)
                return data
            except urllib.error.HTTPError as exc:
                kind, last = f"http_{exc.code}", f"HTTP {exc.code} {exc.reason}"
                self.errors[kind] += 1
                if exc.code == 404:
                    raise FetchError(f"{what}: {last}") from exc
            except (TimeoutError, socket.timeout) as exc:
                self.errors["timeout"] += 1
                last = f"no answer in {self.timeout_s} s ({exc})"
            except http.client.IncompleteRead as exc:
                self.errors["truncated"] += 1
                last = f"truncated download ({len(exc.partial)} bytes, {exc.expected} missing)"
            except zipfile.BadZipFile as exc:
                self.errors["bad_zip"] += 1
                last = f"corrupt or truncated zip ({exc})"
            except (urllib.error.URLError, http.client.HTTPException, ConnectionError,
                    OSError) as exc:
                self.errors["connection"] += 1
                last = f"{type(exc).__name__}: {getattr(exc, 'reason', exc)}"
            log.warning("%s: attempt %d of %d failed: %s", what, attempt + 1, self.attempts, last)
        raise FetchError(f"{what}: gave up after {self.attempts} attempts: {last}")

    def poll(self) -> list[tuple[str, bytes]]:
        """New reports since the last poll; a listing that cannot be fetched gives none
        (the caller polls again later)."""
        try:
            html = self._with_retries(self.directory_url, "listing", None).decode(
                "utf-8", "replace")
        except FetchError as exc:
            log.warning("NEMWEB %s", exc)
            return []
        names = parse_listing(html, self.prefix)
        if self.min_stamp is not None:
            names = [n for n in names if _stamp(n) >= self.min_stamp]
        if not self._polled and self.backfill is not None:
            keep = names[-self.backfill:] if self.backfill else []
            self.done.update(n for n in names if n not in keep)  # skipped for good
            names = keep
        self._polled = True
        out = []
        for name in names:
            if name in self.done or name in self.failed:
                continue
            try:
                data = self._with_retries(self.directory_url + name, name, check_zip)
            except FetchError as exc:
                self.failed[name] = str(exc)
                log.warning("NEMWEB %s", exc)
                continue
            self.done.add(name)
            out.append((name, data))
        return out


def _stamp(name: str) -> str:
    """The first 12-digit ``YYYYMMDDHHMM`` token of a report name ("" when none)."""
    m = re.search(r"_(\d{12})", name)
    return m.group(1) if m else ""


def report_stream(source: ReportSource, *, poll_s: float, stop: Callable[[], bool],
                  sleep: Callable[[float], None] = time.sleep) -> Iterator[tuple[str, bytes]]:
    """Reports from ``source`` as they appear, polling every ``poll_s`` (never busy)."""
    while not stop():
        got = source.poll()
        yield from got
        if not got:
            sleep(poll_s)
