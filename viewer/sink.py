"""Rerun at the edge: where the recording goes, and batched writes of the model's rows.

``rr.log`` costs ~0.2 ms per scalar here (a bar chart ~1 ms), more than a whole interval
of the loop; rows are therefore sent as columns (``send_columns``) once per flush, and the
merit order and the battery's offer curve, bar charts, are drawn for the latest interval
of each flush only.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from gateway.messages import BandBid
from viewer.model import CurveSnapshot, OfferSnapshot, Series, Snapshot, TextRow, ViewModel
from viewer.recap import BandBidView

__all__ = ["RerunSink", "RerunTarget", "TargetError", "default_target", "merit_window",
           "offer_bars"]

log = logging.getLogger(__name__)

TargetKind = Literal["save", "spawn", "connect", "serve-web"]
APP_ID = "pricemaker"

# Short legend names (the panel's title carries the unit).
NAMES = {
    "clearing_price_aud_per_mwh": "clearing price", "price_aud_per_mwh": "battery's bid price",
    "price_forecast_aud_per_mwh": "forecast (no battery)", "demand_mw": "demand",
    "demand_forecast_mw": "demand forecast", "unserved_mw": "unserved",
    "power_mw": "bid", "dispatched_power_mw": "dispatched",
    "supervisor_bid_power_mw": "supervisor's bid", "actor_bid_power_mw": "actor's own MW",
    "shield_fired": "shield fired", "controller_failed": "no plan", "soe_mwh": "state of energy",
    "soe_min_mwh": "minimum", "soe_max_mwh": "capacity", "k": "k",
    "supervised_loss": "supervised loss", "critic_loss": "critic loss",
    "actor_loss": "actor loss", "delta": "TD error δ", "policy_version": "in use (bid)",
    "version": "published (trainer)", "intervals_without_bid": "intervals without a bid",
    "samples_missed": "view: samples missed", "samples_rejected": "view: samples rejected",
    "state_to_bid_ms": "state to bid", "battery_dispatched_mw": "battery dispatched",
    "predicted_price_aud_per_mwh": "model's predicted price",
    "trust_score_aud": "learner's advantage over its window", "points": "points learned",
    "beyond_panel_aud_per_mwh": "beyond the panel (value in Events)",
}

_COLORS = {
    "clearing_price_aud_per_mwh": (31, 119, 180), "price_aud_per_mwh": (255, 127, 14),
    "price_forecast_aud_per_mwh": (150, 150, 150), "power_mw": (255, 127, 14),
    "dispatched_power_mw": (44, 160, 44), "supervisor_bid_power_mw": (31, 119, 180),
    "actor_bid_power_mw": (148, 103, 189), "shield_fired": (214, 39, 40),
    "controller_failed": (0, 0, 0), "soe_mwh": (44, 160, 44), "soe_min_mwh": (214, 39, 40),
    "soe_max_mwh": (214, 39, 40), "policy_version": (148, 103, 189), "version": (255, 127, 14),
    "predicted_price_aud_per_mwh": (23, 190, 207), "trust_score_aud": (44, 160, 44),
    "beyond_panel_aud_per_mwh": (214, 39, 40),
}
# The version in use is a wide line under the published version's small markers: when
# they are equal (strict learning) both stay visible. So is the bid under its
# supervisor's (a model-based controller bids its supervisor's MW: the two are equal).
_WIDTH = {"policy_version": 4.0, "power_mw": 4.0}
_MARKER = {"version": 1.5}
_STATE_COLORS = {"alive": (44, 160, 44), "gone": (214, 39, 40)}


class TargetError(ValueError):
    """A ``--rerun`` target that cannot be used (the text says why)."""


@dataclass(frozen=True)
class RerunTarget:
    """Where the recording goes: a file, a viewer spawned here, a viewer elsewhere, or a
    web viewer served from here."""

    kind: TargetKind
    arg: str | None = None
    """The file (save), the viewer's URL (connect), or the web port (serve-web)."""

    @classmethod
    def parse(cls, words: list[str] | None, default_file: Path) -> RerunTarget:
        if not words:
            return default_target(default_file)
        kind, rest = words[0], words[1:]
        if kind not in ("save", "spawn", "connect", "serve-web"):
            raise TargetError(f"--rerun {kind!r}: expected save FILE, spawn, connect URL or "
                              "serve-web [PORT]")
        if kind in ("save", "connect") and len(rest) != 1:
            raise TargetError(f"--rerun {kind} takes one argument (a file or a URL)")
        if kind == "spawn" and rest:
            raise TargetError("--rerun spawn takes no argument")
        if kind == "serve-web" and len(rest) > 1:
            raise TargetError("--rerun serve-web takes at most a port")
        return cls(kind, rest[0] if rest else None)  # type: ignore[arg-type]

    def words(self) -> list[str]:
        return [self.kind, *([self.arg] if self.arg else [])]


def default_target(file: Path) -> RerunTarget:
    """A local viewer when there is a display, else a recording in the run directory."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return RerunTarget("spawn")
    return RerunTarget("save", str(file))


class RerunSink:
    """One Rerun recording fed from a :class:`ViewModel`."""

    def __init__(self, target: RerunTarget, *, recording_name: str, blueprint=None,
                 web_port: int = 9090, bind: str = "127.0.0.1",
                 battery_mw: float = 0.0) -> None:
        import rerun as rr

        self.rr = rr
        self.target = target
        self.rec = rr.RecordingStream(APP_ID, recording_id=None)
        self.rec.send_recording_name(recording_name)
        self.url: str | None = None
        self.battery_mw = battery_mw
        """The battery's largest power: the merit order is drawn around the demand this far
        and more (:func:`merit_window`)."""
        self._window: tuple[float, float] | None = None
        """The last merit order's MW window (the learned curve is cut to it)."""
        self._server = None
        """serve-web: the viewer process this sink started (stopped on close)."""
        if target.kind == "save":
            path = Path(target.arg or "recording.rrd")
            path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(path, default_blueprint=blueprint)
        elif target.kind == "connect":
            self.rec.connect_grpc(target.arg, default_blueprint=blueprint)
            self.url = target.arg
        elif target.kind == "spawn":
            # A viewer that fails to start (no display, no binary) leaves the view logging
            # into the void; the run is never affected. (Not rr.spawn: it takes no
            # address and listens on every interface.)
            from viewer.server import spawn_detached

            self.url = spawn_detached(bind)
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)
        else:  # serve-web: the rerun binary's web viewer on ``bind`` (viewer.server)
            from viewer.server import start_viewer

            port = int(target.arg) if target.arg else web_port
            self._server, self.url, self.web_url = start_viewer("serve-web", port, bind=bind)
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)
        self._styled: set[str] = set()
        self._index_cache: dict[bytes, list] = {}
        """A flush's time columns by the intervals they index (cleared each write)."""
        self.errors = 0

    # ------------------------------------------------------------------ writes
    def write(self, model: ViewModel) -> int:
        """Send what the model has buffered; returns the rows sent. A Rerun error is
        counted and the rows are dropped (the view never stops over it)."""
        rows, text, snap = model.take()
        self._index_cache = {}
        sent = 0
        for path, series in rows.items():
            try:
                self._style(path, model.kinds.get(path, "line"))
                sent += self._columns(path, series, model)
            except Exception:  # noqa: BLE001 - Rerun raises various; the view goes on
                self.errors += 1
                log.exception("view: cannot send %s", path)
        curve = model.take_curve()
        offer = model.take_offer()
        try:
            for row in text:
                self._text(row, model)
            if snap is not None:
                self._merit(snap, model)
            if curve is not None:
                self._learned(curve, model)
            if offer is not None:
                self._offer_curve(offer, model)
        except Exception:  # noqa: BLE001
            self.errors += 1
            log.exception("view: cannot send text or merit order")
        return sent

    def flush(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for Rerun to send what it holds (False: it could not:
        no viewer there, or a slow one; what it held is dropped with the recording)."""
        try:
            self.rec.flush(timeout_sec=timeout_s)
            return True
        except Exception as exc:  # noqa: BLE001 - Rerun's RuntimeError on timeout
            self.errors += 1
            log.warning("view: Rerun could not send everything in %.1f s (%s): no viewer, "
                        "or a slow one", timeout_s, exc)
            return False

    def close(self, timeout_s: float = 2.0) -> None:
        self.flush(timeout_s)
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001
            log.exception("view: disconnect failed")
        if self._server is not None:
            self._server.stop()

    # ------------------------------------------------------------------ helpers
    def _indexes(self, ids: list[int], model: ViewModel):
        # Most entities of a flush hold the same intervals (one row each per interval):
        # their two time columns are built once per flush (self._index_cache).
        seq = np.asarray(ids, dtype=np.int64)
        key = seq.tobytes()
        cols = self._index_cache.get(key)
        if cols is not None:
            return cols
        rr = self.rr
        ns = [model.time_ns(t) for t in ids]
        cols = [rr.TimeColumn("interval", sequence=seq)]
        if all(v is not None for v in ns):
            cols.append(rr.TimeColumn("nem_time",
                                      timestamp=np.asarray(ns, dtype="datetime64[ns]")))
        self._index_cache[key] = cols
        return cols

    def _columns(self, path: str, series: Series, model: ViewModel) -> int:
        if model.kinds.get(path) == "state":
            columns = self.rr.StateChange.columns(state=[str(v) for v in series.values])
        else:
            columns = self.rr.Scalars.columns(
                scalars=np.asarray(series.values, dtype=np.float64))
        self.rec.send_columns(path, indexes=self._indexes(series.ids, model), columns=columns)
        return len(series)

    def _style(self, path: str, kind: str) -> None:
        if path in self._styled:
            return
        self._styled.add(path)
        rr, name = self.rr, path.rsplit("/", 1)[-1]
        color = _COLORS.get(name)
        label = NAMES.get(name, name.replace("_", " "))
        if kind == "state":
            self.rec.log(path, rr.StateConfiguration(
                values=list(_STATE_COLORS), labels=list(_STATE_COLORS),
                colors=list(_STATE_COLORS.values())), static=True)
        elif kind == "points":
            self.rec.log(path, rr.SeriesPoints(markers="cross", marker_sizes=_MARKER.get(name, 4.0),
                                               names=label, colors=color or (214, 39, 40)),
                         static=True)
        else:
            kwargs = {"colors": color} if color else {}
            self.rec.log(path, rr.SeriesLines(names=label, widths=_WIDTH.get(name, 1.5), **kwargs),
                         static=True)

    def _at(self, interval_id: int, model: ViewModel) -> None:
        self.rec.set_time("interval", sequence=interval_id)
        ns = model.time_ns(interval_id)
        if ns is not None:
            self.rec.set_time("nem_time", timestamp=np.datetime64(ns, "ns"))

    def _text(self, row: TextRow, model: ViewModel) -> None:
        self._at(row.interval_id, model)
        self.rec.log(row.path, self.rr.TextLog(row.text, level=row.level))
        self.rec.reset_time()

    def _merit(self, snap: Snapshot, model: ViewModel) -> None:
        """The stack sorted by price (bar width = MW), the battery's offer in orange, and
        a red bar at demand as tall as the clearing price. Rerun draws a bar from its
        abscissa to abscissa + width, so each bar's abscissa is its offer's first MW.

        Only the stack around the demand is drawn (:func:`merit_window`: the MW the battery
        can move the clearing across, and some), each bar's height within the price
        panel's range: a real fleet's stack runs to thousands of MW and $/MWh, which would
        leave the battery's bar a sliver."""
        rr, m = self.rr, snap.order
        offers = [(p, q, False) for p, q in zip(m.offer_price_aud_per_mwh, m.offer_mw,
                                                strict=True) if q > 0]
        gen = m.battery_price_aud_per_mwh is not None and m.battery_power_mw > 0
        if gen:
            offers.append((float(m.battery_price_aud_per_mwh), m.battery_power_mw, True))
        offers.sort(key=lambda o: o[0])
        left = np.concatenate([[0.0], np.cumsum([q for _, q, _ in offers])[:-1]])
        width = np.asarray([q for _, q, _ in offers])
        price = np.asarray([p for p, _, _ in offers])
        mine = np.asarray([b for _, _, b in offers], dtype=bool)
        demand = m.demand_mw
        load = -m.battery_power_mw if (m.battery_price_aud_per_mwh is not None
                                       and m.battery_power_mw < 0) else 0.0
        own = (float(left[mine][0]), float(left[mine][0] + width[mine][0])) if mine.any() \
            else None
        lo_mw, hi_mw = merit_window(demand + load, float(left[-1] + width[-1]) if width.size
                                    else 0.0, self.battery_mw, own)
        self._window = (lo_mw, hi_mw)
        left, width, keep = _within(left, width, lo_mw, hi_mw)
        price, mine = np.clip(price[keep], *model.price_range), mine[keep]
        self._at(m.interval_id, model)
        self.rec.log(f"{snap.path}/offers", rr.BarChart(
            price[~mine], abscissa=left[~mine], widths=width[~mine],
            color=(120, 144, 176)))
        if gen and mine.any():
            self.rec.log(f"{snap.path}/battery", rr.BarChart(
                price[mine], abscissa=left[mine], widths=width[mine],
                color=(255, 127, 14)))
        elif load > 0:  # a charge bid sits on top of the native demand
            self.rec.log(f"{snap.path}/battery", rr.BarChart(
                np.clip([m.battery_price_aud_per_mwh], *model.price_range),
                abscissa=np.asarray([demand]), widths=np.asarray([load]),
                color=(255, 127, 14)))
            demand += load
        else:
            self.rec.log(f"{snap.path}/battery", rr.Clear(recursive=False))
        mark = (hi_mw - lo_mw) * 0.004  # a thin bar, centred on the demand
        self.rec.log(f"{snap.path}/demand", rr.BarChart(
            np.clip([m.clearing_price_aud_per_mwh], *model.price_range),
            abscissa=np.asarray([demand - mark / 2]), widths=np.asarray([mark]),
            color=(214, 39, 40)))
        self.rec.reset_time()

    def _offer_curve(self, snap: OfferSnapshot, model: ViewModel) -> None:
        """The offer curve of one interval by MW (+ sell, - buy): a bar per band at its
        price, and a thin red bar where the market dispatched it, as tall as the price
        that cleared (heights within the price panel's range)."""
        rr = self.rr
        (s_at, s_w, s_p), (b_at, b_w, b_p) = offer_bars(snap.bands)
        self._at(snap.interval_id, model)
        for name, at, w, p, colour in (("sell", s_at, s_w, s_p, (255, 127, 14)),
                                       ("buy", b_at, b_w, b_p, (31, 119, 180))):
            if at.size:
                self.rec.log(f"{snap.path}/{name}", rr.BarChart(
                    np.clip(p, *model.price_range), abscissa=at, widths=w, color=colour))
            else:
                self.rec.log(f"{snap.path}/{name}", rr.Clear(recursive=False))
        reach = max(float(np.sum(s_w)), float(np.sum(b_w)), 1.0)
        mark = 0.01 * reach
        self.rec.log(f"{snap.path}/cleared", rr.BarChart(
            np.clip([snap.clearing_price_aud_per_mwh], *model.price_range),
            abscissa=np.asarray([snap.dispatched_power_mw - mark / 2]),
            widths=np.asarray([mark]), color=(214, 39, 40)))
        self.rec.reset_time()

    def _learned(self, snap: CurveSnapshot, model: ViewModel) -> None:
        """The bidder's learned merit order as translucent green bars: each step from its
        first MW to the next step's (within the drawn window, heights within the range)."""
        c = snap.curve
        start = np.asarray(c.served_mw, dtype=float)
        if start.size == 0:
            return
        end = np.append(start[1:], max(c.served_max_mw, start[-1]))
        left, width = start, np.maximum(end - start, 1e-3)
        if self._window is not None:
            left, width, keep = _within(left, width, *self._window)
            price = np.asarray(c.price_aud_per_mwh, dtype=float)[keep]
        else:
            price = np.asarray(c.price_aud_per_mwh, dtype=float)
        if left.size == 0:
            return
        self._at(c.interval_id, model)
        self.rec.log(f"{snap.path}/bars", self.rr.BarChart(
            np.clip(price, *model.price_range), abscissa=left, widths=width,
            color=(44, 160, 44, 110)))
        self.rec.reset_time()


def offer_bars(b: BandBid | BandBidView) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray],
                            tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A band bid as bars of (abscissa MW, width MW, price): the sale's bands cheapest
    first from 0 MW rightwards, the purchase's dearest first from 0 MW leftwards (the
    order the price dispatches them in), each side cut at its maximum availability."""
    def side(price, mw, most, sign):
        price, mw = np.asarray(price, float), np.asarray(mw, float)
        order = np.argsort(price if sign > 0 else -price, kind="stable")
        price, mw = price[order], mw[order]
        end = np.minimum(np.cumsum(mw), most)
        width = np.diff(np.concatenate([[0.0], end]))
        keep = width > 0
        start = end - width
        if sign > 0:
            return start[keep], width[keep], price[keep]
        return -end[keep], width[keep], price[keep]

    return (side(b.generation_price_aud_per_mwh, b.generation_mw, b.max_generation_mw, 1),
            side(b.load_price_aud_per_mwh, b.load_mw, b.max_load_mw, -1))


def merit_window(demand_mw: float, stack_mw: float, battery_mw: float,
                 battery_bar: tuple[float, float] | None = None) -> tuple[float, float]:
    """The MW of the stack drawn: from well below the demand to well above it (four times
    the battery's MW, or a quarter of the demand, each side), within the stack, and
    always the battery's own bar (``battery_bar``: its first and last MW)."""
    half = max(4.0 * battery_mw, 0.25 * demand_mw)
    lo, hi = demand_mw - half, demand_mw + half
    if battery_bar is not None:
        lo, hi = min(lo, battery_bar[0]), max(hi, battery_bar[1])
    lo = max(0.0, lo)
    return lo, max(min(stack_mw, hi), lo + 1.0)


def _within(left: np.ndarray, width: np.ndarray, lo: float, hi: float):
    """Bars cut to ``[lo, hi]``: their abscissas, widths and which were kept."""
    right = left + width
    keep = (right > lo) & (left < hi)
    a = np.maximum(left[keep], lo)
    return a, np.minimum(right[keep], hi) - a, keep
