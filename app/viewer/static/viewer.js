// The viewer page: open a frame, a sequence or a 3D Slicer curve, send it to the API of
// the server that served this page, and draw the reply with Plotly (vendored, global
// `Plotly`). What to draw is computed by logic.js (pure, unit-tested); this file only
// talks to the API and the DOM.
//
// Every URL is relative to the page, so the viewer works behind a proxy path prefix and
// never leaves the server it came from.

import * as L from "./logic.js";

const $ = (id) => document.getElementById(id);
const KEY_STORAGE = "rodforce.apiKey";
const PLOT_CONFIG = { responsive: true, displaylogo: false, scrollZoom: true };
const MEASURED_COLOR = "#9a9a9a";
const FIT_COLOR = "#1f77b4";
const WARMUP_RETRIES = 60; // 503 not_ready: the solvers are warming up (a few seconds)

const state = {
  keyRequired: false,
  examples: [],
  view: null, // what is shown: see openDocument
  index: 0, // the frame shown of a sequence
  timer: null, // playback
  live: null, // the /v1/stream replay
  pendingExample: null, // ?example= of a page opened before the API key was entered
};

// -- talking to the API -------------------------------------------------------------------

/** An error reply of the API; `lines` is what the page shows (logic.errorLines). */
class ApiFailure extends Error {
  constructor(status, body) {
    const lines = L.errorLines(status, body);
    super(lines.message);
    this.status = status;
    this.lines = lines;
  }
}

function headers(json) {
  const out = {};
  if (json) out["Content-Type"] = "application/json";
  const key = $("api-key").value;
  if (key) out["X-API-Key"] = key;
  return out;
}

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

/** GET (no body) or POST JSON to the API; the reply's JSON, or an ApiFailure. A 503
 * while the service warms up is retried, since the page may be opened right after
 * `make run`. */
async function api(path, body) {
  const init = body === undefined ? { headers: headers(false) }
    : { method: "POST", headers: headers(true), body: JSON.stringify(body) };
  for (let attempt = 0; ; attempt++) {
    let res;
    try {
      res = await fetch(path, init);
    } catch (err) {
      throw new Error(`the service cannot be reached (${err.message})`);
    }
    let data = null;
    try {
      data = await res.json();
    } catch {
      // not JSON: errorLines reports the status
    }
    if (res.ok) return data;
    if (res.status === 503 && data?.error === "not_ready" && attempt < WARMUP_RETRIES) {
      setStatus("The service is still warming up its solvers…");
      await sleep(1000 * Number(res.headers.get("Retry-After") || 1));
      continue;
    }
    throw new ApiFailure(res.status, data);
  }
}

// -- messages -----------------------------------------------------------------------------

function setStatus(text) {
  $("status").textContent = text;
}

function clearError() {
  $("error").hidden = true;
  $("error-message").textContent = "";
  $("error-fields").replaceChildren();
}

/** Show an error: an API error exactly as the API words it (its message, and its fields
 * when there are several), anything else with its own message. */
function showError(err, context = "") {
  const box = $("error");
  const lines = err instanceof ApiFailure ? err.lines : { message: err.message, fields: [] };
  $("error-message").textContent = (context ? `${context}: ` : "") + lines.message;
  const list = $("error-fields");
  list.replaceChildren();
  if (lines.fields.length > 1) {
    for (const f of lines.fields) list.append(element("li", {}, f));
  }
  box.dataset.source = err instanceof ApiFailure ? "api" : "viewer";
  box.dataset.code = lines.code ?? "";
  box.hidden = false;
  setStatus("");
}

function element(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "dataset") Object.assign(el.dataset, v);
    else if (k === "style") el.style.cssText = v;
    else el.setAttribute(k, v);
  }
  el.append(...children);
  return el;
}

// -- API key ------------------------------------------------------------------------------

/** Whether the server wants a key: an unauthenticated GET of /v1/examples says 401. */
async function probeKey() {
  try {
    const res = await fetch("v1/examples");
    state.keyRequired = res.status === 401;
  } catch {
    state.keyRequired = false;
  }
  const note = $("key-note");
  note.hidden = !state.keyRequired;
  note.textContent = state.keyRequired ? "This server requires an API key." : "";
  if (state.keyRequired && !$("api-key").value) {
    $("settings").open = true;
    setStatus("This server requires an API key: enter it under Settings.");
  }
  document.body.dataset.keyRequired = String(state.keyRequired);
}

// -- examples and files -------------------------------------------------------------------

async function loadExamples() {
  const box = $("example-buttons");
  try {
    state.examples = (await api("v1/examples")).examples;
  } catch (err) {
    box.replaceChildren(element("span", { class: "muted" }, "not available"));
    if (!(state.keyRequired && !$("api-key").value)) showError(err, "examples");
    return;
  }
  box.replaceChildren(...state.examples.map((ex) => {
    const b = element("button", { type: "button", title: ex.description,
      dataset: { example: ex.name } }, ex.title);
    b.addEventListener("click", () => openExample(ex.name));
    return b;
  }));
}

async function openExample(name) {
  const url = new URL(location.href);
  url.searchParams.set("example", name);
  history.replaceState(null, "", url);
  for (const b of document.querySelectorAll("#example-buttons button")) {
    b.setAttribute("aria-pressed", String(b.dataset.example === name));
  }
  const info = state.examples.find((e) => e.name === name);
  let request;
  try {
    setStatus(`Loading the example ${name}…`);
    request = await api(`v1/examples/${encodeURIComponent(name)}`);
  } catch (err) {
    showError(err);
    return;
  }
  await openDocument(request, { title: info?.title ?? name, example: name });
}

async function openFile(file) {
  const url = new URL(location.href);
  url.searchParams.delete("example");
  history.replaceState(null, "", url);
  let doc;
  try {
    doc = JSON.parse(await file.text());
  } catch (err) {
    showError(new Error(`${file.name} is not a JSON file (${err.message})`));
    return;
  }
  await openDocument(doc, { title: file.name, example: "" });
}

/** Send a document to the API and show the reply. `meta`: title and example name. */
async function openDocument(doc, meta) {
  stopPlayback();
  stopLive();
  clearError();
  let kind = L.inputKind(doc);
  let request = doc;
  if (kind === "slicer") {
    request = L.wrapSlicer(doc, { bendingStiffness: $("slicer-ei").value });
    kind = "frame";
  }
  if (kind === "reply") {
    showError(new Error("this file is a reply of the service, not a request: open the "
      + "request it answered (a frame, a sequence or a .mrk.json)"));
    return;
  }
  if (kind !== "frame" && kind !== "sequence") {
    showError(new Error("not a frame request (with centerline), a sequence request (with "
      + "frames) or a 3D Slicer markups file (with markups)"));
    return;
  }
  const route = kind === "frame" ? "v1/estimate" : "v1/estimate/sequence";
  setStatus(kind === "frame" ? "Estimating the contact forces…"
    : `Estimating the contact forces of ${request.frames.length} frames…`);
  let reply;
  const t0 = performance.now();
  try {
    reply = await api(route, request);
  } catch (err) {
    showError(err);
    return;
  }
  let frames;
  try {
    frames = kind === "frame" ? [L.centerlinePoints(request.centerline)]
      : request.frames.map((f) => L.centerlinePoints(f?.centerline));
  } catch (err) {
    showError(err);
    return;
  }
  state.view = { kind, meta, request, reply, frames, source: route,
    extent: Math.max(...frames.map((f) => L.span(f.points))),
    maxMagnitude: kind === "sequence" ? L.maxMagnitude(reply) : null };
  state.index = 0;
  setStatus(`Answered in ${Math.round(performance.now() - t0)} ms by POST /${route}.`);
  render();
}

// -- drawing ------------------------------------------------------------------------------

function render() {
  const view = state.view;
  $("result").hidden = false;
  $("title").textContent = view.meta.title;
  const seq = view.kind === "sequence";
  $("sequence-controls").hidden = !seq;
  $("time-plot").hidden = !seq;
  if (seq) {
    const n = view.request.frames.length;
    $("frame-slider").max = String(n - 1);
    drawTimePlot();
  } else {
    Plotly.purge($("time-plot"));
  }
  showFrame(state.index);
  $("shape-plot").dataset.example = view.meta.example ?? "";
  $("shape-plot").dataset.kind = view.kind;
}

/** The reply entry of frame i (a sequence's frame entry, or the frame reply). */
function entryOf(i) {
  const view = state.view;
  return view.kind === "sequence" ? view.reply.frames[i] : view.reply;
}

function showFrame(i) {
  const view = state.view;
  state.index = i;
  const entry = entryOf(i);
  const input = view.frames[i];
  const seq = view.kind === "sequence";
  const colorOf = seq ? (f) => L.trackColor(f.track_id) : () => L.FORCE_COLOR;
  const nameOf = seq ? (f, k) => (f.track_id != null ? `track ${f.track_id}` : `F${k + 1}`)
    : (f, k) => `F${k + 1}`;
  const ok = entry && !entry.error;
  const forces = ok ? entry.forces : [];
  drawShape(input, ok ? entry : null, forces, colorOf, nameOf);
  fillTable(forces, colorOf, nameOf);
  fillWarnings(entry);
  fillSummary(entry, forces, nameOf);
  if (seq) {
    const n = view.request.frames.length;
    const axis = L.frameAxis(view.request.frames);
    $("frame-slider").value = String(i);
    const when = axis.useT ? ` · t = ${L.fmt(axis.x[i], 3)} s` : "";
    $("frame-label").textContent = `frame ${i + 1} of ${n}${when}`;
    $("frame-label").dataset.index = String(i);
    moveTimeCursor(axis.x[i]);
  }
  $("shape-plot").dataset.arrows = String(forces.length);
  $("shape-plot").dataset.frame = String(i);
}

function fillSummary(entry, forces, nameOf) {
  const el = $("summary");
  $("fit").textContent = "";
  if (!entry) {
    el.textContent = "This frame was skipped by the live stream (a newer frame had arrived "
      + "while the solver was busy).";
    return;
  }
  if (entry.error) {
    const lines = L.errorLines(422, entry.error);
    el.textContent = `This frame could not be solved: ${lines.message}`;
    return;
  }
  if (!forces.length) {
    el.textContent = "No contact force found: the shape is explained without one.";
    return;
  }
  const parts = forces.map((f, k) => `${nameOf(f, k)} ${L.fmt(f.magnitude_mN)} mN at `
    + `${L.fmt(f.s_mm)} mm from the tip`);
  el.textContent = `${forces.length} contact${forces.length === 1 ? "" : "s"}: `
    + `${parts.join("; ")}.`;
  const fit = entry.fit ?? {};
  const solver = entry.solver ?? {};
  $("fit").textContent = `Model fit to the centerline: ${L.fmt(fit.rms_residual_mm, 3)} mm `
    + `rms (largest ${L.fmt(fit.max_residual_mm, 3)} mm; noise seen in the points `
    + `${L.fmt(fit.point_noise_mm, 3)} mm). Points read ${fit.point_order === "base_to_tip"
      ? "from the base to the tip" : "from the tip to the base"}. Method ${solver.method} `
    + `(${solver.backend}, ${solver.status}), ${L.fmt(solver.time_ms, 0)} ms.`;
}

function fillTable(forces, colorOf, nameOf) {
  const body = $("forces-table").querySelector("tbody");
  body.replaceChildren(...forces.map((f, k) => {
    const color = colorOf(f);
    const nt = `${L.fmt(f.normal_mN)} / ${L.fmt(f.tangential_mN)}`;
    const pos = `(${f.position_mm.map((v) => L.fmt(v)).join(", ")})`;
    return element("tr", { dataset: { force: String(k), track: String(f.track_id ?? "") } },
      element("td", {}, element("span", { class: "swatch", style: `background:${color}` }),
        nameOf(f, k)),
      element("td", { class: "magnitude" }, L.fmt(f.magnitude_mN)),
      element("td", {}, L.fmtRange(L.magnitudeRange(f))
        + (f.identifiable === false ? " (size not determined by the data)" : "")),
      element("td", {}, L.fmt(f.s_mm)),
      element("td", {}, L.fmtRange(f.s_ci95_range_mm)),
      element("td", {}, nt),
      element("td", {}, pos));
  }));
  $("no-forces").hidden = forces.length > 0;
}

function fillWarnings(entry) {
  const list = $("warnings");
  const items = [];
  if (entry?.error) {
    const lines = L.errorLines(422, entry.error);
    items.push(lines.message, ...lines.fields.filter((f) => f !== lines.message));
  }
  for (const w of entry?.warnings ?? []) items.push(w);
  const skipped = entry?.skipped ?? [];
  // The server names at most the last 100 skipped frames; skipped_count counts them all.
  const unnamed = (entry?.skipped_count ?? skipped.length) - skipped.length;
  if (unnamed > 0) items.push(`live stream: ${unnamed} earlier frames skipped`);
  for (const s of skipped) items.push(`live stream: frame ${s} skipped`);
  list.replaceChildren(...(items.length ? items.map((w) => element("li", {}, w))
    : [element("li", { class: "muted" }, "none")]));
  list.dataset.count = String(items.length);
}

/** The 2D or 3D drawing of one frame: measured points, fitted shape, tip and base, each
 * force's position interval as a band along the wire and its arrow with a label. */
function drawShape(input, entry, forces, colorOf, nameOf) {
  const view = state.view;
  const el = $("shape-plot");
  const { points, frame, dim } = input;
  const names = L.axisNames(frame, dim);
  const wire = L.wireCurve(entry, points);
  const extent = view.extent;
  const arrows = L.arrows(forces, extent, view.maxMagnitude);
  const labels = forces.map((f, k) => L.forceLabel(f, nameOf(f, k)).join("<br>"));
  const col = (pts, j) => pts.map((p) => p[j]);
  const data = [];
  const is3d = dim === 3;
  const kind = is3d ? "scatter3d" : "scatter";
  const xyz = (pts) => (is3d ? { x: col(pts, 0), y: col(pts, 1), z: col(pts, 2) }
    : { x: col(pts, 0), y: col(pts, 1) });

  data.push({ type: kind, mode: "markers", name: "measured centerline", ...xyz(points),
    marker: { size: is3d ? 1.5 : 4, color: MEASURED_COLOR }, opacity: is3d ? 0.6 : 1,
    hoverinfo: "skip" });
  if (wire.fitted) {
    data.push({ type: kind, mode: "lines", name: "fitted shape (model)", ...xyz(wire.curve),
      line: { color: FIT_COLOR, width: is3d ? 6 : 2 }, hoverinfo: "skip" });
  }
  if (wire.curve.length) {
    const tip = wire.curve[0];
    const base = wire.curve[wire.curve.length - 1];
    data.push({ type: kind, mode: "markers", name: "tip (s = 0)", ...xyz([tip]),
      marker: { size: is3d ? 5 : 9, color: "#000", symbol: "circle" }, hoverinfo: "name" });
    data.push({ type: kind, mode: "markers", name: "base", ...xyz([base]),
      marker: { size: is3d ? 4 : 8, color: "#fff", symbol: "square",
        line: { color: "#000", width: 1.5 } }, hoverinfo: "name" });
  }
  forces.forEach((f, k) => {
    const band = L.bandPoints(f, wire);
    if (!band) return;
    data.push({ type: kind, mode: "lines", ...xyz(band), name: "95 % interval of the position",
      legendgroup: "band", showlegend: !data.some((d) => d.legendgroup === "band"),
      line: { color: colorOf(f), width: is3d ? 14 : 12 }, opacity: 0.3, hoverinfo: "skip" });
  });
  const layout = {
    margin: { l: 60, r: 20, t: 30, b: 50 },
    legend: { orientation: "h", y: 1.02, yanchor: "bottom", x: 0 },
    // Keeps the user's zoom / rotation while the frames of a sequence change.
    uirevision: `${view.meta.title}:${dim}`,
    hovermode: "closest",
  };
  if (is3d) {
    arrows.forEach((a, k) => {
      const color = colorOf(forces[k]);
      data.push({ type: "scatter3d", mode: "lines", ...xyz([a.tail, a.head]),
        line: { color, width: 7 }, name: "force", legendgroup: "force",
        showlegend: k === 0, hoverinfo: "text", text: labels[k] });
      const headLength = Math.min(a.length * 0.4, 0.045 * extent);
      data.push({ type: "cone", x: [a.head[0]], y: [a.head[1]], z: [a.head[2]],
        u: [a.unit[0] * headLength], v: [a.unit[1] * headLength],
        w: [a.unit[2] * headLength], anchor: "tip", sizemode: "raw", sizeref: 1,
        colorscale: [[0, color], [1, color]], showscale: false, hoverinfo: "skip",
        name: "force head", showlegend: false });
      data.push({ type: "scatter3d", mode: "text", ...xyz([a.tail]), text: [labels[k]],
        textposition: "top center", textfont: { color, size: 11 }, hoverinfo: "skip",
        showlegend: false });
    });
    // True proportions (aspectmode data), seen from far enough for a long wire to fit.
    layout.scene = {
      xaxis: { title: { text: names[0] } }, yaxis: { title: { text: names[1] } },
      zaxis: { title: { text: names[2] } }, aspectmode: "data",
      camera: { eye: { x: 2.0, y: 2.0, z: 1.2 } },
    };
    layout.margin = { l: 0, r: 0, t: 40, b: 0 };
  } else {
    // Arrows as annotations without text (exact tail-to-head length), labels apart.
    layout.annotations = [];
    arrows.forEach((a, k) => {
      const color = colorOf(forces[k]);
      layout.annotations.push({ x: a.head[0], y: a.head[1], ax: a.tail[0], ay: a.tail[1],
        xref: "x", yref: "y", axref: "x", ayref: "y", text: "", showarrow: true,
        arrowhead: 2, arrowsize: 1.1, arrowwidth: 2.5, arrowcolor: color, standoff: 0,
        startstandoff: 0 });
      const at = L.labelAnchor(a, 0.02 * extent);
      layout.annotations.push({ x: at.x, y: at.y, xref: "x", yref: "y", text: labels[k],
        showarrow: false, xanchor: at.xanchor, yanchor: at.yanchor, align: "left",
        font: { size: 11, color }, bgcolor: "rgba(255,255,255,0.85)", bordercolor: color,
        borderwidth: 1, borderpad: 3 });
    });
    data.push({ type: "scatter", mode: "markers", name: "contact point and force",
      x: arrows.map((a) => a.head[0]), y: arrows.map((a) => a.head[1]),
      marker: { size: 7, color: forces.map(colorOf) }, text: labels, hoverinfo: "text",
      visible: forces.length ? true : "legendonly" });
    // Extend the view over the arrow tails (annotations do not count in autorange).
    const all = [...points, ...arrows.map((a) => a.tail)];
    const pad = 0.12 * extent;
    layout.xaxis = { title: { text: names[0] }, zeroline: false,
      range: [Math.min(...col(all, 0)) - pad, Math.max(...col(all, 0)) + pad] };
    layout.yaxis = { title: { text: names[1] }, zeroline: false, scaleanchor: "x",
      scaleratio: 1 };
  }
  el.classList.toggle("d3", is3d);
  Plotly.react(el, data, layout, PLOT_CONFIG);
  const scale = arrows[0]?.scale;
  $("scale-note").textContent = (scale ? `Arrow length: 10 mm ≙ ${L.fmt(10 / scale, 0)} mN `
    + `(at least ${L.fmt(L.MIN_ARROW_FRACTION * extent, 0)} mm). ` : "")
    + "Each arrow points at its contact: the push of the surroundings on the wire. "
    + (forces.some((f) => f.s_ci95_range_mm) ? "Shaded along the wire: the 95 % interval "
      + "of where each contact is." : "")
    + (frame === "LPS" ? " Axes: the patient's LPS frame (3D Slicer, DICOM)." : "");
}

/** Force magnitude over time per track with its 95 % band, coloured by track id. */
function drawTimePlot() {
  const view = state.view;
  const series = L.trackSeries(view.reply, view.request.frames);
  const axis = L.frameAxis(view.request.frames);
  const data = [];
  for (const t of series.tracks) {
    const name = t.trackId != null ? `track ${t.trackId}` : "untracked";
    const band = L.bandPolygon(t);
    data.push({ type: "scatter", mode: "lines", x: band.x, y: band.y, fill: "toself",
      fillcolor: t.color, opacity: 0.2, line: { width: 0 }, hoverinfo: "skip",
      legendgroup: name, showlegend: false });
    data.push({ type: "scatter", mode: "lines+markers", x: t.x, y: t.magnitude, name,
      legendgroup: name, line: { color: t.color, width: 2 }, marker: { size: 6 },
      hovertemplate: `${name}: %{y:.1f} mN<extra></extra>` });
  }
  const x0 = axis.x[0];
  const x1 = axis.x[axis.x.length - 1];
  const shapes = [{ type: "line", x0, x1: x0, yref: "paper", y0: 0, y1: 1,
    line: { color: "#444", width: 1.5 } }];
  for (const x of series.failedX) {
    shapes.push({ type: "line", x0: x, x1: x, yref: "paper", y0: 0, y1: 1,
      line: { color: "#888", width: 1, dash: "dot" } });
  }
  Plotly.react($("time-plot"), data, {
    margin: { l: 60, r: 20, t: 30, b: 50 },
    title: { text: "Force magnitude over time, per tracked contact (band: 95 % interval)",
      font: { size: 13 } },
    xaxis: { title: { text: axis.title }, range: [x0, x1 + (x1 - x0) * 0.02] },
    yaxis: { title: { text: "force magnitude |F| (mN)" }, rangemode: "tozero" },
    legend: { orientation: "h", y: -0.25 },
    shapes,
  }, PLOT_CONFIG);
  $("time-plot").dataset.tracks = String(series.tracks.length);
}

function moveTimeCursor(x) {
  const el = $("time-plot");
  if (el.layout) Plotly.relayout(el, { "shapes[0].x0": x, "shapes[0].x1": x });
}

// -- playback -----------------------------------------------------------------------------

function play() {
  if (state.timer !== null) {
    stopPlayback();
    return;
  }
  const n = state.view.request.frames.length;
  if (state.index >= n - 1) showFrame(0);
  $("play").textContent = "❚❚ Pause";
  $("play").setAttribute("aria-pressed", "true");
  const delays = L.frameDelays(state.view.request.frames);
  const step = () => {
    if (state.index >= n - 1) {
      stopPlayback();
      return;
    }
    state.timer = setTimeout(() => {
      showFrame(state.index + 1);
      step();
    }, delays[state.index]);
  };
  step();
}

function stopPlayback() {
  if (state.timer !== null) clearTimeout(state.timer);
  state.timer = null;
  $("play").textContent = "▶ Play";
  $("play").setAttribute("aria-pressed", "false");
}

// -- live: replay through the WebSocket /v1/stream ----------------------------------------

function streamUrl() {
  const url = new URL("v1/stream", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  return url.href;
}

/** The WebSocket subprotocols to offer: `rodforce`, and the API key as `key.<key>` when
 * one is entered, since a browser cannot send the X-API-Key header on a WebSocket (the
 * server selects `rodforce` and never echoes the key). */
function streamProtocols() {
  const key = $("api-key").value;
  return key ? ["rodforce", `key.${key}`] : ["rodforce"];
}

/** Send the sequence's frames one by one at their recorded rate through /v1/stream, as a
 * live imaging system would, and show each reply as it arrives (causal: each frame is
 * estimated from itself and the frames before it; frames that arrive while the solver
 * is busy may be skipped, newest first). */
function startLive() {
  const view = state.view;
  if (!view || view.kind !== "sequence") return;
  if (state.live) {
    stopLive();
    return;
  }
  clearError();
  if (state.keyRequired && !$("api-key").value) {
    showError(new Error("Live mode needs the API key of this server: enter it under "
      + "Settings."));
    return;
  }
  let ws;
  try {
    ws = new WebSocket(streamUrl(), streamProtocols());
  } catch { // SyntaxError: a key with characters a subprotocol cannot carry
    showError(new Error("Live mode cannot send this API key: a key has only letters, "
      + "digits and - . _ ~"));
    return;
  }
  stopPlayback();
  const frames = view.request.frames;
  const live = { ws, timers: [], received: 0, skipped: 0, opened: false,
    done: false, entries: new Array(frames.length).fill(null) };
  state.live = live;
  view.reply = { frames: live.entries, tracks: [] };
  view.source = "v1/stream";
  view.maxMagnitude = view.maxMagnitude ?? 0;
  $("live").textContent = "■ Stop live";
  $("live").setAttribute("aria-pressed", "true");
  liveStatus("connecting to /v1/stream…");
  setStatus("Live replay through the WebSocket /v1/stream: each frame is estimated from "
    + "itself and the frames before it, as they arrive.");
  drawTimePlot();
  showFrame(0);

  live.ws.onopen = () => {
    live.opened = true;
    live.ws.send(JSON.stringify({ settings: L.streamSettings(view.request) }));
  };
  live.ws.onmessage = (event) => {
    let msg;
    try {
      msg = JSON.parse(event.data);
    } catch {
      return;
    }
    if (msg.type === "ready") {
      liveStatus("live: sending frames…");
      const delays = L.frameDelays(frames);
      let t = 0;
      frames.forEach((f, i) => {
        live.timers.push(setTimeout(() => send(live, { type: "frame", ...f }), t));
        t += delays[i] ?? 0;
      });
      live.timers.push(setTimeout(() => send(live, { type: "end" }), t));
    } else if (msg.type === "frame") {
      live.entries[msg.index] = msg;
      live.received += 1;
      live.skipped += msg.skipped_count ?? (msg.skipped ?? []).length;
      view.maxMagnitude = Math.max(view.maxMagnitude, L.maxMagnitude({ frames: [msg] }));
      liveStatus(`live: ${live.received} frame${live.received === 1 ? "" : "s"} answered`
        + (live.skipped ? `, ${live.skipped} skipped while the solver was busy` : ""));
      drawTimePlot();
      showFrame(msg.index);
    } else if (msg.type === "tracks") {
      live.done = true;
      liveStatus(`live replay done: ${msg.frames_received} frames sent, `
        + `${msg.frames_solved} solved, ${msg.frames_skipped} skipped, `
        + `${msg.tracks.length} tracked contact${msg.tracks.length === 1 ? "" : "s"}`);
    } else if (msg.type === "error") {
      showError(new ApiFailure(0, msg.error), "live stream");
    }
  };
  live.ws.onclose = (event) => {
    if (!live.opened && state.live === live) {
      // A refused handshake: the browser does not tell why (the status is hidden).
      showError(new Error("the server refused the live stream's handshake (a wrong API "
        + "key, or this page's origin is not allowed: RODFORCE_CORS_ORIGINS)"));
    } else if (!live.done && event.code !== 1000 && state.live === live) {
      showError(new Error(`the live stream closed (code ${event.code}`
        + `${event.reason ? `: ${event.reason}` : ""})`));
    }
    finishLive(live);
  };
}

function send(live, message) {
  if (live.ws.readyState === WebSocket.OPEN) live.ws.send(JSON.stringify(message));
}

function liveStatus(text) {
  $("live-status").textContent = text;
  $("live-status").dataset.frames = String(state.live?.received ?? 0);
}

function finishLive(live) {
  for (const t of live.timers) clearTimeout(t);
  if (state.live === live) {
    $("live-status").dataset.frames = String(live.received);
    $("live-status").dataset.done = String(live.done);
    state.live = null;
    $("live").textContent = "● Live replay";
    $("live").setAttribute("aria-pressed", "false");
  }
}

function stopLive() {
  const live = state.live;
  if (!live) return;
  finishLive(live);
  live.ws.close(1000);
}

// -- start --------------------------------------------------------------------------------

function wire() {
  const key = $("api-key");
  key.value = sessionStorage.getItem(KEY_STORAGE) ?? "";
  key.addEventListener("change", async () => {
    sessionStorage.setItem(KEY_STORAGE, key.value);
    clearError();
    setStatus("");
    await loadExamples();
    // The example asked for in the URL, held back until the key was there.
    if (state.pendingExample && key.value) {
      const name = state.pendingExample;
      state.pendingExample = null;
      await openExample(name);
    }
  });
  $("file-input").addEventListener("change", (e) => {
    const file = e.target.files[0];
    if (file) openFile(file);
    e.target.value = ""; // the same file can be opened again
  });
  $("play").addEventListener("click", play);
  $("live").addEventListener("click", startLive);
  $("frame-slider").addEventListener("input", (e) => {
    stopPlayback();
    showFrame(Number(e.target.value));
  });
  // Drag and drop anywhere on the page.
  const overlay = $("drop-overlay");
  document.addEventListener("dragover", (e) => {
    e.preventDefault();
    overlay.hidden = false;
  });
  document.addEventListener("dragleave", (e) => {
    if (!e.relatedTarget) overlay.hidden = true;
  });
  document.addEventListener("drop", (e) => {
    e.preventDefault();
    overlay.hidden = true;
    const file = e.dataTransfer?.files?.[0];
    if (file) openFile(file);
  });
}

async function boot() {
  wire();
  await probeKey();
  await loadExamples();
  const name = new URLSearchParams(location.search).get("example");
  if (name && state.keyRequired && !$("api-key").value) state.pendingExample = name;
  else if (name) await openExample(name);
  document.body.dataset.ready = "true";
}

// For the browser tests and the curious: the state and the pure logic.
window.rodforceViewer = { state, logic: L, openDocument };
boot();
