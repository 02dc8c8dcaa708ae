// The viewer's pure logic: what to draw, not how. No DOM and no Plotly here, so that
// every function can be unit-tested with `node` (tests/app/test_pages.py runs them) and
// the drawing code in viewer.js stays a thin layer over these results.
//
// Conventions are those of the API and of `rodforce plot` (app/plot/): millimetres and
// millinewtons, arclength s measured from the distal tip, a force is the push of the
// surroundings on the instrument (so its arrow points at the contact), one colour per
// track id from the Okabe-Ito palette.

/** Okabe & Ito's colour-blind-safe palette, in the order app/plot/common.py uses (yellow and
 * black last: the least legible on white). Track ids start at 1. */
export const OKABE_ITO = ["#E69F00", "#56B4E9", "#009E73", "#D55E00", "#0072B2", "#CC79A7",
  "#F0E442", "#000000"];
export const UNTRACKED_COLOR = "#808080";
/** Single-frame forces: matplotlib's tab:red, as in `rodforce plot`. */
export const FORCE_COLOR = "#d62728";
/** Longest arrow as a fraction of the drawing's span, and the shortest drawn (an 8 mN
 * force beside a 500 mN one would otherwise be a dot): the values of app/plot/. */
export const ARROW_FRACTION = 0.22;
export const MIN_ARROW_FRACTION = 0.035;
/** Frame rate assumed for a sequence without times (fluoroscopy's usual 15 frames/s). */
export const DEFAULT_FPS = 15;

/** The colour of a track: fixed by its id, so a contact keeps its colour in every frame,
 * in the time plot and in the table. `null`/`undefined` (single frames): grey. */
export function trackColor(trackId) {
  if (trackId === null || trackId === undefined) return UNTRACKED_COLOR;
  const n = OKABE_ITO.length;
  return OKABE_ITO[(((Math.trunc(Number(trackId)) - 1) % n) + n) % n];
}

/** A number with `digits` decimals ("–" for a missing or non-finite value). The forces
 * table shows magnitudes in mN with one decimal. */
export function fmt(value, digits = 1) {
  if (value === null || value === undefined || !Number.isFinite(Number(value))) return "–";
  const text = Number(value).toFixed(digits);
  return text === `-${(0).toFixed(digits)}` ? (0).toFixed(digits) : text; // no "-0.0"
}

/** "lo–hi" of a two-number interval, or "–". */
export function fmtRange(range, digits = 1) {
  if (!Array.isArray(range) || range.length !== 2) return "–";
  return `${fmt(range[0], digits)}–${fmt(range[1], digits)}`;
}

/** The 95 % interval [lo, hi] of a force's magnitude: `ci95_range_mN`, else the
 * magnitude ± `ci95_mN`. */
export function magnitudeRange(force) {
  if (Array.isArray(force.ci95_range_mN)) return force.ci95_range_mN;
  if (Number.isFinite(force.ci95_mN)) {
    return [force.magnitude_mN - force.ci95_mN, force.magnitude_mN + force.ci95_mN];
  }
  return null;
}

// -- what a file is ---------------------------------------------------------------------

/** What a parsed JSON document is: "frame" (a /v1/estimate request), "sequence" (a
 * /v1/estimate/sequence request), "slicer" (a 3D Slicer markups document, .mrk.json),
 * "reply" (a reply rather than a request: nothing to send), or null. */
export function inputKind(doc) {
  if (doc === null || typeof doc !== "object" || Array.isArray(doc)) return null;
  if (Array.isArray(doc.frames)) {
    return ("tracks" in doc || "succeeded" in doc) ? "reply" : "sequence";
  }
  if (doc.centerline && typeof doc.centerline === "object") return "frame";
  if (Array.isArray(doc.markups)) return "slicer";
  if (Array.isArray(doc.forces) && doc.solver) return "reply";
  return null;
}

/** A /v1/estimate request for a bare Slicer markups document: its curve is the
 * centerline and the instrument's bending stiffness comes from the viewer's form (the
 * API requires it; without one the API's own 422 says so). */
export function wrapSlicer(doc, { bendingStiffness = null } = {}) {
  const request = { centerline: { slicer_markups: doc } };
  const ei = Number(bendingStiffness);
  if (bendingStiffness !== null && bendingStiffness !== "" && Number.isFinite(ei)) {
    request.instrument = { bending_stiffness_Nmm2: ei };
  }
  return request;
}

/** The first message of a /v1/stream: the sequence request's shared settings, i.e.
 * everything but its frames. */
export function streamSettings(request) {
  const { frames: _frames, ...settings } = request;
  return settings;
}

// -- points and frames ------------------------------------------------------------------

const SLICER_UNITS = { mm: 1, um: 1e-3 };

/** The points of the first "Curve" markup of a Slicer document in LPS mm, as the service
 * reads them (app/slicer.py): control points in file order, undefined ones skipped, RAS
 * files flipped in x and y, micrometres scaled. Throws an Error naming the problem. */
export function slicerPoints(doc) {
  const markups = Array.isArray(doc?.markups) ? doc.markups : [];
  const curve = markups.find((m) => m && m.type === "Curve");
  if (!curve) throw new Error("the Slicer file has no markup of type 'Curve'");
  const units = Array.isArray(curve.coordinateUnits) ? curve.coordinateUnits[0]
    : (curve.coordinateUnits ?? "mm");
  const scale = SLICER_UNITS[units] ?? 1;
  const flip = curve.coordinateSystem === "RAS" ? -1 : 1;
  const points = [];
  for (const cp of curve.controlPoints ?? []) {
    if (!cp || cp.positionStatus === "undefined" || !Array.isArray(cp.position)) continue;
    const [x, y, z] = cp.position;
    points.push([flip * x * scale, flip * y * scale, z * scale]);
  }
  return points;
}

/** A request's centerline as drawable points: `{points (mm, file order), frame, dim}`,
 * `frame` "LPS" for Slicer input (the service answers in LPS mm) else "xyz". Pixel
 * input is scaled by its pixel spacing, as the service does. */
export function centerlinePoints(centerline) {
  if (!centerline) return { points: [], frame: "xyz", dim: 2 };
  if (centerline.slicer_markups) {
    return { points: slicerPoints(centerline.slicer_markups), frame: "LPS", dim: 3 };
  }
  let points = Array.isArray(centerline.points) ? centerline.points : [];
  if (centerline.units === "px" && Number.isFinite(centerline.pixel_spacing_mm)) {
    const k = centerline.pixel_spacing_mm;
    points = points.map((p) => p.map((v) => v * k));
  }
  const dim = points.length ? points[0].length : 2;
  return { points, frame: "xyz", dim };
}

/** Axis titles in the input's frame: x/y(/z) in mm, or the LPS patient axes (3D Slicer
 * and DICOM: +x towards the patient's left, +y posterior, +z superior). */
export function axisNames(frame, dim) {
  if (frame === "LPS") {
    return ["L: x, to the patient's left (mm)", "P: y, posterior (mm)",
      "S: z, superior (mm)"];
  }
  return ["x (mm)", "y (mm)", "z (mm)"].slice(0, dim);
}

/** The largest coordinate extent of a point set (mm); 1 for fewer than two points. */
export function span(points) {
  if (!points || points.length < 2) return 1;
  let best = 0;
  for (let j = 0; j < points[0].length; j++) {
    let lo = Infinity;
    let hi = -Infinity;
    for (const p of points) {
      lo = Math.min(lo, p[j]);
      hi = Math.max(hi, p[j]);
    }
    best = Math.max(best, hi - lo);
  }
  return best > 0 ? best : 1;
}

/** Cumulative arclength of a polyline (mm), starting at 0. */
export function arclength(points) {
  const s = [0];
  for (let i = 1; i < points.length; i++) {
    let d = 0;
    for (let j = 0; j < points[i].length; j++) d += (points[i][j] - points[i - 1][j]) ** 2;
    s.push(s[i - 1] + Math.sqrt(d));
  }
  return s;
}

function norm(v) {
  return Math.sqrt(v.reduce((a, x) => a + x * x, 0));
}

/** One arrow per force, `{head, tail, length, magnitude, unit}`: the head at the contact
 * point, the tail back along the force (it is the push of the surroundings on the
 * wire), the length proportional to the magnitude, the largest `ARROW_FRACTION` of
 * `extent` (or of `maxMagnitude`'s arrow, to keep one scale over a sequence's frames),
 * and at least `MIN_ARROW_FRACTION` of it. `scale` is the mm per mN of the drawing. */
export function arrows(forces, extent, maxMagnitude = null) {
  const mags = forces.map((f) => norm(f.force_mN));
  const top = maxMagnitude ?? Math.max(0, ...mags);
  const scale = top > 0 ? (ARROW_FRACTION * extent) / top : 0;
  const minLength = MIN_ARROW_FRACTION * extent;
  return forces.map((f, k) => {
    const mag = mags[k];
    const unit = f.force_mN.map((v) => (mag > 0 ? v / mag : 0));
    const length = Math.max(mag * scale, minLength);
    const head = f.position_mm.slice();
    const tail = head.map((v, j) => v - unit[j] * length);
    return { head, tail, length, magnitude: mag, unit, scale };
  });
}

/** Where to put an arrow's label: just beyond its tail, along the arrow, with the text
 * anchored away from it (so the label never sits on the shaft). 2D only. */
export function labelAnchor(arrow, gap) {
  const v = [arrow.head[0] - arrow.tail[0], arrow.head[1] - arrow.tail[1]];
  const n = Math.hypot(v[0], v[1]);
  const off = n > 1e-9 ? [(-v[0] / n) * gap, (-v[1] / n) * gap] : [0, 0];
  const xanchor = off[0] < -1e-9 ? "right" : off[0] > 1e-9 ? "left" : "center";
  const yanchor = off[1] < -1e-9 ? "top" : off[1] > 1e-9 ? "bottom" : "middle";
  return { x: arrow.tail[0] + off[0], y: arrow.tail[1] + off[1], xanchor, yanchor };
}

/** The point of a curve at arclength `s` (linear between its samples, clamped). */
export function pointAt(curve, curveS, s) {
  const n = curve.length;
  if (s <= curveS[0]) return curve[0].slice();
  if (s >= curveS[n - 1]) return curve[n - 1].slice();
  let i = 1;
  while (curveS[i] < s) i++;
  const t = (s - curveS[i - 1]) / Math.max(curveS[i] - curveS[i - 1], 1e-12);
  return curve[i].map((v, j) => curve[i - 1][j] + t * (v - curve[i - 1][j]));
}

/** The curve along which a frame's forces and bands are drawn, tip first, with the
 * arclength of each point: the fitted shape when the reply has it (`fit.shape_mm`,
 * `fit.shape_s_mm`), else the measured points in tip-to-base order. */
export function wireCurve(reply, measured) {
  const fit = reply?.fit ?? {};
  if (Array.isArray(fit.shape_mm) && Array.isArray(fit.shape_s_mm)
      && fit.shape_mm.length === fit.shape_s_mm.length && fit.shape_mm.length > 1) {
    return { curve: fit.shape_mm, s: fit.shape_s_mm, fitted: true };
  }
  const pts = fit.point_order === "base_to_tip" ? measured.slice().reverse() : measured;
  return { curve: pts, s: arclength(pts), fitted: false };
}

/** The stretch of the wire inside a force's 95 % position interval (`s_ci95_range_mm`),
 * as points, or null for a force without one (known positions). On measured points the
 * stretch is placed relative to the contact point (noisy points make a longer polyline
 * than the wire, so absolute arclengths would drift). */
export function bandPoints(force, wire) {
  const range = force.s_ci95_range_mm;
  if (!Array.isArray(range) || !wire.curve.length) return null;
  let offset = 0;
  if (!wire.fitted) {
    let best = Infinity;
    wire.curve.forEach((p, i) => {
      const d = p.reduce((a, v, j) => a + (v - force.position_mm[j]) ** 2, 0);
      if (d < best) {
        best = d;
        offset = wire.s[i] - force.s_mm;
      }
    });
  }
  const [lo, hi] = [range[0] + offset, range[1] + offset];
  const out = [pointAt(wire.curve, wire.s, lo)];
  wire.s.forEach((si, i) => {
    if (si > lo && si < hi) out.push(wire.curve[i]);
  });
  out.push(pointAt(wire.curve, wire.s, hi));
  return out;
}

/** A force's label, plain lines: magnitude, its 95 % interval, position s and its 95 %
 * interval. */
export function forceLabel(force, name) {
  const lines = [`${name}: ${fmt(force.magnitude_mN)} mN`];
  const range = magnitudeRange(force);
  if (range) lines.push(`95 %: ${fmtRange(range)} mN`);
  let where = `s = ${fmt(force.s_mm)} mm`;
  if (Array.isArray(force.s_ci95_range_mm)) where += ` (95 %: ${fmtRange(force.s_ci95_range_mm)})`;
  lines.push(where);
  return lines;
}

// -- sequences --------------------------------------------------------------------------

/** The x of each frame of a sequence: `t_s` when every frame has one, else the index;
 * and the axis title. Entries may be null (frames a live stream skipped). */
export function frameAxis(frames) {
  const useT = frames.length > 0 && frames.every((f) => f && Number.isFinite(f.t_s));
  return {
    x: frames.map((f, i) => (useT ? f.t_s : (f && Number.isFinite(f.index) ? f.index : i))),
    title: useT ? "time t (s)" : "frame index",
    useT,
  };
}

/** Milliseconds between frames i and i + 1 when replayed at the recording's rate (from
 * `t_s`; `DEFAULT_FPS` without times). */
export function frameDelays(frames) {
  const axis = frameAxis(frames);
  return frames.slice(1).map((_, i) => {
    const dt = axis.useT ? axis.x[i + 1] - axis.x[i] : 1 / DEFAULT_FPS;
    return Math.max(0, dt) * 1000;
  });
}

/** A sequence reply's forces by track, for the time plot: `{title, failedX, tracks}` with
 * `tracks` a list, sorted by id (untracked last), of `{trackId, color, x, magnitude, lo,
 * hi, s}`; null rows break the line where the track is absent between two of its frames.
 * Frames may be null (skipped by the live stream); frames with an `error` are in
 * `failedX`. The x of frame k comes from `axisFrames[k]` (default: the reply's frames;
 * the live view passes the request's, which has every frame's time). */
export function trackSeries(reply, axisFrames = null) {
  const frames = reply?.frames ?? [];
  const axis = frameAxis(axisFrames ?? frames);
  const rows = new Map();
  const failedX = [];
  frames.forEach((f, k) => {
    if (!f) return;
    if (f.error) {
      failedX.push(axis.x[k]);
      return;
    }
    for (const force of f.forces ?? []) {
      const id = force.track_id ?? null;
      const range = magnitudeRange(force) ?? [null, null];
      if (!rows.has(id)) rows.set(id, []);
      rows.get(id).push({ k, x: axis.x[k], magnitude: force.magnitude_mN, lo: range[0],
        hi: range[1], s: force.s_mm });
    }
  });
  const ids = [...rows.keys()].sort((a, b) => (a === null) - (b === null) || a - b);
  const tracks = ids.map((id) => {
    const out = { trackId: id, color: trackColor(id), x: [], magnitude: [], lo: [], hi: [],
      s: [] };
    let last = null;
    for (const r of rows.get(id)) {
      if (last !== null && r.k - last > 1) {
        for (const key of ["x", "magnitude", "lo", "hi", "s"]) out[key].push(null);
      }
      for (const key of ["x", "magnitude", "lo", "hi", "s"]) out[key].push(r[key]);
      last = r.k;
    }
    return out;
  });
  return { title: axis.title, failedX, tracks };
}

/** The band of a track's 95 % magnitude interval as closed polygons, one per unbroken
 * run of frames, separated by nulls (Plotly's fill "toself" fills each). */
export function bandPolygon(track) {
  const xs = [];
  const ys = [];
  let run = [];
  const flush = () => {
    const ok = run.filter((i) => track.lo[i] !== null && track.hi[i] !== null);
    if (ok.length) {
      if (xs.length) {
        xs.push(null);
        ys.push(null);
      }
      for (const i of ok) {
        xs.push(track.x[i]);
        ys.push(track.hi[i]);
      }
      for (const i of ok.slice().reverse()) {
        xs.push(track.x[i]);
        ys.push(track.lo[i]);
      }
    }
    run = [];
  };
  track.x.forEach((x, i) => (x === null ? flush() : run.push(i)));
  flush();
  return { x: xs, y: ys };
}

/** The largest force magnitude of a sequence reply (one arrow scale for all frames). */
export function maxMagnitude(reply) {
  let top = 0;
  for (const f of reply?.frames ?? []) {
    for (const force of f?.forces ?? []) top = Math.max(top, force.magnitude_mN);
  }
  return top;
}

// -- errors -----------------------------------------------------------------------------

/** An API error reply as the viewer shows it: the API's `message`, and each entry of
 * `errors` as "field: message". Anything else (a proxy's HTML page) gets the status. */
export function errorLines(status, body) {
  if (body && typeof body === "object" && typeof body.message === "string") {
    const fields = (Array.isArray(body.errors) ? body.errors : [])
      .map((e) => (e && e.field ? `${e.field}: ${e.message}` : String(e?.message ?? "")));
    return { message: body.message, fields, code: body.error ?? `HTTP ${status}` };
  }
  return { message: `HTTP ${status}: the server's reply is not an API error`, fields: [],
    code: `HTTP ${status}` };
}
