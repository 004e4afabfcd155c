"use strict";
// The anomalyzoo dashboard page: one EventSource, one uPlot chart, no other network.
// window.dashboard holds what the page shows (the tests read it).
(function () {
  const $ = (id) => document.getElementById(id);
  const TYPE_COLOURS = ["#ff7f0e", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"];
  const EVENT_FILL = "rgba(214, 39, 40, 0.16)";
  const OPEN_FILL = "rgba(214, 39, 40, 0.32)";
  const PREDICTED_FILL = "rgba(31, 119, 180, 0.35)";
  const POINT_FIELDS = ["frame", "time", "error", "score", "smoothed", "label", "event", "latency_ms"];
  // a live stream has one lane per source (S.lanes, keyed "0", "1", ...); S.points, S.open and
  // the thumbnail shown are the selected lane's (S.lane)
  const S = { kind: null, info: {}, status: {}, summary: null, points: emptyPoints(), events: [],
              open: null, run: null, video: null, plot: null, picked: null, lanes: {}, lane: "0" };
  window.dashboard = S;
  let dirty = false;

  function emptyPoints() { const p = {}; POINT_FIELDS.forEach((f) => (p[f] = [])); return p; }
  function laneOf(source) {
    const key = String(source ?? 0);
    if (!(key in S.lanes)) S.lanes[key] = { points: emptyPoints(), open: null, thumb: null };
    return S.lanes[key];
  }
  // the live info's names, or a stream directory's summary entries
  function sourceNames() { return (S.info.sources || []).map((x) => (x && typeof x === "object" ? x.name : x)); }
  function multiSource() { return S.kind !== "run" && sourceNames().length > 1; }
  function sourceName(source) {
    if (source === "joint") return "joint";
    const names = sourceNames();
    return names[Number(source)] ?? String(source);
  }
  function selectLane(key) {
    S.lane = String(key);
    const lane = laneOf(S.lane);
    S.points = lane.points; S.open = lane.open;
    renderSources(); renderThumb(lane.thumb); renderEvents(); touch();
  }
  // a multi-source stream: one button per source; the chart, thumbnail and events follow it
  function renderSources() {
    const box = $("videos");
    if (!multiSource()) { if (S.kind !== "run") box.hidden = true; return; }
    box.hidden = false;
    sourceNames().forEach((name, i) => {
      let b = box.querySelector(`button[data-source="${i}"]`);
      if (!b) {
        b = document.createElement("button");
        b.dataset.source = String(i);
        b.addEventListener("click", () => selectLane(i));
        box.append(b);
      }
      b.textContent = `${i}: ${name}`;
      b.className = String(i) === S.lane ? "on" : "";
    });
  }
  function fmt(v, digits) {
    if (v === null || v === undefined) return "–";
    return typeof v === "number" ? (Number.isInteger(v) && digits === undefined ? String(v) : v.toFixed(digits ?? 4)) : String(v);
  }
  const typeColours = {};
  function typeColour(t) {
    if (!(t in typeColours)) typeColours[t] = TYPE_COLOURS[Object.keys(typeColours).length % TYPE_COLOURS.length];
    return typeColours[t];
  }
  function alpha(hex, a) {
    const n = parseInt(hex.slice(1), 16);
    return `rgba(${n >> 16}, ${(n >> 8) & 255}, ${n & 255}, ${a})`;
  }

  // ---- what the chart draws --------------------------------------------------------------
  function threshold() { return (S.kind === "run" ? S.run.threshold : S.info.threshold) || {}; }
  function series() {
    if (S.kind === "run") {
      const v = S.run.videos[S.video] || { frame: [], error: [], score: [] };
      return { x: v.frame, error: v.error, smooth: v.score };
    }
    return { x: S.points.frame, error: S.points.error, smooth: S.points.smoothed };
  }
  function data() {
    const s = series(), th = threshold(), n = s.x.length;
    const low = th.low ?? null, high = th.high ?? null;
    return [s.x, s.error, new Array(n).fill(low), new Array(n).fill(high), s.smooth];
  }
  // shaded spans behind the curves: [start, end, fill, top fraction, bottom fraction]
  function spans() {
    if (S.kind === "run") {
      const v = S.run.videos[S.video];
      if (!v) return [];
      const out = v.spans.map((sp) => [sp.start_frame, sp.end_frame, alpha(typeColour(sp.type), 0.25), 0, 1]);
      v.predicted.forEach((sp) => out.push([sp.start_frame, sp.end_frame, PREDICTED_FILL, 0.94, 1]));
      return out;
    }
    const out = S.events.map((e) => [e.start_frame, e.end_frame, EVENT_FILL, 0, 1]);
    if (S.open) out.push([S.open.start_frame, S.open.end_frame, OPEN_FILL, 0, 1]);
    return out;
  }
  function shade(u) {
    const ctx = u.ctx, { left, top, width, height } = u.bbox;
    ctx.save();
    ctx.beginPath(); ctx.rect(left, top, width, height); ctx.clip();
    for (const [a, b, fill, f0, f1] of spans()) {
      const x0 = u.valToPos(a - 0.5, "x", true), x1 = u.valToPos(b + 0.5, "x", true);
      ctx.fillStyle = fill;
      ctx.fillRect(x0, top + f0 * height, Math.max(x1 - x0, 1), (f1 - f0) * height);
    }
    ctx.restore();
  }
  function makePlot() {
    const el = $("chart");
    el.innerHTML = "";
    const scoreLabel = S.kind === "run" ? "score" : "smoothed score";
    const opts = {
      width: Math.max(el.clientWidth - 2, 400), height: 320,
      scales: { x: { time: false }, y: {}, score: {} },
      series: [
        { label: "frame" },
        { label: "error", stroke: "#1f77b4", width: 1.5, scale: "y" },
        { label: "band low", stroke: "#2ca02c", dash: [6, 4], width: 1.5, scale: "y" },
        { label: "band high", stroke: "#d62728", dash: [6, 4], width: 1.5, scale: "y" },
        { label: scoreLabel, stroke: "#9467bd", width: 1, scale: "score" },
      ],
      axes: [{ label: "frame" }, { label: "error", scale: "y" },
             { label: "score (> 0 anomalous)", scale: "score", side: 1, grid: { show: false } }],
      hooks: { drawClear: [shade] },
    };
    S.plot = new uPlot(opts, data(), el);
    const th = threshold();
    $("chart-note").textContent = `threshold ${th.name || "?"}: band low ${fmt(th.low ?? null)}, high ${fmt(th.high ?? null)}` +
      (S.kind === "run" ? "; shading: ground-truth spans by type, predicted frames along the bottom"
                        : "; shading: events (darker while open)");
  }
  // at most one redraw per animation frame, and none while nothing changed
  function redraw() {
    if (S.plot) S.plot.setData(data());
    dirty = false;
  }
  function touch() {
    if (!dirty) { dirty = true; requestAnimationFrame(redraw); }
  }
  window.addEventListener("resize", () => S.plot && S.plot.setSize({ width: Math.max($("chart").clientWidth - 2, 400), height: 320 }));

  // ---- status, frames, events ------------------------------------------------------------
  function renderStatus() {
    const el = $("status");
    let items;
    if (S.kind === "run") {
      const m = S.run.metrics, th = S.run.threshold || {};
      items = [["run", S.run.title], ["model", S.run.model], ["score", m.score], ["threshold", th.name],
               ["AUROC", fmt(m.auroc, 3)], ["AUPR", fmt(m.aupr, 3)], ["F1", fmt(m.f1, 3)],
               ["frames", m.frames]];
    } else {
      const st = S.status, info = S.info, th = info.threshold || {}, sum = S.summary;
      const fps = sum ? sum.fps : st.fps;
      items = [["fps", fmt(fps, 1)], ["frames", fmt(sum ? sum.frames_scored : st.frames_scored)],
               ["dropped", fmt(sum ? sum.frames_dropped : st.frames_dropped)],
               ["elapsed", st.elapsed_s !== undefined ? fmt(st.elapsed_s, 1) + " s" : "–"],
               ["latency", st.latency_ms !== undefined ? fmt(st.latency_ms, 1) + " ms" : "–"],
               ["path", info.infer_path], ["model", info.model], ["score", info.score],
               ["threshold", th.name ? `${th.name} [${fmt(th.low ?? null)}, ${fmt(th.high ?? null)}]` : "–"],
               ["source", multiSource() ? `${S.lane}: ${sourceName(S.lane)}` : info.source],
               ...(st.sources ? [["sources", st.sources.map((x) => `${x.source}: ${x.frames_scored} scored, ${x.frames_dropped} dropped, ${fmt(x.latency_ms ?? null, 1)} ms`).join(" | ")]] : []),
               ["state", sum ? (sum.completed ? "finished" : "stopped") : (S.open ? `ANOMALY (event ${S.open.event})` : "normal")]];
    }
    // updated in place: the items stay the same elements while their values change
    const ids = new Set();
    for (const [k, v] of items) {
      const id = "status-" + k.toLowerCase();
      ids.add(id);
      let d = document.getElementById(id);
      if (!d) {
        d = document.createElement("div");
        d.id = id;
        const b = document.createElement("b"); b.textContent = k;
        d.append(b, document.createTextNode(""));
        el.append(d);
      }
      const text = v === undefined || v === null ? "–" : String(v);
      if (d.lastChild.textContent !== text) d.lastChild.textContent = text;
    }
    for (const d of Array.from(el.children)) if (!ids.has(d.id)) d.remove();
  }
  // what the stream shows beside the input (its info.view): an autoencoder's reconstruction
  // and |input - recon|, a frame scorer's anomaly map, or nothing
  function shownKinds() {
    const view = S.kind === "live" && "view" in S.info ? S.info.view : "reconstruction";
    return view === "reconstruction" ? ["input", "recon", "heat"] : view === "anomaly_map" ? ["input", "heat"] : ["input"];
  }
  function setTriptych(prefix, srcs) {
    const shown = shownKinds();
    for (const k of ["input", "recon", "heat"]) {
      const img = $(`${prefix}-${k}`);
      img.parentNode.hidden = !shown.includes(k);
      if (k === "heat") img.nextSibling.textContent = shown.includes("recon") ? "|input − recon|" : "anomaly map";
      if (srcs && srcs[k] && shown.includes(k)) img.src = srcs[k]; else img.removeAttribute("src");
    }
  }
  function renderThumb(t) {
    if (!t) { $("now-frame").textContent = ""; setTriptych("now", null); return; }
    $("now-frame").textContent = `(frame ${t.frame})`;
    setTriptych("now", t);
  }
  // rows are updated in place (10 times a second while streaming), never rebuilt, so a
  // click that lands between two updates still reaches its row
  function setRow(body, key, cells, cls, onClick, before) {
    // looked up by value, not by a selector: a key holds a video name from the run's files,
    // and a quote in it would break the selector and stop the table
    let tr = Array.from(body.children).find((row) => row.dataset.event === String(key));
    if (!tr) {
      tr = document.createElement("tr");
      tr.dataset.event = key;
      for (let i = 0; i < cells.length; i++) tr.append(document.createElement("td"));
      tr.addEventListener("click", () => onClick(tr));
    }
    if (tr.previousSibling !== before || tr.parentNode !== body) body.insertBefore(tr, before ? before.nextSibling : body.firstChild);
    cells.forEach((c, i) => { const td = tr.children[i], text = String(c); if (td.textContent !== text) td.textContent = text; });
    tr.className = cls;
    return tr;
  }
  function renderEvents() {
    const body = $("event-rows"), keep = new Set();
    let before = null;
    if (S.kind === "run") {
      const v = S.run.videos[S.video];
      for (const sp of v ? v.spans : []) {
        before = setRow(body, `${S.video}:${sp.start_frame}`, [sp.type, sp.start_frame, sp.end_frame, sp.frames, fmt(sp.peak_frame), fmt(sp.peak_score), fmt(sp.recall, 2)],
                        "", () => S.plot.setScale("x", { min: sp.start_frame - 20, max: sp.end_frame + 20 }), before);
        keep.add(before);
      }
    } else {
      // a multi-source stream: the selected source's events and the joint ones
      const mine = (e) => !multiSource() || e.source === undefined || e.source === "joint" || String(e.source) === S.lane;
      const rows = S.events.filter(mine).map((e) => [e, "closed"]);
      if (S.open) rows.push([S.open, "open"]);
      for (const [e, state] of rows.reverse()) {
        const cls = (state === "open" ? "open" : "") + (S.picked === e.event ? " picked" : "");
        const shown = multiSource() && e.source !== undefined ? `${state} · ${sourceName(e.source)}` : state;
        before = setRow(body, e.event, [e.event, e.start_frame, e.end_frame, fmt(e.duration_s, 2), e.peak_frame, fmt(e.peak_score), shown],
                        cls, (tr) => pick(rowData(Number(tr.dataset.event))), before);
        keep.add(before);
      }
    }
    for (const tr of Array.from(body.children)) if (!keep.has(tr)) tr.remove();
  }
  function rowData(n) {
    if (S.open && S.open.event === n) return S.open;
    return S.events.find((e) => e.event === n);
  }
  function pick(e) {
    S.picked = e.event;
    $("picked-title").textContent = `Event ${e.event}: peak frame ${e.peak_frame}, score ${fmt(e.peak_score)}`;
    if (S.kind === "live") {
      const bust = `?f=${e.peak_frame}`;
      setTriptych("picked", Object.fromEntries(shownKinds().map((k) => [k, `/img/event/${e.event}/${k}.jpg${bust}`])));
    } else {
      setTriptych("picked", null);
      $("picked-title").textContent += " (a stream directory keeps no images)";
    }
    renderEvents();
  }

  // ---- a finished fit/test run -----------------------------------------------------------
  function renderRun() {
    const box = $("videos");
    box.hidden = false; box.innerHTML = "";
    for (const name of Object.keys(S.run.videos)) {
      const b = document.createElement("button");
      b.textContent = name; b.dataset.video = name;
      if (name === S.video) b.className = "on";
      b.addEventListener("click", () => { S.video = name; renderRun(); touch(); });
      box.append(b);
    }
    $("events-title").textContent = `Ground-truth anomalies in ${S.video || "–"}`;
    $("events-head").innerHTML = "<th>type</th><th>start</th><th>end</th><th>frames</th><th>peak frame</th><th>peak score</th><th>recall</th>";
    $("now").hidden = true; $("picked").hidden = true;
    const m = $("metrics");
    m.hidden = false;
    const types = S.run.metrics.per_type || {};
    // type names come from the run's files: text nodes only, never markup
    const h2 = document.createElement("h2");
    h2.textContent = "Per-type metrics (each type against all normal test frames)";
    const table = document.createElement("table");
    table.className = "metrics";
    const row = (cells, tag) => {
      const tr = table.insertRow();
      for (const c of cells) { const td = document.createElement(tag); td.textContent = c; tr.append(td); }
      return tr;
    };
    row(["type", "frames", "AUROC", "AUPR", "precision", "recall", "F1"], "th");
    for (const [t, v] of Object.entries(types)) {
      const tr = row([t, v.frames, fmt(v.auroc, 3), fmt(v.aupr, 3), fmt(v.precision, 3),
                      fmt(v.recall, 3), fmt(v.f1, 3)], "td");
      tr.cells[0].style.color = typeColour(t);
    }
    m.replaceChildren(h2, table);
    renderStatus(); renderEvents();
  }

  // ---- messages --------------------------------------------------------------------------
  function load(snap) {
    S.kind = snap.kind;
    if (snap.kind === "run") {
      S.run = snap;
      S.video = S.video in snap.videos ? S.video : Object.keys(snap.videos)[0];
      $("title").textContent = "· " + snap.title;
      makePlot(); renderRun();
      return;
    }
    S.info = snap.info || {}; S.status = snap.status || {}; S.summary = snap.summary;
    S.events = snap.events; S.maxPoints = snap.max_points;
    S.lanes = snap.lanes || { "0": { points: snap.points, open: snap.open, thumb: snap.thumb } };
    const lane = laneOf(S.lane in S.lanes ? S.lane : "0");
    S.points = lane.points; S.open = lane.open;
    $("title").textContent = snap.kind === "live" ? "· live" : "· stream " + (S.info.source || "");
    $("now").hidden = snap.kind !== "live";  // a stream directory keeps no frames
    makePlot(); renderSources(); renderStatus(); renderEvents(); renderThumb(lane.thumb);
  }
  function append(msg) {
    const key = String(msg.source ?? 0), lane = laneOf(key), pts = lane.points;
    for (const f of POINT_FIELDS) {
      const src = msg.points[f], dst = pts[f];
      for (let i = 0; i < src.length; i++) dst.push(src[i]);
    }
    // the server keeps the last max_points (live.py); so does the page, trimming in chunks
    if (S.maxPoints && pts.frame.length > S.maxPoints * 1.1) {
      const cut = pts.frame.length - S.maxPoints;
      for (const f of POINT_FIELDS) pts[f].splice(0, cut);
    }
    lane.open = msg.open;
    if (key !== S.lane) return;
    S.open = lane.open;
    touch();
    renderEvents();
  }
  function thumb(t) {
    const key = String(t.source ?? 0);
    laneOf(key).thumb = t;
    if (key === S.lane) renderThumb(t);
  }
  function closed(e) {
    S.events.push(e);
    for (const lane of Object.values(S.lanes)) if (lane.open && lane.open.event === e.event) lane.open = null;
    S.open = laneOf(S.lane).open;
    touch(); renderEvents();
  }
  const handlers = {
    snapshot: load,
    info: (info) => { S.info = info; makePlot(); renderSources(); renderStatus(); },
    points: append,
    event: closed,
    status: (st) => { S.status = st; renderStatus(); },
    thumb: thumb,
    finished: (sum) => { S.summary = sum; renderStatus(); $("conn").textContent = "stream finished"; },
  };
  function connect() {
    const es = new EventSource("/events");
    for (const [name, fn] of Object.entries(handlers)) {
      es.addEventListener(name, (ev) => fn(JSON.parse(ev.data)));
    }
    es.onopen = () => {
      const c = $("conn");
      c.textContent = S.kind === "run" ? "finished run" : S.kind === "stream" ? "finished stream" : S.summary ? "stream finished" : "live";
      c.className = "conn live";
    };
    es.onerror = () => {
      const c = $("conn");
      c.textContent = S.summary || S.kind === "run" ? "server stopped (the page keeps what it shows)" : "reconnecting…";
      c.className = "conn lost";
    };
  }
  connect();
})();
