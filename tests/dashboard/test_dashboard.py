"""The dashboard: a real stream of a small generated clip, watched by headless Chromium.

The clip is the fixtures' flat grey frames with two bursts of noise, which the tiny
trained model scores far above its band: the stream opens (and closes) events there.
``stream.mode=realtime`` with ``stream.pace_fps`` keeps the stream running long enough
for a browser to watch it. Browser tests need Debian's ``chromium`` and
``chromium-driver`` (.ci/run installs them).
"""
from __future__ import annotations

import http.client
import json
import shutil
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import compose_cfg, deadline
from data_fixtures import SIZE, encode_frame

pytest.importorskip("starlette", reason="the dashboard extra is not installed")
pytest.importorskip("uvicorn", reason="the dashboard extra is not installed")

from anomalyzoo.dashboard import live, server as dash_server  # noqa: E402
from anomalyzoo.dashboard.replay import (dashboard as dashboard_task, serve_directory,
                                         snapshot_of)  # noqa: E402
from anomalyzoo.tasks import run  # noqa: E402
from anomalyzoo.errors import AnomalyzooError  # noqa: E402

NOISE = (range(40, 60), range(90, 105))  # native frames of the two noise bursts
CLIP_FRAMES = 130
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
needs_browser = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver; "
           ".ci/run installs them)")


def write_clip(path: Path) -> Path:
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, SIZE)
    for i in range(CLIP_FRAMES):
        noisy = any(i in r for r in NOISE)
        writer.write(rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8) if noisy
                     else encode_frame(i % 40))
    writer.release()
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    return write_clip(tmp_path_factory.mktemp("dashboard_clip") / "clip.mp4")


class Made(list):
    """The LiveDashboards a stream made, and a gate on its frames: ``hold(n)`` makes the stream
    thread wait before it shows frame ``n``, until ``hold`` moves on. A test waits for what it
    needs while the stream is held, so a busy machine cannot let the stream run past it."""

    def __init__(self):
        super().__init__()
        self.gate = threading.Condition()
        self.hold_at = float("inf")

    def hold(self, frame: float = float("inf")) -> None:
        with self.gate:
            self.hold_at = frame
            self.gate.notify_all()

    def wait_at(self, frame: int) -> None:
        with self.gate:
            assert self.gate.wait_for(lambda: frame < self.hold_at, deadline(120)), \
                f"the stream was held at frame {frame} and never let go"


@pytest.fixture
def dashboards(monkeypatch):
    """Every LiveDashboard the stream creates (stream/task.py imports the class when it starts)."""
    made = Made()

    class Recorded(live.LiveDashboard):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

        def frame(self, step, *args, **kwargs) -> None:
            made.wait_at(step.frame)  # the stream thread: held here, before the frame is shown
            super().frame(step, *args, **kwargs)

    monkeypatch.setattr(live, "LiveDashboard", Recorded)
    yield made
    made.hold()  # a test that failed while the stream was held lets it finish
    for d in made:
        d.close()


class Stream:
    """``task=stream`` with the dashboard on, in a thread (as a person runs it, in a terminal)."""

    def __init__(self, from_run: Path, source: Path, out: Path, dashboards: list, pace_fps=30):
        self.out, self.summary, self.error = out, None, None
        cfg = compose_cfg(["task=stream", f"from_run={from_run}", f"source={source}",
                           f"run_dir={out}", "stream.console=false", "threads=1",
                           "infer.path=eager", "stream.stride=1", "stream.mode=realtime",
                           f"stream.pace_fps={pace_fps}", "stream.dashboard=true",
                           # a queue longer than the clip: a busy CI box slows the model, and
                           # realtime mode would then drop (and count) frames, which is not
                           # what these tests are about
                           f"stream.queue_size={CLIP_FRAMES + 1}",
                           "stream.dashboard_port=0"])
        self.thread = threading.Thread(target=self._run, args=(cfg,), daemon=True)
        self.thread.start()
        wait_for(lambda: dashboards or not self.thread.is_alive(), 30, "the dashboard to start")
        assert dashboards, f"the stream failed before serving: {self.error!r}"
        self.dashboard = dashboards[-1]
        self.url = self.dashboard.url

    def _run(self, cfg):
        try:
            self.summary = run(cfg)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def join(self) -> dict:
        self.thread.join(deadline(60))
        assert not self.thread.is_alive() and self.error is None, self.error
        return self.summary

    def frames_on_disk(self) -> list[dict]:
        return [json.loads(line) for line in (self.out / "stream.jsonl").read_text().splitlines()]


def wait_for(condition, timeout: float, what: str):
    """``condition()``'s first true value, polled until ``timeout`` s, scaled by how slow the
    machine is now (conftest.deadline)."""
    timeout = deadline(timeout)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def browser():
    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1280,1150", "--disable-extensions"):
        opts.add_argument(arg)
    return webdriver.Chrome(options=opts, service=webdriver.ChromeService(executable_path=DRIVER))


@pytest.fixture(scope="module")
def driver():
    """One headless Chromium for the module's browser tests (it starts in seconds on a busy
    machine, and before any stream: its start-up never uses up a clip); each test loads its
    own page and leaves it for about:blank, so no page holds a closed server's connection."""
    chrome = browser()
    yield chrome
    chrome.quit()


def points(driver) -> int:
    return driver.execute_script(
        "const d = window.dashboard; return d && d.plot ? d.plot.data[0].length : -1;")


def get(url: str, path: str, method: str = "GET", headers: dict | None = None) -> tuple[int, bytes]:
    """A raw request: the path is sent exactly as written (no client-side normalising)."""
    host, port = url.split("//")[1].rstrip("/").rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    conn.request(method, path, headers=headers or {})
    resp = conn.getresponse()
    body = resp.read()
    conn.close()
    return resp.status, body


@pytest.mark.slow
@needs_browser
def test_live_page_shows_the_stream_as_it_runs(trained_run, clip, tmp_path, dashboards, driver):
    threshold = json.loads((trained_run / "metrics.json").read_text())["threshold"]
    held = 20  # the stream waits before it shows this frame, until the page has caught up
    dashboards.hold(held)
    stream = Stream(trained_run, clip, tmp_path / "stream", dashboards)
    try:
        driver.get(stream.url)
        first = wait_for(lambda: points(driver) == held and held, 15, "the first points")
        assert points(driver) <= len(stream.frames_on_disk()) + 8  # (at most one batch ahead)
        # the chart grows while the stream runs: held again inside the first noise burst, where
        # an event is open
        dashboards.hold(NOISE[0][-5])
        wait_for(lambda: points(driver) >= first + 10, 15, "the chart to grow")
        assert points(driver) <= len(stream.frames_on_disk()) + 8
        low, high = driver.execute_script(
            "const d = window.dashboard.plot.data; return [d[2][0], d[3][0]];")
        assert low == pytest.approx(threshold["low"]) and high == pytest.approx(threshold["high"])
        # an event shows in the list while it is open, before the stream has closed it
        wait_for(lambda: driver.execute_script(
            "return document.querySelector('#event-rows tr.open') !== null;"), 20, "an open event")
        assert stream.thread.is_alive()
        dashboards.hold()  # the stream runs on to its end
        wait_for(lambda: driver.execute_script(
            "return window.dashboard.events.length > 0;"), 20, "a closed event")
        event = driver.execute_script("return window.dashboard.events[0];")
        row = driver.find_element("css selector", f"#event-rows tr[data-event='{event['event']}']")
        row.click()
        # the click re-renders the table: the row is updated in place, never rebuilt, so a click
        # landing between two updates still reaches it
        assert driver.execute_script(
            "return arguments[0].isConnected && arguments[0].classList.contains('picked');", row)
        title = driver.find_element("id", "picked-title").text
        assert f"Event {event['event']}: peak frame {event['peak_frame']}" in title
        for kind in ("input", "recon", "heat"):  # its peak frame's images loaded
            wait_for(lambda: driver.execute_script(
                f"const i = document.getElementById('picked-{kind}'); "
                f"return i.complete && i.naturalWidth > 0;"), 10, f"the event's {kind} image")
        wait_for(lambda: driver.execute_script(
            "return document.getElementById('now-input').naturalWidth > 0;"), 10, "a live thumbnail")
        fps = driver.find_element("id", "status-fps").text
        assert fps.startswith("fps") and float(fps.removeprefix("fps")) > 0
        summary = stream.join()
        n = summary["frames_scored"]
        wait_for(lambda: points(driver) == n, 10, f"all {n} points")
        wait_for(lambda: "finished" in driver.find_element("id", "conn").text, 10, "'finished'")
        driver.save_screenshot(str(tmp_path / "dashboard.png"))
        assert (tmp_path / "dashboard.png").stat().st_size > 10_000
    finally:
        driver.get("about:blank")
    assert n == len(stream.frames_on_disk()) == CLIP_FRAMES
    noisy = [e for e in json.loads(get(stream.url, "/api/snapshot")[1])["events"]
             if e["start_frame"] <= 50 <= e["end_frame"]]
    assert noisy, "the first noise burst opened an event"


@pytest.mark.slow
@needs_browser
def test_a_browser_leaving_mid_stream_costs_no_frame(trained_run, clip, tmp_path, dashboards,
                                                    driver):
    dashboards.hold(60)  # mid-stream until the browser has left and come back
    try:
        stream = Stream(trained_run, clip, tmp_path / "stream", dashboards, pace_fps=40)
        # a client that connects to the event stream and never reads it
        host, port = stream.url.split("//")[1].rstrip("/").rsplit(":", 1)
        idle = http.client.HTTPConnection(host, int(port), timeout=10)
        idle.request("GET", "/events")
        driver.get(stream.url)
        wait_for(lambda: points(driver) > 5, 15, "points")
        driver.get("about:blank")  # disconnect ...
        driver.get(stream.url)     # ... and reconnect: the page is rebuilt from a snapshot
        wait_for(lambda: points(driver) > 10, 15, "points after reconnecting")
        assert stream.thread.is_alive(), "the browser must leave while the stream runs"
    finally:
        dashboards.hold()
        driver.get("about:blank")
    summary = stream.join()
    idle.close()
    rows = stream.frames_on_disk()
    assert summary["completed"] and summary["frames_dropped"] == 0
    assert [r["frame"] for r in rows] == list(range(CLIP_FRAMES)) and summary["frames_scored"] == CLIP_FRAMES
    # the directory replays as the same points and events
    snap = snapshot_of(stream.out)
    assert snap["kind"] == "stream" and snap["points"]["frame"] == list(range(CLIP_FRAMES))
    assert snap["points"]["error"] == [r["error"] for r in rows]
    assert len(snap["events"]) == summary["events"] and snap["info"]["threshold"]["name"]


@pytest.mark.slow
@needs_browser
def test_the_live_page_shows_each_source_of_a_multi_source_stream(trained_run, clip, tmp_path,
                                                                   dashboards, driver):
    try:
        stream = Stream(trained_run, f"[{clip},{clip}]", tmp_path / "stream", dashboards,
                        pace_fps=40)
        driver.get(stream.url)
        wait_for(lambda: driver.execute_script(
            "return document.querySelectorAll('#videos button[data-source]').length;") == 2,
            15, "a button per source")
        wait_for(lambda: points(driver) > 5, 15, "source 0's points")
        driver.find_element("css selector", "#videos button[data-source='1']").click()
        assert driver.execute_script("return window.dashboard.lane;") == "1"
        wait_for(lambda: driver.execute_script(
            "const t = window.dashboard.lanes['1'].thumb; return t && t.source === 1;"), 15,
            "source 1's thumbnail")
        summary = stream.join()
        # each lane gets every frame of its own source, and the chart shows the selected one
        wait_for(lambda: driver.execute_script(
            "return Object.values(window.dashboard.lanes).map((l) => l.points.frame.length);")
            == [CLIP_FRAMES, CLIP_FRAMES], 10, "every frame of both sources")
        assert points(driver) == CLIP_FRAMES
        assert "1: " in driver.find_element("id", "status-source").text
    finally:
        driver.get("about:blank")
    assert [s["frames_scored"] for s in summary["sources"]] == [CLIP_FRAMES, CLIP_FRAMES]
    # the directory replays with one lane per source too
    snap = snapshot_of(stream.out)
    assert [len(snap["lanes"][k]["points"]["frame"]) for k in ("0", "1")] == [CLIP_FRAMES] * 2
    assert {e["source"] for e in snap["events"]} <= {"0", "1"} and snap["events"]


EVIL = ["/static/../server.py", "/static/..%2fserver.py", "/static/%2e%2e%2fserver.py",
        "/static/%2e%2e/%2e%2e/pyproject.toml", "/static//etc/passwd", "/static/%2fetc%2fpasswd",
        "/static/vendor/../../live.py", "/static/..\\server.py", "/static/app.js/../../replay.py",
        "/../../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd", "/img/event/1/..%2f..%2fserver.py",
        "/img/event/../../etc/passwd.jpg", "/img/event/1/../../../etc/passwd",
        "/img/event/-1/input.jpg", "/img/event/1/passwd.jpg", "/static/index.html/", "/etc/passwd"]


def test_only_its_own_assets_and_images_are_served_read_only(tmp_path):
    dash = live.LiveDashboard(port=0, run_dir=tmp_path)
    try:
        assert dash.url.startswith("http://127.0.0.1:")
        for path in ("/", "/static/app.js", "/static/vendor/uPlot.iife.min.js",
                     "/static/vendor/uPlot.min.css", "/static/vendor/uPlot.LICENSE.txt"):
            assert get(dash.url, path)[0] == 200, path
        secret = Path("/etc/passwd").read_bytes()[:20]
        for path in EVIL:
            status, body = get(dash.url, path)
            assert status == 404 and secret not in body and b"import" not in body, path
        for method in ("POST", "PUT", "DELETE", "PATCH"):
            for path in ("/", "/api/snapshot", "/events", "/static/app.js"):
                assert get(dash.url, path, method)[0] == 405, (method, path)
        assert "cdn" not in get(dash.url, "/")[1].decode().lower()
        # a page elsewhere that resolves its own name to 127.0.0.1 (DNS rebinding) gets nothing
        assert get(dash.url, "/api/snapshot", headers={"Host": "evil.example:8765"})[0] == 400
        port = dash.url.rstrip("/").rsplit(":", 1)[1]
        assert get(dash.url, "/", headers={"Host": f"localhost:{port}"})[0] == 200
    finally:
        dash.close()


def test_the_page_needs_no_network():
    static = Path(live.__file__).parent / "static"
    for name in ("index.html", "app.js", "style.css"):
        text = (static / name).read_text()
        assert "http://" not in text and "https://" not in text, name
    assert "MIT" in (static / "vendor" / "uPlot.LICENSE").read_text()


def test_a_lagging_browser_is_resynced_not_buffered():
    client = dash_server._Client()
    for i in range(dash_server.CLIENT_QUEUE * 3):
        client.push(f"m{i}")
    assert len(client.queue) <= dash_server.CLIENT_QUEUE and client.resync


def test_observer_calls_only_queue(tmp_path):
    """What the stream thread does per frame: append to a deque; the loop does the rest."""
    from anomalyzoo.decision.detector import Step
    from anomalyzoo.decision.events import Event

    dash = live.LiveDashboard(port=0, run_dir=tmp_path)
    try:
        img = np.full((16, 16, 3), 200, np.uint8)
        recon = np.zeros_like(img)
        asked = []

        def feed(frames):
            # EventTracker(open_frames=2, close_frames=3): frames 3-7 anomalous, event 1 open
            # from frame 4 and closed by frame 10
            for i in frames:
                label, event = int(3 <= i < 8), (1 if 4 <= i < 10 else None)
                step = Step(i, i / 25, 0.5, float(i) if label else -1.0, 0.0, label, event)
                asked.append(dash.wants_images(step))
                dash.frame(step, 1.0, img if asked[-1] else None, recon if asked[-1] else None)

        feed(range(10))
        # every rising score of the anomalous run asks for images (a candidate event peak)
        assert asked[3:8] == [True] * 5
        wait_for(lambda: not dash.inbox, 5, "the loop to drain the inbox")
        # the open event starts at its run's first anomalous frame, before it opened
        opened = json.loads(get(dash.url, "/api/snapshot")[1])["open"]
        assert (opened["event"], opened["start_frame"], opened["peak_frame"]) == (1, 3, 7)
        assert get(dash.url, "/img/event/1/input.jpg")[0] == 200  # its peak so far
        dash.event(Event(1, 3, 7, 0.12, 0.28, 7, 7.0, 5, "normal frames"))
        feed(range(10, 12))
        wait_for(lambda: not dash.inbox, 5, "the loop to drain the inbox")
        snap = json.loads(get(dash.url, "/api/snapshot")[1])
        assert snap["points"]["frame"] == list(range(12)) and snap["events"][0]["peak_frame"] == 7
        status, body = get(dash.url, "/img/event/1/heat.jpg")
        heat = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        assert status == 200 and heat.shape == (16, 16, 3)
        assert get(dash.url, "/img/event/2/input.jpg")[0] == 404
    finally:
        dash.close()


def test_heat_map_is_the_per_pixel_error():
    image = np.zeros((4, 4, 3), np.uint8)
    recon = image.copy()
    recon[0, 0] = 255
    heat = live.heat_map(image, recon)
    cold = cv2.cvtColor(cv2.applyColorMap(np.zeros((1, 1), np.uint8), cv2.COLORMAP_JET),
                        cv2.COLOR_BGR2RGB)[0, 0]
    assert (heat[1:, 1:] == cold).all() and not (heat[0, 0] == cold).all()


def test_replay_of_a_fit_run(trained_run):
    snap = snapshot_of(trained_run)
    metrics = json.loads((trained_run / "metrics.json").read_text())
    assert snap["kind"] == "run" and set(snap["videos"]) == {"test_1", "test_2"}
    assert snap["threshold"] == metrics["threshold"]
    assert set(snap["metrics"]["per_type"]) == set(metrics["per_type"]) == {"smoke", "bleeding"}
    smoke = snap["videos"]["test_1"]["spans"]
    assert [(s["type"], s["start_frame"], s["end_frame"]) for s in smoke] == [("smoke", 20, 38)]
    server = serve_directory(trained_run, port=0)
    try:
        status, body = get(server.url, "/api/snapshot")
        assert status == 200 and json.loads(body)["videos"]["test_2"]["frame"] == list(range(0, 60, 2))
        assert get(server.url, "/img/event/1/input.jpg")[0] == 404  # a fit run keeps no frames
    finally:
        server.close()


@pytest.mark.slow
@needs_browser
def test_replay_page_of_a_fit_run(trained_run, driver):
    server = serve_directory(trained_run, port=0)
    try:
        driver.get(server.url)
        wait_for(lambda: points(driver) == 30, 15, "test_1's 30 scored frames")  # 60 at stride 2
        types = [td.text for td in driver.find_elements("css selector", "#metrics tr td:first-child")]
        assert types == ["bleeding", "smoke"]
        assert driver.find_element("css selector", "#event-rows tr").text.startswith("smoke 20 38")
        driver.find_element("css selector", "#videos button[data-video='test_2']").click()
        wait_for(lambda: driver.execute_script("return window.dashboard.video;") == "test_2", 5,
                 "test_2")
        assert driver.find_element("css selector", "#event-rows tr").text.startswith("bleeding 10 30")
    finally:
        driver.get("about:blank")
        server.close()


def test_task_dashboard_names_what_is_missing(tmp_path):
    cfg = compose_cfg(["task=fit"])
    with pytest.raises(AnomalyzooError, match="run=<run or stream directory>"):
        dashboard_task(cfg)
    with pytest.raises(AnomalyzooError, match="neither a run"):
        snapshot_of(tmp_path)


def test_a_taken_port_is_one_line_naming_the_key(tmp_path):
    first = live.LiveDashboard(port=0, run_dir=tmp_path)
    try:
        port = int(first.url.rstrip("/").rsplit(":", 1)[1])
        with pytest.raises(AnomalyzooError, match="stream.dashboard_port"):
            live.LiveDashboard(port=port, run_dir=tmp_path)
    finally:
        first.close()


def test_replay_without_the_extra_names_it(trained_run, monkeypatch):
    monkeypatch.setitem(sys.modules, "anomalyzoo.dashboard.server", None)  # as if not installed
    with pytest.raises(AnomalyzooError, match=r"anomalyzoo\[dashboard\]"):
        serve_directory(trained_run, port=0)


@pytest.mark.slow
@needs_browser
def test_type_names_from_a_shared_run_are_shown_as_text_never_markup(trained_run, tmp_path,
                                                                      driver):
    """A crafted anomaly type name (it comes from anomalies.csv via metrics.json) cannot run
    script in the page: the per-type table is built from text nodes."""
    shared = Path(shutil.copytree(trained_run, tmp_path / "shared"))
    crafted = '<img src=x onerror="window.pwned=1">'
    metrics = json.loads((shared / "metrics.json").read_text())
    metrics["per_type"][crafted] = metrics["per_type"]["smoke"]
    (shared / "metrics.json").write_text(json.dumps(metrics))
    server = serve_directory(shared, port=0)
    try:
        driver.get(server.url)
        wait_for(lambda: points(driver) == 30, 15, "test_1's 30 scored frames")
        types = [td.text for td in driver.find_elements("css selector", "#metrics tr td:first-child")]
        assert crafted in types
        assert not driver.find_elements("css selector", "#metrics img")
        assert driver.execute_script("return window.pwned === undefined;")
    finally:
        driver.get("about:blank")
        server.close()


@pytest.mark.slow
@needs_browser
def test_a_video_name_with_a_quote_still_renders_its_event_table(trained_run, tmp_path, driver):
    """The event rows are keyed by the video's name, which comes from the run's scores.csv: a
    quote in it once broke the row lookup's selector, and the table stopped rendering."""
    shared = Path(shutil.copytree(trained_run, tmp_path / "shared"))
    quoted = 'te"st_1\']'
    scores = shared / "scores.csv"
    scores.write_text(scores.read_text().replace("test_1,", f'"{quoted.replace(chr(34), 2 * chr(34))}",'))
    assert quoted in snapshot_of(shared)["videos"]  # the crafted name reaches the page
    server = serve_directory(shared, port=0)
    try:
        driver.get(server.url)
        wait_for(lambda: points(driver) == 30, 15, "the quoted video's 30 scored frames")
        assert driver.execute_script("return window.dashboard.video;") == quoted
        assert driver.find_element("css selector", "#event-rows tr").text.startswith("smoke 20 38")
        driver.find_element("css selector", "#videos button[data-video='test_2']").click()
        wait_for(lambda: driver.execute_script("return window.dashboard.video;") == "test_2",
                 5, "test_2")
        assert driver.find_element("css selector", "#event-rows tr").text.startswith("bleeding 10 30")
    finally:
        driver.get("about:blank")
        server.close()
