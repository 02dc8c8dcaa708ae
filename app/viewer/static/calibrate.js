// The calibration page: post a calibration request to ../v1/calibrate (or open a reply)
// and draw EI(s) with its 95 % band and each frame's fit. Plotly is the vendored copy.
const $ = (id) => document.getElementById(id);
const PLOT_CONFIG = { displaylogo: false, responsive: true };
const fmt = (v, d = 1) => (v === null || v === undefined ? "open" : Number(v).toFixed(d));

function setStatus(text) { $("status").textContent = text; }

function showError(message, fields) {
  $("error").hidden = false;
  $("error-message").textContent = message;
  const ul = $("error-fields");
  ul.replaceChildren(...(fields || []).map((e) => {
    const li = document.createElement("li");
    li.textContent = e.field ? `${e.field}: ${e.message}` : e.message;
    return li;
  }));
}

async function post(body) {
  const headers = { "Content-Type": "application/json" };
  const key = $("api-key").value;
  if (key) headers["X-API-Key"] = key;
  for (let attempt = 0; ; attempt++) {
    const res = await fetch("../v1/calibrate", { method: "POST", headers,
                                                 body: JSON.stringify(body) });
    let data = null;
    try { data = await res.json(); } catch { /* not JSON */ }
    if (res.ok) return data;
    if (res.status === 503 && data?.error === "not_ready" && attempt < 60) {
      setStatus("The service is still warming up its solvers…");
      await new Promise((r) => setTimeout(r, 1000));
      continue;
    }
    const err = new Error(data?.message || `HTTP ${res.status}`);
    err.fields = data?.errors || [];
    throw err;
  }
}

/** The EI line and its band; open ends are drawn to the top of the axis, dashed. */
function drawProfile(profile) {
  const rows = profile.bending_stiffness_Nmm2;
  const ci = profile.ci95_Nmm2;
  const s = rows.map((r) => r[0]);
  const ei = rows.map((r) => r[1]);
  const finite = ci.flatMap((r) => [r[1], r[2]]).filter((v) => v !== null);
  const top = 1.15 * Math.max(...ei, ...finite);
  const lo = ci.map((r) => (r[1] === null ? 0 : r[1]));
  const hi = ci.map((r) => (r[2] === null ? top : r[2]));
  const open = ci.some((r) => r[1] === null || r[2] === null);
  const data = [
    { x: s, y: lo, mode: "lines", line: { width: 0 }, hoverinfo: "skip", showlegend: false },
    { x: s, y: hi, mode: "lines", fill: "tonexty", fillcolor: "rgba(0,114,178,0.18)",
      line: { width: open ? 1 : 0, dash: "dash", color: "rgba(0,114,178,0.6)" },
      name: "95 % interval" },
    { x: s, y: ei, mode: "lines+markers", line: { color: "#0072b2", width: 2.5 },
      name: "EI(s)" },
  ];
  Plotly.react($("ei-plot"), data, {
    margin: { t: 30, r: 20, b: 50, l: 70 },
    xaxis: { title: { text: "s from the tip (mm)" } },
    yaxis: { title: { text: "EI (N·mm²)" }, rangemode: "tozero", range: [0, top] },
    legend: { orientation: "h", y: 1.08 },
  }, PLOT_CONFIG);
}

/** Measured points (when the request is known) and the model's shape, per frame. */
function drawFit(fit, request) {
  const colors = ["#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9"];
  const data = [];
  fit.frames.forEach((f, i) => {
    const color = colors[i % colors.length];
    const name = f.id !== null && f.id !== undefined ? String(f.id) : `frame ${i}`;
    const pts = request?.frames?.[i]?.centerline?.points;
    if (pts && pts[0].length === 2) {
      data.push({ x: pts.map((p) => p[0]), y: pts.map((p) => p[1]), mode: "markers",
                  marker: { size: 3, color, opacity: 0.45 }, name: `${name} points` });
    }
    data.push({ x: f.shape_mm.map((p) => p[0]), y: f.shape_mm.map((p) => p[1]),
                mode: "lines", line: { color, width: 2 }, name: `${name} model` });
    data.push({ x: f.loads.map((l) => l.position_mm[0]), y: f.loads.map((l) => l.position_mm[1]),
                mode: "markers", marker: { symbol: "diamond", size: 10, color },
                name: `${name} loads`, text: f.loads.map((l) => `s = ${fmt(l.s_mm)} mm`) });
  });
  Plotly.react($("fit-plot"), data, {
    margin: { t: 30, r: 20, b: 50, l: 60 },
    xaxis: { title: { text: "x (mm)" } },
    yaxis: { title: { text: "y (mm)" }, scaleanchor: "x" },
  }, PLOT_CONFIG);
}

function render(reply, request) {
  $("result").hidden = false;
  const p = reply.profile;
  $("title").textContent = `Profile: ${p.kind.replace("_", " ")}`;
  let summary = "";
  if (p.kind === "soft_tip") {
    summary = `tip ${fmt(p.tip_length_mm)} mm (95 %: ${fmt(p.tip_length_ci95_mm?.[0])}–`
      + `${fmt(p.tip_length_ci95_mm?.[1])}) at EI ${fmt(p.tip_Nmm2, 0)} N·mm², body `
      + `${fmt(p.body_Nmm2, 0)} N·mm²`;
  } else if (p.kind === "constant") {
    const c = p.ci95_Nmm2[0];
    summary = `EI ${fmt(p.bending_stiffness_Nmm2[0][1], 0)} N·mm² (95 %: ${fmt(c[1], 0)}–`
      + `${fmt(c[2], 0)})`;
  } else {
    summary = `${p.bending_stiffness_Nmm2.length} nodes`;
  }
  $("summary").textContent = summary;
  $("profile-table").querySelector("tbody").replaceChildren(
    ...p.bending_stiffness_Nmm2.map((r, i) => {
      const tr = document.createElement("tr");
      const c = p.ci95_Nmm2[i];
      for (const text of [fmt(r[0], 3), fmt(r[1], 1), `${fmt(c[1], 1)} – ${fmt(c[2], 1)}`]) {
        const td = document.createElement("td");
        td.textContent = text;
        tr.append(td);
      }
      return tr;
    }));
  $("table-json").textContent = JSON.stringify(
    { bending_stiffness_Nmm2: p.bending_stiffness_Nmm2.map((r) => [+r[0].toFixed(3), +r[1].toFixed(1)]) });
  $("warnings").replaceChildren(...(reply.warnings.length ? reply.warnings : ["none"]).map((w) => {
    const li = document.createElement("li");
    li.textContent = w;
    return li;
  }));
  const f = reply.fit;
  $("fit").textContent = `RMS residual ${fmt(f.rms_residual_mm, 3)} mm over ${f.frames.length}`
    + ` frames; noise ${fmt(f.noise_sigma_mm, 3)} mm; ${f.iterations} re-linearizations`
    + `${f.converged ? "" : " (not settled)"}; correlation factor ${fmt(f.correlation_factor, 2)}`;
  drawProfile(p);
  drawFit(f, request);
}

async function open(data) {
  $("error").hidden = true;
  try {
    if (data.profile && data.fit) {
      render(data, null);
      setStatus("Showing the reply from the file.");
      return;
    }
    const body = structuredClone(data);
    const kind = $("kind").value;
    if (kind) body.profile = { ...(body.profile || {}), kind };
    if (kind && kind !== "table" && body.profile) delete body.profile.grid_mm;
    setStatus("Calibrating…");
    const t0 = performance.now();
    const reply = await post(body);
    render(reply, body);
    setStatus(`Calibrated in ${((performance.now() - t0) / 1000).toFixed(1)} s.`);
  } catch (err) {
    setStatus("");
    showError(err.message, err.fields);
  }
}

$("example").addEventListener("click", async () => {
  const res = await fetch("../static/calibrate-example.json");
  open(await res.json());
});
$("file-input").addEventListener("change", async (ev) => {
  const file = ev.target.files[0];
  if (!file) return;
  try {
    open(JSON.parse(await file.text()));
  } catch (err) {
    showError(`${file.name}: ${err.message}`, []);
  }
});
