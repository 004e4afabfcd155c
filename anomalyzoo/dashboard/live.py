"""``stream.dashboard=true``: the live page, fed by the stream's observer calls.

The stream thread only appends references to a deque (an atomic, lock-free append
under the GIL): no encoding, no I/O, no waiting on a browser. The server's event loop
drains that deque every tick into the page's state (``LiveBoard``) and encodes at most
one thumbnail per tick. Thumbnails are asked for at most ``THUMBS_PER_S`` times a
second, plus every new peak of an anomalous run, so that a clicked event can show its
peak frame's input and reconstruction.

What is shown beside the input is the stream's ``view`` (its ``started`` info): an
autoencoder's reconstruction and the |input - recon| heat map; a FrameScorer's anomaly
map as a heat map (the stream hands it over grey, scaled so that full heat is the
threshold: deploy/predictor.MapView); or, for a FrameScorer without one, nothing.
"""
from __future__ import annotations

import base64
import time
from collections import OrderedDict, deque
from pathlib import Path

import cv2
import numpy as np

from anomalyzoo.dashboard.server import Server, jsonable
from anomalyzoo.runs.stream_files import EVENT_FIELDS, FRAME_KINDS

THUMBS_PER_S = 5.0
MAX_POINTS = 200_000      # the last points the page keeps: 4.4 h of a camera at 12.5 scored fps
MAX_EVENT_IMAGES = 500    # events whose peak frames stay clickable
HEAT_GAIN = 4.0           # heat map colour scale: full red at |input - recon| = 64/255
POINT_FIELDS = tuple(FRAME_KINDS)  # a point is a stream.jsonl record, live or replayed


def heat_map(image: np.ndarray, recon: np.ndarray) -> np.ndarray:
    """Per-pixel |input - recon| (mean over channels) as a JET colour map, RGB uint8."""
    diff = np.abs(image.astype(np.int16) - recon.astype(np.int16)).mean(axis=2)
    grey = np.clip(diff * HEAT_GAIN, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)


def jpeg(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def colour_map(grey: np.ndarray) -> np.ndarray:
    """uint8 ``[S, S]`` (255: the threshold) as the JET colour map, RGB uint8."""
    return cv2.cvtColor(cv2.applyColorMap(np.ascontiguousarray(grey), cv2.COLORMAP_JET),
                        cv2.COLOR_BGR2RGB)


RECONSTRUCTION, ANOMALY_MAP = "reconstruction", "anomaly_map"  # the stream's views


def triptych(image: np.ndarray, second: np.ndarray, view: str | None = RECONSTRUCTION
             ) -> dict[str, bytes]:
    """The images of one frame for ``view``: input, reconstruction and |input - recon| heat;
    input and the anomaly map's heat (``second`` is the map, grey); or the input alone."""
    if view == RECONSTRUCTION:
        return {"input": jpeg(image), "recon": jpeg(second), "heat": jpeg(heat_map(image, second))}
    if view == ANOMALY_MAP:
        return {"input": jpeg(image), "heat": jpeg(colour_map(second[..., 0]))}
    return {"input": jpeg(image)}


def data_url(body: bytes) -> str:
    return "data:image/jpeg;base64," + base64.b64encode(body).decode("ascii")


def event_row(event) -> dict:
    """A closed event (decision/events.Event) as the page's row; a multi-source stream's
    says its source (an index, or "joint")."""
    row = dict(zip(EVENT_FIELDS, event.row()))
    row["duration_s"] = round(event.end_time - event.start_time, 4)
    if event.source is not None:
        row["source"] = event.source
    return row


class Lane:
    """What the page shows of one source: its points, its open event, its latest thumbnail."""

    def __init__(self):
        self.points = {f: deque(maxlen=MAX_POINTS) for f in POINT_FIELDS}
        self.open: dict | None = None
        self.run: dict | None = None  # start and peak of an anomalous run not yet an event
        self.new: dict = {f: [] for f in POINT_FIELDS}  # the points of this tick
        self.thumb: dict | None = None
        self.candidate: tuple | None = None  # (frame, image, recon) of the current run's peak

    def view(self) -> dict:
        return {"points": {f: list(v) for f, v in self.points.items()}, "open": self.open,
                "thumb": self.thumb}


class LiveBoard:
    """The live page's state: one Lane per source (a multi-source stream has several; a
    one-source stream's lane is 0). ``inbox`` is filled by the stream thread; the rest runs
    on the server's loop."""

    def __init__(self):
        self.inbox: deque = deque()
        self.lanes: dict[int, Lane] = {0: Lane()}
        self.info: dict = {}
        self.view: str | None = RECONSTRUCTION  # the stream's, from its started info
        self.status: dict = {}
        self.summary: dict | None = None
        self.events: list[dict] = []
        self.event_images: OrderedDict[int, tuple | dict] = OrderedDict()

    def lane(self, source: int | None) -> Lane:
        source = source or 0
        if source not in self.lanes:
            self.lanes[source] = Lane()
        return self.lanes[source]

    # the first source's lane, as the page of a one-source stream reads it
    @property
    def points(self) -> dict:
        return self.lanes[0].points

    @property
    def open(self) -> dict | None:
        return self.lanes[0].open

    @property
    def thumb(self) -> dict | None:
        return self.lanes[0].thumb

    # -- the loop side ----------------------------------------------------------------------
    def snapshot(self) -> dict:
        lanes = {str(k): lane.view() for k, lane in self.lanes.items()}
        return {"kind": "live", "max_points": MAX_POINTS, "info": self.info, "status": self.status,
                **lanes["0"], "lanes": lanes, "events": self.events, "summary": self.summary}

    def drain(self) -> list[tuple[str, dict]]:
        """The stream's calls since the last tick -> the page's messages, in order."""
        out, thumbs, status = [], {}, None
        while self.inbox:
            kind, *item = self.inbox.popleft()
            if kind == "frame":
                self._point(*item)
            elif kind == "thumb":
                thumbs[item[0]] = item[1:]  # each source's latest
            elif kind == "peak":
                self.lane(item[0]).candidate = tuple(item[1:])
            elif kind == "event":
                self._flush_points(out)  # the points first, so the page shades what it has drawn
                out.append(("event", self._closed(item[0])))
            elif kind == "status":
                status = item[0]
            elif kind == "started":
                self.info = item[0]
                self.view = self.info.get("view", RECONSTRUCTION)
                out.append(("info", self.info))
            elif kind == "finished":
                self._flush_points(out)
                self.summary = item[0]
                out.append(("finished", self.summary))
        self._flush_points(out)
        for source, (frame, image, recon) in thumbs.items():
            lane = self.lane(source)
            lane.thumb = {"frame": frame, "source": source or 0,
                          **{k: data_url(v) for k, v in triptych(image, recon, self.view).items()}}
            out.append(("thumb", lane.thumb))
        if status is not None:
            self.status = status
            out.append(("status", status))
        return out

    def _flush_points(self, out: list) -> None:
        for source, lane in self.lanes.items():
            if lane.new["frame"]:
                out.append(("points", {"points": lane.new, "open": lane.open, "source": source}))
                lane.new = {f: [] for f in POINT_FIELDS}

    def _point(self, values: tuple, source: int | None = None) -> None:
        lane = self.lane(source)
        for f, v in zip(POINT_FIELDS, values):
            v = jsonable(v)
            lane.points[f].append(v)
            lane.new[f].append(v)
        frame, t, _, score, _, label, event, _ = values
        if event is None:  # as EventTracker: an anomalous run opens an event at its first frame
            lane.open = None
            if not label:
                lane.run = None
            elif lane.run is None:
                lane.run = {"start_frame": frame, "start_time": t, "peak_frame": frame,
                            "peak_score": score}
            elif score > lane.run["peak_score"]:
                lane.run.update(peak_frame=frame, peak_score=score)
            return
        if lane.open is None or lane.open["event"] != event:
            lane.open = {"event": event, **(lane.run or {"start_frame": frame, "start_time": t,
                                                         "peak_frame": frame, "peak_score": score})}
            lane.run = None
        lane.open.update(end_frame=frame, end_time=t,
                         duration_s=round(t - lane.open["start_time"], 4))
        if label and score > lane.open["peak_score"]:
            lane.open.update(peak_frame=frame, peak_score=score)

    def _closed(self, event) -> dict:
        row = event_row(event)
        self.events.append(row)
        # a source's event is its lane's; a joint one (or a one-source stream's) any lane's
        lanes = ([self.lane(event.source)] if isinstance(event.source, int)
                 else list(self.lanes.values()))
        for lane in lanes:
            if lane.candidate is not None and lane.candidate[0] == event.peak_frame and \
                    event.event not in self.event_images:
                self.event_images[event.event] = lane.candidate[1:]
                while len(self.event_images) > MAX_EVENT_IMAGES:
                    self.event_images.popitem(last=False)
            lane.candidate = None
            if lane.open is not None and lane.open["event"] == event.event:
                lane.open = None
        return row

    def image(self, event: int, kind: str) -> bytes | None:
        for lane in self.lanes.values():
            if lane.open is not None and event == lane.open["event"] and lane.candidate is not None:
                return triptych(*lane.candidate[1:], self.view).get(kind)  # its peak so far
        stored = self.event_images.get(event)
        if stored is None:
            return None
        if isinstance(stored, tuple):  # encoded when first asked for
            stored = self.event_images[event] = triptych(*stored, self.view)
        return stored.get(kind)


class LiveDashboard:
    """Serves the live page while ``task=stream`` runs (``stream.dashboard=true``): a stream
    observer (stream/observer.StreamObserver's methods; the dashboard imports nothing of
    stream/, which is above it)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, run_dir: Path | None = None):
        self.board = LiveBoard()
        self.server = Server(self.board, host, port)
        self.url = self.server.url
        self.run_dir = run_dir
        self.inbox = self.board.inbox
        self.last_thumb: dict = {}   # per source: when its last thumbnail was asked for
        self.best: dict = {}         # per source: the current anomalous run's peak score

    def started(self, info: dict) -> None:
        self.inbox.append(("started", {**info, "run_dir": str(self.run_dir or "")}))
        self.server.announce("live dashboard")

    # Asked when a frame is scored; frame() comes then, or (stream.events=joint) once its rig
    # frame is decided, after other frames were scored. So wants_images only looks, and
    # frame() decides from the step it is handed, whose event is then final.
    def wants_images(self, step) -> bool:
        return self._thumb_due(step) or self._new_peak(step)

    def _thumb_due(self, step) -> bool:
        return time.monotonic() - self.last_thumb.get(step.source or 0, -np.inf) >= 1.0 / THUMBS_PER_S

    def _new_peak(self, step) -> bool:
        # the event's peak is the highest raw score of its anomalous frames (EventTracker)
        return bool(step.label) and step.score > self.best.get(step.source or 0, -np.inf)

    def frame(self, step, latency_ms: float, image, recon) -> None:
        source = step.source or 0
        self.inbox.append(("frame", (step.frame, step.time, step.error, step.score, step.smoothed,
                                     step.label, step.event, round(latency_ms, 3)), source))
        if not step.label and step.event is None:
            self.best[source] = -np.inf  # a new anomalous run starts its own peak
        if image is None:
            return
        if self._thumb_due(step):
            self.last_thumb[source] = time.monotonic()
            self.inbox.append(("thumb", source, step.frame, image, recon))
        if self._new_peak(step):
            self.best[source] = step.score
            self.inbox.append(("peak", source, step.frame, image, recon))

    def event(self, event) -> None:
        self.inbox.append(("event", event))
        for source in ([event.source] if isinstance(event.source, int) else list(self.best)):
            self.best[source] = -np.inf

    def status(self, status: dict) -> None:
        self.inbox.append(("status", dict(status)))

    def finished(self, summary: dict) -> None:
        """The page keeps what it shows; the server lives until the process ends (or close())."""
        self.inbox.append(("finished", dict(summary)))

    def close(self) -> None:
        self.server.close()
