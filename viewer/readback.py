"""A recording read back with Rerun's own reader: what the recording test and the
benchmark check (rows per entity, the values of a scalar series)."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Recording", "read_recording"]


@dataclass
class Recording:
    rows: dict[str, int] = field(default_factory=dict)
    """Temporal rows per entity path (leading ``/`` dropped; static data not counted)."""
    intervals: dict[str, np.ndarray] = field(default_factory=dict)
    """The ``interval`` timeline of each entity's rows, sorted."""
    scalars: dict[str, np.ndarray] = field(default_factory=dict)
    """Scalar entities: the value of each row, in the order of ``intervals``."""
    nem_time: dict[str, np.ndarray] = field(default_factory=dict)
    """The ``nem_time`` timeline of each entity's rows (ns), in the order of ``intervals``."""
    states: dict[str, list[str]] = field(default_factory=dict)
    """State entities (liveliness): the state of each row, in the order of ``intervals``."""
    bars: dict[str, list[dict[str, np.ndarray]]] = field(default_factory=dict)
    """Bar charts: per row, its ``abscissa``, ``widths``, ``values`` and ``interval``."""
    blueprints: int = 0
    timelines: set[str] = field(default_factory=set)


def read_recording(path: str | Path) -> Recording:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out = Recording(blueprints=len(reader.blueprints()))
    ids: dict[str, list] = defaultdict(list)
    vals: dict[str, list] = defaultdict(list)
    times: dict[str, list] = defaultdict(list)
    states: dict[str, list] = defaultdict(list)
    for chunk in reader.store().stream().to_chunks():
        if chunk.is_static:
            continue
        entity = chunk.entity_path.lstrip("/")
        out.timelines.update(chunk.timeline_names)
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "interval" not in names:
            continue
        ids[entity].extend(batch.column("interval").to_pylist())
        if "nem_time" in names:
            times[entity].extend(batch.column("nem_time").cast("int64").to_pylist())
        if "Scalars:scalars" in names:
            vals[entity].extend(v[0] if v else np.nan
                                for v in batch.column("Scalars:scalars").to_pylist())
        if "StateChange:state" in names:
            states[entity].extend(v[0] if v else None
                                  for v in batch.column("StateChange:state").to_pylist())
        if "BarChart:abscissa" in names:
            cols = ["interval", *(n for n in names if n.startswith("BarChart:"))]
            for row in batch.select(cols).to_pylist():
                bar = {k.split(":", 1)[1]: _tensor(v) for k, v in row.items()
                       if v and k != "interval"}
                out.bars.setdefault(entity, []).append({**bar, "interval": row["interval"]})
    for entity, t in ids.items():
        order = np.argsort(np.asarray(t), kind="stable")
        out.rows[entity] = len(t)
        out.intervals[entity] = np.asarray(t)[order]
        if entity in vals and len(vals[entity]) == len(t):
            out.scalars[entity] = np.asarray(vals[entity], dtype=float)[order]
        if entity in times and len(times[entity]) == len(t):
            out.nem_time[entity] = np.asarray(times[entity])[order]
        if entity in states and len(states[entity]) == len(t):
            out.states[entity] = [states[entity][i] for i in order]
    return out


def _tensor(cell: list) -> np.ndarray:
    """A BarChart component cell (a tensor, or a list of floats) as a flat array."""
    v = cell[0] if isinstance(cell, list) and len(cell) == 1 else cell
    if isinstance(v, dict):  # TensorData: {"shape": ..., "buffer": ...}
        buf = v.get("buffer")
        if isinstance(buf, dict):
            buf = next(iter(buf.values()))
        return np.asarray(buf, dtype=float).ravel()
    return np.asarray(v, dtype=float).ravel()
