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
    market_time: dict[str, np.ndarray] = field(default_factory=dict)
    blueprints: int = 0
    timelines: set[str] = field(default_factory=set)


def read_recording(path: str | Path) -> Recording:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out = Recording(blueprints=len(reader.blueprints()))
    ids: dict[str, list] = defaultdict(list)
    vals: dict[str, list] = defaultdict(list)
    times: dict[str, list] = defaultdict(list)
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
        if "market_time" in names:
            times[entity].extend(batch.column("market_time").cast("int64").to_pylist())
        if "Scalars:scalars" in names:
            vals[entity].extend(v[0] if v else np.nan
                                for v in batch.column("Scalars:scalars").to_pylist())
    for entity, t in ids.items():
        order = np.argsort(np.asarray(t), kind="stable")
        out.rows[entity] = len(t)
        out.intervals[entity] = np.asarray(t)[order]
        if entity in vals and len(vals[entity]) == len(t):
            out.scalars[entity] = np.asarray(vals[entity], dtype=float)[order]
        if entity in times and len(times[entity]) == len(t):
            out.market_time[entity] = np.asarray(times[entity])[order]
    return out
