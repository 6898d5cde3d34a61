// The scancov dashboard: one page per hash route, each drawn from the REST API (docs/openapi.json).
// No framework and no build step: the binary embeds this file as it is.

const KEY = "scancov.apiKey";
const page = () => document.getElementById("page");
let refresh = null; // the current page's polling timer
let route = 0; // bumped on every navigation, so a slow answer never draws over a newer page

class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

/** A REST call with the stored key; JSON in (`json`) and out, or the raw Response (`raw`). */
async function api(path, { method = "GET", json, body, headers = {}, raw = false } = {}) {
  const h = { ...headers };
  const key = localStorage.getItem(KEY);
  if (key) h.authorization = `Bearer ${key}`;
  if (json !== undefined) {
    h["content-type"] = "application/json";
    body = JSON.stringify(json);
  }
  const r = await fetch(path, { method, headers: h, body });
  if (!r.ok) {
    let message = `${r.status} ${r.statusText}`;
    try {
      const b = await r.json();
      message = b.error?.message ?? b.error ?? message;
    } catch (_) {
      /* not JSON: keep the status line */
    }
    throw new ApiError(r.status, message);
  }
  return raw ? r : r.json();
}

/** Builds an element: `el("td", {class: "num"}, "1.0")`; strings become text, never HTML. */
function el(tag, attrs = {}, ...children) {
  const svg = ["svg", "g", "path", "line", "polyline", "ellipse", "circle", "text", "rect"].includes(tag);
  const e = svg ? document.createElementNS("http://www.w3.org/2000/svg", tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    // Through the CSSOM: the page's Content-Security-Policy refuses inline style attributes.
    else if (k === "style") Object.assign(e.style, v);
    else e.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

function notice(message, kind = "error") {
  const n = document.getElementById("notice");
  n.textContent = message;
  n.className = kind;
  n.hidden = !message;
}

/** What a failed call means to the user; a missing or refused key points at the key box. */
function failed(e) {
  if (e instanceof ApiError && (e.status === 401 || e.status === 403)) {
    document.getElementById("key-form").classList.add("wanted");
    notice(`${e.message} — enter a key with that role above.`);
  } else {
    notice(e.message);
  }
}

const fmt = (v, digits = 3) => (v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toPrecision(digits));
const when = (ms) => (ms ? new Date(ms).toLocaleString() : "–");
const short = (sha) => (sha ? `${sha.slice(0, 12)}…` : "–");
const rows6 = (m) => (m.length === 36 ? [0, 1, 2, 3, 4, 5].map((i) => m.slice(6 * i, 6 * i + 6)) : m);
const DEG = 180 / Math.PI;

/** σ of each axis of a 6×6 covariance: translation in cm, rotation in degrees. */
function sigmas(cov) {
  const c = rows6(cov);
  return [0, 1, 2, 3, 4, 5].map((i) => Math.sqrt(Math.max(c[i][i], 0)) * (i < 3 ? 100 : DEG));
}

function progressBar(p) {
  const fraction = p.total > 0 ? (p.done + p.failed) / p.total : 0;
  return el(
    "div",
    { class: `progress${fraction >= 1 ? " done" : ""}`, role: "progressbar", "aria-valuemin": 0,
      "aria-valuemax": p.total, "aria-valuenow": p.done + p.failed, title: `${p.done} of ${p.total}` },
    el("div", { style: { width: `${(100 * fraction).toFixed(1)}%` } }),
  );
}

// ---------------------------------------------------------------- models

async function modelsPage(me) {
  const { models } = await api("/v1/models");
  if (me !== route) return;
  const root = page();
  root.replaceChildren(el("h1", {}, "Models"));
  if (models.length === 0) root.append(el("p", { class: "muted" }, "The model repository holds no model."));
  for (const m of models) {
    const s = m.serving;
    const reload = el("button", { "data-reload": m.name, onclick: () => reloadModel(m.name) }, "Reload (admin)");
    const c = m.counters;
    root.append(
      el("section", { class: "card", "data-model": m.name },
        el("h2", {}, `${m.name} `, el("span", { class: m.ready ? "state-serving" : "state-failed" }, m.ready ? "ready" : "not ready"), " ", reload),
        m.message ? el("p", { class: "muted" }, m.message) : null,
        s ? el("table", {},
          el("tr", {}, el("th", {}, "serving version"), el("td", {}, s.version)),
          el("tr", {}, el("th", {}, "architecture"), el("td", {}, s.arch)),
          el("tr", {}, el("th", {}, "scenario · sensor"), el("td", {}, `${s.scenario} · ${s.sensor}`)),
          el("tr", {}, el("th", {}, "trained on"), el("td", {}, s.trained_on)),
          el("tr", {}, el("th", {}, "sha256"), el("td", { class: "mono" }, s.sha256)),
          el("tr", {}, el("th", {}, "size"), el("td", {}, `${(s.size_bytes / 1e6).toFixed(2)} MB`))) : null,
        c ? el("table", {},
          el("tr", {}, ...["requests", "batches", "bad outputs", "runtime errors", "deadline exceeded"].map((h) => el("th", { class: "num" }, h))),
          el("tr", {}, ...[c.requests, c.batches, c.bad_outputs, c.runtime_errors, c.deadline_exceeded].map((v) => el("td", { class: "num" }, v)))) : null,
        el("table", {},
          el("tr", {}, el("th", {}, "version"), el("th", {}, "state"), el("th", {}, "sha256"), el("th", {}, "loaded"), el("th", {}, "error")),
          ...m.versions.map((v) => el("tr", { "data-version": v.version },
            el("td", { class: "num" }, v.version),
            el("td", { class: `state-${v.state}` }, v.state),
            el("td", { class: "mono", title: v.sha256 ?? "" }, short(v.sha256)),
            el("td", {}, when(v.loaded_at_ms)),
            el("td", {}, v.error ?? (v.file_present ? "" : "file missing")))))),
    );
  }
  refresh = setTimeout(() => show(me), 5000);
}

async function reloadModel(name) {
  try {
    const m = await api(`/v1/models/${encodeURIComponent(name)}/reload`, { method: "POST" });
    notice(`${name}: rescanned; serving version ${m.serving_version ?? "none"}.`, "info");
    show(route);
  } catch (e) {
    failed(e);
  }
}

// ---------------------------------------------------------------- jobs

function submitForm() {
  const input = (name, attrs = {}) => el("input", { name, id: `job-${name}`, ...attrs });
  const form = el("form", { class: "grid card", id: "submit-job" },
    el("label", { for: "job-sequence" }, "sequence (under the data root)"), input("sequence", { required: true, placeholder: "urban-demo" }),
    el("label", { for: "job-scenario" }, "scenario"),
    el("select", { name: "scenario", id: "job-scenario" }, el("option", {}, "localization"), el("option", {}, "slam")),
    el("label", { for: "job-frame_start" }, "first frame"), input("frame_start", { type: "number", min: 0, placeholder: "0" }),
    el("label", { for: "job-frame_end" }, "end frame (exclusive)"), input("frame_end", { type: "number", min: 1, placeholder: "all" }),
    el("label", { for: "job-stride" }, "stride"), input("stride", { type: "number", min: 1, placeholder: "server default (50)" }),
    el("label", { for: "job-samples" }, "Monte Carlo samples"), input("samples", { type: "number", min: 1, placeholder: "server default" }),
    el("label", { for: "job-icp_preset" }, "ICP preset"),
    el("select", { name: "icp_preset", id: "job-icp_preset" }, el("option", {}, "labelling"), el("option", {}, "accurate")),
    el("button", { type: "submit" }, "Submit labelling job"));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const f = new FormData(form);
    const labelling = { sequence: f.get("sequence"), scenario: f.get("scenario"), icp_preset: f.get("icp_preset") };
    for (const k of ["frame_start", "frame_end", "stride", "samples"]) {
      if (f.get(k) !== "") labelling[k] = Number(f.get(k));
    }
    try {
      const job = await api("/v1/jobs", { method: "POST", json: { labelling } });
      notice(`Job ${job.id} submitted: ${job.progress.total} frames.`, "info");
      show(route);
    } catch (e) {
      failed(e);
    }
  });
  return form;
}

async function cancelJob(id) {
  try {
    await api(`/v1/jobs/${id}/cancel`, { method: "POST" });
    notice(`Job ${id} cancelled.`, "info");
    show(route);
  } catch (e) {
    failed(e);
  }
}

const active = (state) => state === "queued" || state === "running";

async function jobsPage(me) {
  const { jobs } = await api("/v1/jobs?page_size=100");
  if (me !== route) return;
  // The form is drawn once per visit, so polling never takes the focus from it.
  let list = document.getElementById("jobs-list");
  if (!list) {
    list = el("div", { id: "jobs-list" });
    page().replaceChildren(el("h1", {}, "Jobs"), submitForm(), list);
  }
  const table = el("table", { id: "jobs" },
    el("tr", {}, ...["id", "kind", "sequence", "state", "progress", "done", "rate (items/s)", "ETA", "created", ""].map((h) => el("th", {}, h))),
    ...jobs.map((j) => {
      const p = j.progress;
      const kind = j.spec.kind;
      return el("tr", { "data-job": j.id, "data-state": j.state },
        el("td", { class: "num" }, j.id),
        el("td", {}, kind),
        el("td", {}, j.spec.sequence),
        el("td", { class: `state-${j.state}`, title: j.error ?? "" }, j.state),
        el("td", {}, progressBar(p)),
        el("td", { class: "num" }, `${p.done}/${p.total}${p.failed ? ` (${p.failed} failed)` : ""}`),
        el("td", { class: "num" }, p.rate ? fmt(p.rate) : "–"),
        el("td", { class: "num" }, active(j.state) && p.eta_seconds != null ? `${Math.round(p.eta_seconds)} s` : "–"),
        el("td", {}, when(j.created_at_ms)),
        el("td", {},
          active(j.state) ? el("button", { "data-cancel": j.id, onclick: () => cancelJob(j.id) }, "Cancel") : null,
          kind === "labelling" && p.done > 0 ? el("a", { href: `#/jobs/${j.id}/labels` }, "labels") : null,
          kind === "evaluation" ? el("a", { href: `#/evaluations/${j.id}` }, "result") : null));
    }));
  list.replaceChildren(jobs.length ? table : el("p", { class: "muted" }, "No jobs yet."));
  refresh = setTimeout(() => show(me), jobs.some((j) => active(j.state)) ? 1000 : 5000);
}

// ---------------------------------------------------------------- a line chart

/** An SVG line chart of `series` ({name, values, color}) over `x`. */
function chart(title, unit, x, series, { width = 560, height = 220 } = {}) {
  const pad = { l: 52, r: 12, t: 22, b: 28 };
  const all = series.flatMap((s) => s.values).filter(Number.isFinite);
  const ymax = Math.max(...all, 1e-12) * 1.08;
  const [x0, x1] = [Math.min(...x), Math.max(...x, Math.min(...x) + 1)];
  const px = (v) => pad.l + ((v - x0) / (x1 - x0)) * (width - pad.l - pad.r);
  const py = (v) => height - pad.b - (v / ymax) * (height - pad.t - pad.b);
  const svg = el("svg", { class: "chart", width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": title },
    el("text", { x: pad.l, y: 14 }, `${title} (${unit})`),
    el("line", { x1: pad.l, y1: height - pad.b, x2: width - pad.r, y2: height - pad.b, stroke: "#999" }),
    el("line", { x1: pad.l, y1: pad.t, x2: pad.l, y2: height - pad.b, stroke: "#999" }),
    el("text", { x: 4, y: py(ymax / 1.08) + 4 }, fmt(ymax / 1.08)),
    el("text", { x: 4, y: height - pad.b }, "0"),
    el("text", { x: pad.l, y: height - 8 }, `frame ${x0}`),
    el("text", { x: width - pad.r - 60, y: height - 8 }, `frame ${x1}`));
  series.forEach((s, i) => {
    const points = x.map((xv, k) => `${px(xv).toFixed(1)},${py(s.values[k]).toFixed(1)}`).join(" ");
    svg.append(el("polyline", { points, fill: "none", stroke: s.color, "stroke-width": 1.6, "data-series": s.name }),
      el("text", { x: width - pad.r - 150 + 50 * i, y: 14, style: { fill: s.color } }, s.name));
  });
  return svg;
}

// ---------------------------------------------------------------- labels of a job

async function labelsPage(me, id) {
  const [job, labels] = [await api(`/v1/jobs/${id}`), []];
  let token = null;
  do {
    const q = token ? `&page_token=${token}` : "";
    const pageOf = await api(`/v1/jobs/${id}/labels?page_size=1000${q}`);
    labels.push(...pageOf.labels);
    token = pageOf.next_page_token;
  } while (token);
  if (me !== route) return;
  const s = labels.map((l) => sigmas(l.covariance));
  const frames = labels.map((l) => l.frame);
  const col = (i) => s.map((v) => v[i]);
  const root = page();
  root.replaceChildren(
    el("h1", {}, `Labels of job ${id}`),
    el("p", { class: "muted" }, `${job.spec.sequence} · ${job.spec.label?.scenario ?? job.state} · ${labels.length} of ${job.progress.total} frames labelled; σ of the Monte Carlo ICP error per frame (sensor frame).`),
  );
  if (labels.length === 0) {
    root.append(el("p", {}, "No labels yet."));
  } else {
    root.append(
      el("div", { class: "plots" },
        chart("σ translation", "cm", frames, [
          { name: "x", values: col(0), color: "#d62728" }, { name: "y", values: col(1), color: "#2ca02c" }, { name: "z", values: col(2), color: "#1f77b4" }]),
        chart("σ rotation", "deg", frames, [
          { name: "roll", values: col(3), color: "#d62728" }, { name: "pitch", values: col(4), color: "#2ca02c" }, { name: "yaw", values: col(5), color: "#1f77b4" }])),
      el("table", { id: "labels" },
        el("tr", {}, ...["frame", "σx cm", "σy cm", "σz cm", "σroll °", "σpitch °", "σyaw °", "samples", "converged", "outliers"].map((h) => el("th", { class: "num" }, h))),
        ...labels.map((l, k) => el("tr", { "data-frame": l.frame },
          el("td", { class: "num" }, l.frame),
          ...s[k].map((v) => el("td", { class: "num" }, fmt(v))),
          el("td", { class: "num" }, l.sample_count),
          el("td", { class: "num" }, `${(100 * l.converged_fraction).toFixed(0)} %`),
          el("td", { class: "num" }, l.outlier_fraction == null ? "–" : `${(100 * l.outlier_fraction).toFixed(0)} %`)))));
  }
  if (active(job.state)) refresh = setTimeout(() => show(me), 2000);
}

// ---------------------------------------------------------------- evaluations

async function evaluationsPage(me) {
  const { evaluations } = await api("/v1/evaluations?page_size=100");
  if (me !== route) return;
  page().replaceChildren(
    el("h1", {}, "Evaluations"),
    el("p", { class: "muted" }, "Odometry → predicted covariances → EKF → APE/RPE, against a fixed covariance (submit with scancov evaluate --server or POST /v1/evaluations)."),
    evaluations.length === 0 ? el("p", {}, "No evaluations yet.") :
      el("table", { id: "evaluations" },
        el("tr", {}, ...["id", "sequence", "state", "progress", "created", "APE improvement", "RPE improvement"].map((h) => el("th", {}, h))),
        ...evaluations.map((v) => el("tr", { "data-evaluation": v.id },
          el("td", { class: "num" }, el("a", { href: `#/evaluations/${v.id}` }, v.id)),
          el("td", {}, v.spec.sequence),
          el("td", { class: `state-${v.state}` }, v.state),
          el("td", {}, progressBar(v.progress)),
          el("td", {}, when(v.created_at_ms)),
          el("td", { class: "num" }, v.result?.improvement ? `${v.result.improvement.ape_percent.toFixed(1)} %` : "–"),
          el("td", { class: "num" }, v.result?.improvement ? `${v.result.improvement.rpe_percent.toFixed(1)} %` : "–")))));
  if (evaluations.some((v) => active(v.state))) refresh = setTimeout(() => show(me), 2000);
}

async function evaluationPage(me, id) {
  const v = await api(`/v1/evaluations/${id}`);
  if (me !== route) return;
  const root = page();
  root.replaceChildren(el("h1", {}, `Evaluation ${id}: ${v.spec.sequence}`));
  const r = v.result;
  if (!r) {
    root.append(el("p", {}, `${v.state}${v.error ? `: ${v.error}` : ""}`), progressBar(v.progress));
    if (active(v.state)) refresh = setTimeout(() => show(me), 2000);
    return;
  }
  root.append(
    el("p", { class: "muted" }, `${r.frames} frames · windows of ${r.window} · ${r.scenario} · model ${r.model.name} v${r.model.version} · fused as ${r.measurement}${r.wheel_speed ? " with wheel speed" : ""}`),
    el("h2", {}, "Table III: mean over windows of the RMSE"),
    el("table", { id: "table3" },
      el("tr", {}, ...["run", "APE trans. (m)", "RPE trans. (m)", "APE rot. (°)", "RPE rot. (°)", "whole APE (m)", "mean NIS"].map((h) => el("th", { class: "num" }, h))),
      ...r.runs.map((run) => el("tr", { "data-run": run.name },
        el("td", {}, run.name),
        el("td", { class: "num" }, fmt(run.windows.mean_ape_translation_rmse, 4)),
        el("td", { class: "num" }, fmt(run.windows.mean_rpe_translation_rmse, 4)),
        el("td", { class: "num" }, fmt(run.windows.mean_ape_rotation_rmse * DEG, 4)),
        el("td", { class: "num" }, fmt(run.windows.mean_rpe_rotation_rmse * DEG, 4)),
        el("td", { class: "num" }, fmt(run.whole.ape_translation.rmse, 4)),
        el("td", { class: "num" }, fmt(run.mean_nis, 3))))),
    r.improvement ? el("p", { id: "improvement" },
      `per-frame over fixed: APE ${r.improvement.ape_percent.toFixed(2)} %, RPE ${r.improvement.rpe_percent.toFixed(2)} % (positive: better); `,
      `better in ${r.improvement.windows_better_ape} / ${r.improvement.windows.length} windows (APE)`) : null,
    el("h2", {}, "Plots"));
  const plots = el("div", { class: "plots" });
  root.append(plots);
  for (const name of v.plots) {
    // The plots need the key too, so they are fetched and shown as blobs, not linked.
    const response = await api(`/v1/evaluations/${id}/plots/${name}.svg`, { raw: true });
    const url = URL.createObjectURL(await response.blob());
    if (me !== route) return;
    plots.append(el("figure", {}, el("img", { src: url, alt: name, "data-plot": name }), el("figcaption", {}, name)));
  }
}

// ---------------------------------------------------------------- try a scan

/** Eigen-decomposition of a symmetric 3×3 matrix (Jacobi): values descending, vectors as columns. */
function eigSym3(a) {
  const m = a.map((r) => r.slice());
  const v = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  for (let sweep = 0; sweep < 50; sweep++) {
    const off = m[0][1] ** 2 + m[0][2] ** 2 + m[1][2] ** 2;
    if (off < 1e-30 * (m[0][0] ** 2 + m[1][1] ** 2 + m[2][2] ** 2 + 1e-300)) break;
    for (const [p, q] of [[0, 1], [0, 2], [1, 2]]) {
      if (m[p][q] === 0) continue;
      const theta = (m[q][q] - m[p][p]) / (2 * m[p][q]);
      const t = Math.sign(theta || 1) / (Math.abs(theta) + Math.sqrt(theta * theta + 1));
      const c = 1 / Math.sqrt(t * t + 1), s = t * c;
      for (let k = 0; k < 3; k++) {
        const mkp = m[k][p], mkq = m[k][q];
        m[k][p] = c * mkp - s * mkq;
        m[k][q] = s * mkp + c * mkq;
      }
      for (let k = 0; k < 3; k++) {
        const mpk = m[p][k], mqk = m[q][k];
        m[p][k] = c * mpk - s * mqk;
        m[q][k] = s * mpk + c * mqk;
      }
      for (let k = 0; k < 3; k++) {
        const vkp = v[k][p], vkq = v[k][q];
        v[k][p] = c * vkp - s * vkq;
        v[k][q] = s * vkp + c * vkq;
      }
    }
  }
  const order = [0, 1, 2].sort((i, j) => m[j][j] - m[i][i]);
  return { values: order.map((i) => m[i][i]), vectors: order.map((i) => [v[0][i], v[1][i], v[2][i]]) };
}

/** 1, 2 or 5 × 10^k, the largest not above `v`. */
function niceBelow(v) {
  const p = 10 ** Math.floor(Math.log10(v));
  return [5, 2, 1].map((m) => m * p).find((n) => n <= v) ?? p;
}

const CHI2_2D_95 = 5.991; // χ²₂ at 0.95: the 95 % ellipse of a 2-D Gaussian

function drawScan(stage, report) {
  const size = 640, half = size / 2;
  const { x, y } = report.preview;
  // The view holds 98 % of the points (a few far returns would shrink everything else).
  const radii = x.map((xv, i) => Math.max(Math.abs(xv), Math.abs(y[i]))).sort((a, b) => a - b);
  const extent = Math.max(radii[Math.floor(0.98 * (radii.length - 1))] ?? 10, 1) * 1.05;
  const scale = half / extent; // px per metre; x to the right, y up
  const canvas = el("canvas", { width: size, height: size });
  const g = canvas.getContext("2d");
  g.fillStyle = "#51607a";
  for (let i = 0; i < x.length; i++) g.fillRect(half + x[i] * scale, half - y[i] * scale, 1.2, 1.2);

  const c = rows6(report.covariance);
  const sxx = c[0][0], syy = c[1][1], sxy = c[0][1];
  const mean = (sxx + syy) / 2, diff = Math.sqrt(((sxx - syy) / 2) ** 2 + sxy ** 2);
  const l1 = mean + diff, l2 = Math.max(mean - diff, 0);
  const angle = Math.atan2(l1 - sxx, sxy || 1e-300) ; // direction of the major axis
  const major = Math.sqrt(CHI2_2D_95 * l1), minor = Math.sqrt(CHI2_2D_95 * l2); // m
  // Centimetre ellipses on a 100 m view are invisible: magnify to about a quarter of the view.
  const magnify = niceBelow((0.25 * extent) / Math.max(major, 1e-9));
  const weak = eigSym3([0, 1, 2].map((i) => [0, 1, 2].map((j) => c[i][j])));
  const w = weak.vectors[0];
  const wxy = Math.hypot(w[0], w[1]);
  const arrow = 1.25 * major * magnify * scale; // px; the line's length shows how much of it lies in x-y
  const overlay = el("svg", { class: "overlay", width: size, height: size, viewBox: `0 0 ${size} ${size}` },
    el("ellipse", {
      id: "cov-ellipse", cx: half, cy: half, rx: (major * magnify * scale).toFixed(2), ry: (minor * magnify * scale).toFixed(2),
      transform: `rotate(${(-angle * DEG).toFixed(2)} ${half} ${half})`, fill: "rgba(214,39,40,0.18)", stroke: "#d62728", "stroke-width": 2,
      "data-major-m": major, "data-minor-m": minor, "data-magnify": magnify,
    }),
    wxy > 0.05 ? el("line", {
      id: "weakest-direction", x1: half - arrow * w[0], y1: half + arrow * w[1],
      x2: half + arrow * w[0], y2: half - arrow * w[1], stroke: "#111", "stroke-width": 2, "stroke-dasharray": "6 4",
    }) : null,
    el("circle", { cx: half, cy: half, r: 3, fill: "#111" }),
    el("text", { x: 8, y: 18, style: { fontSize: "12px" } }, `95 % x-y ellipse ×${magnify} · view ±${extent.toFixed(0)} m · x right, y up`));
  stage.replaceChildren(canvas, overlay);
  return { weakest: w, weakestSigma: Math.sqrt(Math.max(weak.values[0], 0)), magnify };
}

async function tryPage(me) {
  const { models } = await api("/v1/models");
  if (me !== route) return;
  const ready = models.filter((m) => m.ready);
  const form = el("form", { class: "grid card", id: "try-form" },
    el("label", { for: "try-model" }, "model"),
    el("select", { id: "try-model", name: "model" }, ...ready.map((m) => el("option", { value: m.name }, `${m.name} (v${m.serving_version})`))),
    el("label", { for: "try-file" }, "scan (.bin KITTI, .pcd, .ply)"),
    el("input", { id: "try-file", name: "scan", type: "file", accept: ".bin,.pcd,.ply", required: true }),
    el("button", { type: "submit" }, "Predict"));
  const stage = el("div", { class: "stage", id: "scan-stage" });
  const facts = el("div", { id: "prediction" });
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const file = document.getElementById("try-file").files[0];
    const model = document.getElementById("try-model").value;
    if (!file || !model) return;
    const ext = file.name.split(".").pop().toLowerCase();
    const layout = { bin: "xyzi", pcd: "pcd", ply: "ply" }[ext];
    if (!layout) {
      notice(`${file.name}: the dashboard takes .bin, .pcd or .ply files`);
      return;
    }
    notice("");
    facts.replaceChildren(el("p", { class: "muted" }, `Predicting ${file.name}…`));
    try {
      const report = await api(`/v1/models/${encodeURIComponent(model)}/predict?layout=${layout}&preview=40000`, {
        method: "POST", body: file, headers: { "content-type": "application/octet-stream" },
      });
      const drawn = drawScan(stage, report);
      const s = sigmas(report.covariance);
      const w = drawn.weakest.map((v) => v.toFixed(2)).join(", ");
      facts.replaceChildren(
        el("table", {},
          el("tr", {}, ...["σx cm", "σy cm", "σz cm", "σroll °", "σpitch °", "σyaw °"].map((h) => el("th", { class: "num" }, h))),
          el("tr", {}, ...s.map((v) => el("td", { class: "num" }, fmt(v))))),
        el("p", { id: "weakest" }, `Weakest translation direction (sensor x, y, z): (${w}), σ = ${fmt(drawn.weakestSigma * 100)} cm.`),
        el("p", {}, `outlier probability: ${report.outlier_probability == null ? "– (the model has no outlier head)" : fmt(report.outlier_probability)}`),
        el("p", { class: "muted" }, `${file.name}: ${report.counts.input} points, ${report.points_used} used · ${report.model.name} v${report.model.version} (${report.model.arch}) · ${report.timings_ms.total.toFixed(1)} ms`));
    } catch (e) {
      facts.replaceChildren();
      failed(e);
    }
  });
  page().replaceChildren(
    el("h1", {}, "Try a scan"),
    ready.length ? form : el("p", {}, "No model is ready."),
    el("div", { class: "scan-view" }, stage, facts));
}

// ---------------------------------------------------------------- routing

const pages = [
  [/^#\/models$/, "models", modelsPage],
  [/^#\/jobs$/, "jobs", jobsPage],
  [/^#\/jobs\/(\d+)\/labels$/, "jobs", labelsPage],
  [/^#\/evaluations$/, "evaluations", evaluationsPage],
  [/^#\/evaluations\/(\d+)$/, "evaluations", evaluationPage],
  [/^#\/try$/, "try", tryPage],
];

/** Draws the page of the current hash; `me` is the navigation it belongs to. */
async function show(me) {
  if (me !== route) return;
  clearTimeout(refresh);
  const hash = location.hash || "#/models";
  const found = pages.find(([re]) => re.test(hash));
  if (!found) {
    page().replaceChildren(el("h1", {}, "Not found"), el("p", {}, `No page ${hash}.`));
    return;
  }
  const [re, nav, draw] = found;
  for (const a of document.querySelectorAll("nav a")) a.classList.toggle("active", a.dataset.page === nav);
  try {
    await draw(me, ...hash.match(re).slice(1));
  } catch (e) {
    if (me === route) {
      failed(e);
      if (page().textContent === "Loading…") page().replaceChildren();
    }
  }
}

function navigate() {
  route += 1;
  notice("");
  page().replaceChildren(el("p", { class: "muted" }, "Loading…"));
  show(route);
}

window.addEventListener("hashchange", navigate);
document.addEventListener("DOMContentLoaded", () => {
  const form = document.getElementById("key-form");
  const input = document.getElementById("key");
  input.value = localStorage.getItem(KEY) ?? "";
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    localStorage.setItem(KEY, input.value.trim());
    form.classList.remove("wanted");
    navigate();
  });
  document.getElementById("key-forget").addEventListener("click", () => {
    localStorage.removeItem(KEY);
    input.value = "";
    navigate();
  });
  navigate();
});
