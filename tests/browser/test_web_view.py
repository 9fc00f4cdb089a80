"""The live view as a person sees it: a short run's recording served in Rerun's web viewer,
opened in a real headless Chromium (Debian's, driven by Playwright; WebGL on SwiftShader).

What a program can check, it checks: the page runs without errors of its own (the viewer
fetching its examples from the internet, closed here, is not one), the viewer holds every
entity of the recording with every row (read back from the viewer's own store through its
page API), the merit order's first bar starts at 0 MW, and a curve's offer-curve bars
sit on their side of 0 MW. Screenshots of the whole dashboard, of the merit order and of
the offer curve go to ``runs/browser/`` for a person to look at.

``make test-browser`` installs what this needs (Debian's chromium, Playwright from PyPI)."""

from __future__ import annotations

import base64
import shutil
import signal
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from gateway.session import free_tcp_port
from viewer.server import rerun_binary
from foundation.processes import start as start_child
from tests.conftest import REPO
from tests.services.helpers import serves_http, start, wait_for, write_config
from viewer.readback import read_recording

pytestmark = pytest.mark.browser

SHOTS = REPO / "runs" / "browser"
VIEWPORT = {"width": 1800, "height": 1100}
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run", "--disable-quic"]
MERIT = "pm/market/emulated/merit_order/offers"


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert path, "no chromium on this machine: `make test-browser` installs Debian's"
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> Path:
    """Ten days of the paper's scenario: the MPC, the paper's learner (k starts rising at
    interval 400) and the residual learner (its supervisor learning the stack), recorded
    by the live view as ``pricemaker run`` does."""
    tmp = tmp_path_factory.mktemp("browser-run")
    cfg = write_config(tmp, end="2018-06-12T00:00:00")
    run = start("run", tmp, "run", "--config", str(cfg), "--controllers", "mpc",
                "supervised_ac", "residual_ac", "--out", str(tmp / "o"), "--no-figures",
                "--no-report", "--rerun", "save", str(tmp / "view.rrd"))
    assert run.wait(400) == 0, run.output()[-3000:]
    return tmp


def _history_week(tmp: Path, controllers: tuple[str, ...], **mpc: object) -> Path:
    """A week of the history-anchored market on SA1's real 2018 prices, the week of the
    8,823.81 $/MWh interval (9 July 12:30), recorded as ``pricemaker run`` does."""
    import msgspec

    from foundation.config import load_config

    cfg = msgspec.to_builtins(load_config(REPO / "configs" / "history.yaml"),
                              builtin_types=(datetime,))
    cfg["name"] = "history-week"
    cfg["data"]["start"] = datetime(2018, 7, 6, 0, 0)
    cfg["data"]["end"] = datetime(2018, 7, 13, 0, 0)
    cfg["mpc"]["forecast"] = "seasonal_day"  # (the learned forecaster needs weeks of past)
    cfg["mpc"].update(mpc)
    path = tmp / "history-week.yaml"
    path.write_bytes(msgspec.yaml.encode(cfg))
    run = start("run", tmp, "run", "--config", str(path), "--controllers", *controllers,
                "--out", str(tmp / "o"), "--no-figures", "--no-report",
                "--rerun", "save",
                # (one recording per loop: view-<controller>.rrd, as with several)
                str(tmp / ("view.rrd" if len(controllers) > 1 else f"view-{controllers[0]}.rrd")))
    assert run.wait(600) == 0, run.output()[-3000:]
    return tmp


@pytest.fixture(scope="module")
def history_week(tmp_path_factory) -> Path:
    """The exact price-maker MPC (it learns no policy) and the residual learner on it."""
    return _history_week(tmp_path_factory.mktemp("browser-history"),
                         ("mpc_dp_learned", "residual_ac"))


@pytest.fixture(scope="module")
def curve_week(tmp_path_factory) -> Path:
    """The exact MPC offering a curve at the value of stored energy (the offer-curve
    panel)."""
    return _history_week(tmp_path_factory.mktemp("browser-curve"), ("mpc_dp_learned",),
                         bids="curve")


@pytest.fixture(params=["supervised_ac", "residual_ac", "history-mpc_dp_learned",
                        "history-residual_ac", "curve-mpc_dp_learned"])
def recording(request, recordings, history_week, curve_week) -> Path:
    if request.param.startswith("history-"):
        return history_week / f"view-{request.param.removeprefix('history-')}.rrd"
    if request.param.startswith("curve-"):
        return curve_week / f"view-{request.param.removeprefix('curve-')}.rrd"
    return recordings / f"view-{request.param}.rrd"


@pytest.fixture
def served(recording):
    """The recording in Rerun's web viewer on loopback; the page's address."""
    web, grpc = free_tcp_port(), free_tcp_port()
    viewer = start_child("viewer", [str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1",
                                    "--port", str(grpc), "--web-viewer-port", str(web),
                                    str(recording)])
    try:
        wait_for(lambda: serves_http(web), 60, "the web viewer")
        yield f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    finally:
        viewer.stop(5.0)


class Page:
    """One Chromium page on the viewer, with what went wrong in it."""

    def __init__(self, browser, url: str):
        self.page = browser.new_page(viewport=VIEWPORT)
        self.errors: list[str] = []
        self.failed: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.on("console", lambda m: self.errors.append(m.text)
                     if m.type == "error" else None)
        self.page.on("requestfailed", lambda r: self.failed.append(r.url))
        self.page.goto(url)
        self.page.wait_for_function("window._handle !== undefined", timeout=120_000)

    def store(self, path: Path) -> Path:
        """The viewer's own store, as the page's API exports it, into ``path``."""
        data = self.page.evaluate("""() => {
            const a = window._handle.save_recording(); let s = '';
            for (let i = 0; i < a.length; i += 8192)
                s += String.fromCharCode.apply(null, a.subarray(i, i + 8192));
            return btoa(s); }""")
        path.write_bytes(base64.b64decode(data))
        return path

    def loaded(self, timeout_s: float = 180.0) -> int:
        """Wait until the viewer's store stops growing (the recording is in); its size."""
        last, deadline = -1, time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                n = int(self.page.evaluate("() => window._handle.save_recording().length"))
            except Exception:  # noqa: BLE001 - "No active recording" while it connects
                n = 0
            if n > 0 and n == last:
                return n
            last = n
            time.sleep(3.0)
        raise AssertionError("the viewer's store kept growing (or stayed empty)")

    def own_errors(self) -> list[str]:
        """Errors that are not the viewer failing to reach the internet (closed here)."""
        external = [u for u in self.failed if not u.startswith(("http://127.0.0.1",
                                                                 "http://localhost"))]
        network = ("Failed to load resource: net::ERR_NAME_NOT_RESOLVED",
                   "TypeError: Failed to fetch")
        return [e for e in self.errors if not (external and e.startswith(network))]


def test_the_web_viewer_shows_the_recording(served, recording, tmp_path) -> None:
    from playwright.sync_api import sync_playwright

    SHOTS.mkdir(parents=True, exist_ok=True)
    expected = read_recording(recording)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=_chromium(), headless=True,
                                    args=CHROMIUM_ARGS)
        try:
            page = Page(browser, served)
            # Loaded when the viewer's own store holds every row of the file (a store that
            # merely stopped growing for a while can be one the page is still filling on
            # a loaded machine: seen once).
            deadline = time.monotonic() + 300.0
            while True:
                page.loaded()
                seen = read_recording(page.store(tmp_path / "viewer-store.rrd"))
                if seen.rows == expected.rows or time.monotonic() > deadline:
                    break
                time.sleep(3.0)
            time.sleep(5.0)  # let the software rasteriser draw the last frame
            label = recording.stem.removeprefix("view-")
            if recording.parent.name.startswith("browser-history"):
                label = f"history-{label}"
            elif recording.parent.name.startswith("browser-curve"):
                label = f"curve-{label}"
            page.page.screenshot(path=SHOTS / f"dashboard-{label}.png")
            # The merit order is the top-right panel of the layout's first row.
            page.page.screenshot(path=SHOTS / f"merit_order-{label}.png",
                                 clip={"x": 1200, "y": 35, "width": 600, "height": 265})
            if label.startswith("curve-"):  # the offer curve: the second row's right panel
                page.page.screenshot(path=SHOTS / f"offer_curve-{label}.png",
                                     clip={"x": 1350, "y": 382, "width": 450, "height": 338})
            assert not page.page.evaluate("() => window._handle.has_panicked()")
            assert not page.own_errors(), page.own_errors()
        finally:
            browser.close()
    # Every entity of the recording is in the viewer, with every row.
    assert len(expected.rows) > (25 if label.endswith("-mpc_dp_learned") else 40)
    missing = {e: n for e, n in expected.rows.items() if seen.rows.get(e) != n}
    assert not missing, missing
    # The merit order's bars start where their offers start, each next one where the one
    # before ends (the battery's offer, when it sells, in between), from the left of the
    # window drawn around the demand; every height within the price panel's range.
    offers = seen.bars[MERIT][-1]
    assert offers["abscissa"][0] >= 0.0
    assert ((-100.0 <= offers["values"]) & (offers["values"] <= 500.0)).all()
    ends = offers["abscissa"] + offers["widths"]
    gaps = offers["abscissa"][1:] - ends[:-1]
    holes = np.flatnonzero(np.abs(gaps) > 1e-3 * ends[-1])
    if holes.size:  # the battery sold in that interval: its bar fills the one hole
        assert holes.size == 1
        sold = [b for b in seen.bars[MERIT.replace("offers", "battery")]
                if b["interval"] == offers["interval"]][-1]
        np.testing.assert_allclose([sold["abscissa"][0], sold["widths"][0]],
                                   [ends[holes[0]], gaps[holes[0]]], rtol=1e-6)
    demand = [b for b in seen.bars[MERIT.replace("offers", "demand")]
              if b["interval"] == offers["interval"]][-1]
    assert offers["abscissa"][0] <= demand["abscissa"][0] <= ends[-1]
    assert (SHOTS / f"dashboard-{label}.png").stat().st_size > 50_000
    spikes = "pm/market/emulated/clearing/beyond_panel_aud_per_mwh"
    if label.startswith("curve-"):  # the offer curve: sales from 0 MW right, purchases left
        curve = "pm/market/emulated/bid/battery/offer_curve"
        assert seen.rows[f"{curve}/cleared"] == expected.rows[f"{curve}/cleared"] >= 1
        for side, sign in (("sell", 1.0), ("buy", -1.0)):
            for bars in seen.bars.get(f"{curve}/{side}", []):
                left, right = bars["abscissa"], bars["abscissa"] + bars["widths"]
                assert (sign * np.where(sign > 0, left, right) >= -1e-3).all(), side
                assert ((-100.0 <= bars["values"]) & (bars["values"] <= 500.0)).all()
        assert seen.bars.get(f"{curve}/sell") or seen.bars.get(f"{curve}/buy")
    if label.startswith(("history-", "curve-")):  # the week of 9 July 2018: spikes marked
        assert seen.rows[spikes] == expected.rows[spikes] >= 3
        assert max(seen.scalars[spikes]) == 500.0
    supervisor = ("pm/market/emulated/dispatch/battery/cumulative_revenue_aud/"
                  "supervisor_mpc_dp_learned")
    if label.endswith("residual_ac"):  # its supervisor's revenue beside its own
        assert seen.rows[supervisor] == expected.rows[supervisor] > 300
    if label.endswith("residual_ac") and not label.startswith("history-"):
        # its supervisor's learned stack came through too
        assert seen.bars["pm/agent/battery/response/bars"]
        assert seen.rows["pm/market/emulated/bid/battery/trust_score_aud"] == \
            expected.rows["pm/market/emulated/bid/battery/trust_score_aud"] > 400


def test_a_live_run_in_the_browser(tmp_path) -> None:
    """``pricemaker run --rerun serve-web`` live: the page fills as the run goes, on the
    interval timeline, and Ctrl-C after the run stops the viewer."""
    from playwright.sync_api import sync_playwright

    SHOTS.mkdir(parents=True, exist_ok=True)
    # Real time, ~0.2 s an interval: about 40 s for the 193 intervals.
    cfg = write_config(tmp_path, end="2018-06-06T00:00:00",
                       clock={"mode": "realtime", "speed": 9000.0})
    web = free_tcp_port()
    run = start("run", tmp_path, "run", "--config", str(cfg), "--controllers", "mpc",
                "--out", str(tmp_path / "o"), "--no-figures", "--no-report",
                "--rerun", "serve-web", str(web))
    try:
        url = wait_for(lambda: next((line.split("web viewer at ", 1)[1].strip()
                                     for line in run.output().splitlines()
                                     if "web viewer at http" in line), None), 60, "the address")
        wait_for(lambda: serves_http(web), 60, "the web viewer")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=_chromium(), headless=True,
                                        args=CHROMIUM_ARGS)
            try:
                page = Page(browser, url)
                wait_for(lambda: "bidder battery is alive" in run.output(), 60, "the loop")
                time.sleep(15.0)
                early = read_recording(page.store(tmp_path / "early.rrd"))
                page.page.screenshot(path=SHOTS / "live.png")
                wait_for(lambda: "the viewer stays up" in run.output(), 180, "the run's end")
                page.loaded()
                late = read_recording(page.store(tmp_path / "late.rrd"))
                assert not page.own_errors(), page.own_errors()
            finally:
                browser.close()
        price = "pm/market/emulated/clearing/clearing_price_aud_per_mwh"
        assert 0 < early.rows.get(price, 0) < late.rows[price] == 193
    finally:
        run.popen.send_signal(signal.SIGINT)
        assert run.wait(60) == 130
        assert not serves_http(web)
