"""Where the batch commands' tasks run (``--executor``): a pool of spawned processes on
this machine (``local``, the default) or a Ray cluster (``ray``, ``--ray-address`` to
join one; Ray is the optional extra ``pip install -e '.[ray]'``).

A task is one grid point, seed or split: a picklable item with a ``config`` field (a
:class:`~foundation.config.ScenarioConfig`) and a module-level function of it that
returns its rows. Inputs travel by value: on Ray the dataset the configs name (the
shipped one by default) is read here once, put in the object store with its provenance
(and its pre-dispatch table, where it has one),
and written out on each worker that runs a task, so every node computes on the same
bytes (its SHA-256 is checked when it loads) and no task needs a path only this machine
has. Results come back in the items' order, identical to the local pool's (tested bit
for bit); progress is reported as tasks finish; a task that fails is reported with its
label and the others go on (:class:`TaskFailure` in its place).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import tempfile
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal, Protocol

__all__ = ["EXECUTORS", "Executor", "ExecutorError", "LocalExecutor", "Progress",
           "RayExecutor", "TaskFailure", "TasksFailed", "make_executor", "split_failures"]

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")


class ExecutorError(RuntimeError):
    """The executor cannot run (Ray not installed, no cluster at the address, an address
    without Ray)."""


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised: which one, and why."""

    label: str
    error: str
    """The exception, one line."""
    detail: str = ""
    """Its traceback."""


class TasksFailed(RuntimeError):
    """Some tasks failed; the others ran to the end (``results``: theirs, in order)."""

    def __init__(self, failures: list[TaskFailure], results: list[Any]):
        self.failures = failures
        self.results = results
        super().__init__(f"{len(failures)} task(s) failed: " + "; ".join(
            f"{f.label}: {f.error}" for f in failures))


def split_failures(results: list[Any]) -> tuple[list[Any], list[TaskFailure]]:
    """The results that came back, and the failures."""
    return ([r for r in results if not isinstance(r, TaskFailure)],
            [r for r in results if isinstance(r, TaskFailure)])


Progress = Callable[[int, int, str, "TaskFailure | None"], None]
"""Called as each task finishes: (finished, total, its label, its failure or None)."""


class Executor(Protocol):
    name: str

    def run(self, fn: Callable[[Any], Any], items: Sequence[Any], labels: Sequence[str],
            progress: Progress | None = None) -> list[Any]:
        """``fn(item)`` for every item; the results in the items' order, a
        :class:`TaskFailure` where a task raised."""
        ...


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    try:
        return fn(item)
    except Exception as exc:  # reported with the task's label; the others go on
        return TaskFailure("", f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _labelled(result: Any, label: str) -> Any:
    if isinstance(result, TaskFailure):
        return dataclasses.replace(result, label=label)
    return result


@dataclass
class LocalExecutor:
    """A pool of spawned processes on this machine (one per core by default)."""

    workers: int | None = None
    name: str = "local"

    def run(self, fn, items, labels, progress=None):
        workers = self.workers or min(len(items), os.cpu_count() or 1)
        out: list[Any] = [None] * len(items)
        with ProcessPoolExecutor(max(workers, 1), mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(_call, fn, item): i for i, item in enumerate(items)}
            for done, fut in enumerate(as_completed(futures), start=1):
                i = futures[fut]
                out[i] = _labelled(fut.result(), labels[i])
                if progress is not None:
                    progress(done, len(items), labels[i],
                             out[i] if isinstance(out[i], TaskFailure) else None)
        return out


# ------------------------------------------------------------------ Ray
@dataclass(frozen=True)
class _Dataset:
    """A dataset file and its provenance, by value."""

    name: str
    data: bytes
    provenance_name: str
    provenance: bytes
    sha256: str
    beside: tuple[tuple[str, bytes], ...] = ()
    """Files that go with it, by name: its pre-dispatch table and that table's provenance
    (``mpc.forecast: predispatch`` finds them beside the dataset)."""


def _read_dataset(path: str | None) -> _Dataset:
    from market_emulator.dataset import PROVENANCE_SUFFIX, dataset_path, predispatch_path

    p = dataset_path(path)
    prov = p.with_name(p.name + PROVENANCE_SUFFIX)
    pre = predispatch_path(path)
    try:
        data, provenance = p.read_bytes(), prov.read_bytes()
        beside = tuple((f.name, f.read_bytes()) for f in
                       (pre, pre.with_name(pre.name + PROVENANCE_SUFFIX)) if f.exists())
    except OSError as exc:
        raise ExecutorError(f"cannot read the dataset to send to the cluster: {exc}") from exc
    digest = hashlib.sha256(data)
    for name, blob in beside:  # the folder written holds them too
        digest.update(name.encode() + hashlib.sha256(blob).digest())
    return _Dataset(p.name, data, prov.name, provenance, digest.hexdigest(), beside)


_WRITTEN: dict[str, Path] = {}
"""On a worker: the datasets already written out (by SHA-256)."""


def _materialise(ds: _Dataset) -> Path:
    path = _WRITTEN.get(ds.sha256)
    if path is None or not path.exists():
        folder = Path(tempfile.mkdtemp(prefix=f"pricemaker-data-{ds.sha256[:12]}-"))
        path = folder / ds.name
        (folder / ds.provenance_name).write_bytes(ds.provenance)
        for name, blob in ds.beside:
            (folder / name).write_bytes(blob)
        path.write_bytes(ds.data)
        _WRITTEN[ds.sha256] = path
    return path


def _on_worker(fn: Callable[[Any], Any], item: Any, datasets: dict[str | None, _Dataset]) -> Any:
    """A task on a Ray worker: its config pointed at the dataset sent with it."""
    import msgspec

    cfg = item.config
    ds = datasets[cfg.data.dataset]
    local = msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, dataset=str(_materialise(ds))))
    return _call(fn, dataclasses.replace(item, config=local))


@dataclass
class RayExecutor:
    """Each task a Ray task on the cluster at ``address`` (None: a local Ray started for
    this run, and stopped after it)."""

    address: str | None = None
    name: str = "ray"

    def run(self, fn, items, labels, progress=None):
        try:
            import ray
        except ImportError as exc:
            raise ExecutorError("--executor ray needs Ray: pip install -e '.[ray]'") from exc
        started_here = not ray.is_initialized()
        if started_here:
            try:
                ray.init(address=self.address, log_to_driver=False,
                         include_dashboard=False, logging_level=logging.WARNING)
            except Exception as exc:  # ConnectionError, auth, timeouts: one clear line
                raise ExecutorError(f"cannot join the Ray cluster at {self.address or 'local'}: "
                                    f"{type(exc).__name__}: {exc}") from exc
        try:
            datasets = {key: _read_dataset(key)
                        for key in sorted({i.config.data.dataset for i in items},
                                          key=lambda k: (k is not None, k or ""))}
            ref = ray.put(datasets)
            task = ray.remote(_on_worker).options(max_retries=0)
            pending = {task.remote(fn, item, ref): i for i, item in enumerate(items)}
            out: list[Any] = [None] * len(items)
            done = 0
            waiting = list(pending)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                for r in ready:
                    i = pending[r]
                    try:
                        result = ray.get(r)
                    except Exception as exc:  # the worker died, or could not run the task
                        result = TaskFailure("", f"{type(exc).__name__}: {exc}")
                    out[i] = _labelled(result, labels[i])
                    done += 1
                    if progress is not None:
                        progress(done, len(items), labels[i],
                                 out[i] if isinstance(out[i], TaskFailure) else None)
            return out
        finally:
            if started_here:
                ray.shutdown()


def make_executor(kind: Literal["local", "ray"], *, workers: int | None = None,
                  ray_address: str | None = None) -> Executor:
    if kind == "local":
        if ray_address:
            raise ExecutorError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(ray_address)
    raise ValueError(f"unknown executor {kind!r} (known: {', '.join(EXECUTORS)})")
