"""Reader for AEMO's MMS "C/I/D" CSV reports (NEMWEB), zipped or not.

An MMS report is a CSV file whose first field tells the row kind:

- ``C`` comment rows: the report header (``C,NEMP.WORLD,PRICES,AEMO,PUBLIC,...``) and
  the footer ``C,"END OF REPORT",<number of lines in the file>``;
- ``I`` rows: a table header ``I,<table>,<sub-table>,<version>,<column>,...``;
- ``D`` rows: data for the table of the same ``<table>,<sub-table>,<version>``.

One report can hold several tables, and several versions of one table, each with its
own ``I`` row (PUBLIC_PRICES holds DREGION v2 and v3 with the same intervals). Columns
are always selected by name, never by position, because AEMO adds columns between
versions.

A row that does not fit its header is not silently dropped: it is recorded as a
:class:`RowProblem` with its line number and reason; ``strict=True`` raises instead.
"""

from __future__ import annotations

import csv
import io
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "MmsFormatError",
    "MmsReport",
    "MmsTable",
    "RowProblem",
    "read_report",
    "read_reports",
    "reports_from_bytes",
]


class MmsFormatError(ValueError):
    """A report that is not a well-formed MMS C/I/D file (or is truncated)."""


@dataclass(frozen=True)
class RowProblem:
    """A row rejected while reading, with where it was and why."""

    source: str
    line: int
    reason: str


@dataclass
class MmsTable:
    """One version of one table of a report: its columns and its data rows (as text)."""

    name: str
    """Table name as in the ``I`` row, e.g. ``DREGION`` or ``DISPATCH``."""
    sub_name: str
    """Sub-table name, e.g. ``PRICE`` for ``DISPATCH,PRICE``; empty for ``DREGION``."""
    version: int
    columns: tuple[str, ...]
    rows: list[tuple[str, ...]] = field(default_factory=list)
    first_line: int = 0
    """Line number (1-based) of this table's ``I`` row in its source file."""
    lines: list[int] = field(default_factory=list)
    """The line number (1-based) of each row in ``rows``: exact, whatever was rejected
    or interleaved before it."""

    @property
    def key(self) -> str:
        """``NAME.SUB`` (or ``NAME`` when there is no sub-table)."""
        return f"{self.name}.{self.sub_name}" if self.sub_name else self.name

    def column(self, name: str) -> list[str]:
        """The values of one column, selected by name."""
        try:
            i = self.columns.index(name)
        except ValueError:
            raise KeyError(
                f"table {self.key} v{self.version} has no column {name!r} "
                f"(columns: {', '.join(self.columns)})"
            ) from None
        return [row[i] for row in self.rows]

    def has_column(self, name: str) -> bool:
        return name in self.columns


@dataclass
class MmsReport:
    """All tables of one report file, in the order their ``I`` rows appear."""

    source: str
    header: tuple[str, ...]
    tables: list[MmsTable]
    problems: list[RowProblem]
    footer_line_count: int | None
    """The line count the footer declares (None when the footer is missing)."""
    line_count: int = 0
    """Lines the file holds."""

    @property
    def complete(self) -> bool:
        """The file ends with its ``END OF REPORT`` footer and holds the lines it
        declares: a file cut short (a partial download, a copy interrupted) is not."""
        return self.footer_line_count is not None and self.footer_line_count == self.line_count

    @property
    def cut(self) -> str:
        """How a file that is not :attr:`complete` was cut short ("" for a whole one)."""
        if self.complete:
            return ""
        return ('no "END OF REPORT" footer' if self.footer_line_count is None else
                f"its footer declares {self.footer_line_count} lines, it has "
                f"{self.line_count}")

    def versions(self, key: str) -> list[MmsTable]:
        """Every version of the table ``key`` (``NAME`` or ``NAME.SUB``), oldest first."""
        found = [t for t in self.tables if t.key == key.upper()]
        return sorted(found, key=lambda t: t.version)

    def table(self, key: str, version: int | None = None) -> MmsTable:
        """One table by key; the newest version unless ``version`` is given."""
        found = self.versions(key)
        if version is not None:
            found = [t for t in found if t.version == version]
        if not found:
            have = sorted({f"{t.key} v{t.version}" for t in self.tables})
            want = key if version is None else f"{key} v{version}"
            raise KeyError(f"{self.source}: no table {want} (has: {', '.join(have)})")
        return found[-1]


def _parse_lines(text: str, source: str, strict: bool) -> MmsReport:
    header: tuple[str, ...] = ()
    tables: list[MmsTable] = []
    current: dict[tuple[str, str, int], MmsTable] = {}
    problems: list[RowProblem] = []
    footer: int | None = None
    n_lines = 0

    def problem(line: int, reason: str) -> None:
        if strict:
            raise MmsFormatError(f"{source} line {line}: {reason}")
        problems.append(RowProblem(source, line, reason))

    for line_no, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1):
        n_lines = line_no
        if not row:
            problem(line_no, "empty line")
            continue
        kind = row[0]
        if kind == "C":
            if len(row) >= 3 and row[1] == "END OF REPORT":
                try:
                    footer = int(row[2])
                except ValueError:
                    problem(line_no, f"footer line count {row[2]!r} is not an integer")
            elif line_no == 1:
                header = tuple(row)
            continue
        if len(row) < 4:
            problem(line_no, f"{kind!r} row with {len(row)} fields, expected at least 4")
            continue
        try:
            version = int(row[3])
        except ValueError:
            problem(line_no, f"table version {row[3]!r} is not an integer")
            continue
        key = (row[1].upper(), row[2].upper(), version)
        if kind == "I":
            table = MmsTable(
                name=key[0], sub_name=key[1], version=version,
                columns=tuple(c.strip().upper() for c in row[4:]), first_line=line_no,
            )
            tables.append(table)
            current[key] = table
        elif kind == "D":
            table = current.get(key)
            if table is None:
                problem(line_no, f"D row for {row[1]},{row[2]},{row[3]} before its I row")
                continue
            values = tuple(row[4:])
            if len(values) != len(table.columns):
                problem(
                    line_no,
                    f"{table.key} v{version} row has {len(values)} values, "
                    f"header has {len(table.columns)} columns",
                )
                continue
            table.rows.append(values)
            table.lines.append(line_no)
        else:
            problem(line_no, f"unknown row kind {kind!r}")

    if footer is None:
        problem(n_lines, 'no "END OF REPORT" footer: the file is truncated or not an MMS report')
    elif footer != n_lines:
        problem(n_lines, f"footer declares {footer} lines, the file has {n_lines}: truncated or altered")
    if not header and not tables:
        raise MmsFormatError(f"{source}: not an MMS C/I/D report (no C header, no I row)")
    return MmsReport(source, header, tables, problems, footer, n_lines)


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        # AEMO reports are ASCII; latin-1 keeps a stray byte readable rather than fatal.
        return data.decode("latin-1")


def _zip_reports(archive: str | Path | io.BytesIO, name: str, label: str,
                 strict: bool) -> Iterator[MmsReport]:
    """Each CSV member of a zip (a file or bytes); ``name`` names the sources, ``label``
    the zip in errors."""
    try:
        with zipfile.ZipFile(archive) as z:
            members = [m for m in z.namelist() if m.lower().endswith(".csv")]
            if not members:
                raise MmsFormatError(f"{label}: zip holds no .csv report")
            for member in members:
                yield _parse_lines(_decode(z.read(member)), f"{name}:{member}", strict)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        raise MmsFormatError(f"{label}: unreadable zip ({exc})") from exc


def read_reports(path: str | Path, *, strict: bool = False) -> Iterator[MmsReport]:
    """Yield one :class:`MmsReport` per CSV in ``path`` (a ``.zip`` or a ``.csv`` file).

    A damaged zip raises :class:`MmsFormatError` naming the file.
    """
    path = Path(path)
    if path.suffix.lower() == ".zip":
        yield from _zip_reports(path, path.name, str(path), strict)
    else:
        yield _parse_lines(_decode(path.read_bytes()), path.name, strict)


def reports_from_bytes(name: str, data: bytes, *, strict: bool = False) -> list[MmsReport]:
    """The reports in a downloaded file (a zip of CSVs, or one CSV), by its name."""
    if name.lower().endswith(".zip"):
        return list(_zip_reports(io.BytesIO(data), name, name, strict))
    return [_parse_lines(_decode(data), name, strict)]


def read_report(path: str | Path, *, strict: bool = False) -> MmsReport:
    """The single report in ``path``; an error if the zip holds several."""
    reports = list(read_reports(path, strict=strict))
    if len(reports) != 1:
        raise MmsFormatError(f"{path}: expected one report, found {len(reports)}")
    return reports[0]
