// The budget explorer: a form that posts to the public API and shows the result.
// Plain script, no build step, no library, no outside host: every request goes to this
// server's public routes (/openapi.json, /v1/...), the same ones the clients use.
"use strict";

const $ = (id) => document.getElementById(id);
const state = {
  token: sessionStorage.getItem("telluric-rv-token") || "",
  starParams: false,      // the schema's `star` accepts {teff_k, logg, m_h, vsini_km_s}
  formats: {},            // OpenAPI path -> the download formats it offers ("csv", "ecsv")
  job: null,              // the job being followed
  cancelled: false,
  methods: [],            // [{id, title}]
  budget: null,
  request: null,          // the request of the budget shown
};

// ------------------------------------------------------------------ the API

class ApiError extends Error {
  constructor(status, problem, headers) {
    super((problem && (problem.detail || problem.title)) || `HTTP ${status}`);
    this.status = status;
    this.problem = problem || {};
    this.headers = headers;
  }
}

function authHeaders() {
  return state.token ? { Authorization: `Bearer ${state.token}` } : {};
}

async function api(path, options = {}) {
  const init = { ...options, headers: { Accept: "application/json", ...authHeaders(), ...(options.headers || {}) } };
  if (options.json !== undefined) {
    init.method = init.method || "POST";
    init.body = JSON.stringify(options.json);
    init.headers["Content-Type"] = "application/json";
  }
  const response = await fetch(path, init);
  const type = response.headers.get("content-type") || "";
  const body = type.includes("json") ? await response.json() : await response.text();
  if (response.status === 401) {
    askToken(state.token ? "the token was not accepted; enter it again" : "");
  }
  if (!response.ok) throw new ApiError(response.status, typeof body === "object" ? body : { detail: body }, response.headers);
  return { status: response.status, headers: response.headers, body };
}

async function apiBlobUrl(path) {
  const response = await fetch(path, { headers: authHeaders() });
  if (!response.ok) {
    const type = response.headers.get("content-type") || "";
    throw new ApiError(response.status, type.includes("json") ? await response.json() : {}, response.headers);
  }
  return URL.createObjectURL(await response.blob());
}

// ------------------------------------------------------------------ token

function askToken(message) {
  $("auth").hidden = false;
  $("auth-error").textContent = message || "";
  $("token").focus();
}

$("auth-form").addEventListener("submit", (event) => {
  event.preventDefault();
  state.token = $("token").value.trim();
  sessionStorage.setItem("telluric-rv-token", state.token);
  $("auth").hidden = true;
  init();
});

// ------------------------------------------------------------------ page load

function fillSelect(select, items, chosen) {
  select.replaceChildren(...items.map(([value, text]) => new Option(text, value, false, value === chosen)));
}

function schemaEnum(schema, name) {
  const def = ((schema.components || {}).schemas || {})[name] || {};
  return def.enum || [];
}

function detectCapabilities(schema) {
  const comps = (schema.components || {}).schemas || {};
  const star = ((comps.BudgetRequest || {}).properties || {}).star || {};
  const variants = [...(star.anyOf || []), ...(star.oneOf || [])];
  state.starParams = variants.some((v) => v.$ref && !/StarId$/.test(v.$ref) || v.type === "object");
  for (const [path, ops] of Object.entries(schema.paths || {})) {
    const text = JSON.stringify(ops);
    state.formats[path] = ["csv", "ecsv"].filter((f) => new RegExp(`\\b${f}\\b`).test(text));
  }
}

async function listOr(path, fallback) {
  try {
    return (await api(path)).body;
  } catch (err) {
    if (err.status === 401) throw err;
    return fallback;
  }
}

async function init() {
  let schema;
  try {
    schema = (await api("/openapi.json")).body;
  } catch (err) {
    if (err.status !== 401) showProblem(err);
    return;
  }
  detectCapabilities(schema);
  const stars = await listOr("/v1/stars", schemaEnum(schema, "StarId").map((id) => ({ id })));
  const sites = await listOr("/v1/sites", schemaEnum(schema, "SiteId").map((id) => ({ id })));
  const instruments = await listOr("/v1/instruments", []);
  state.methods = await listOr("/v1/methods", schemaEnum(schema, "Method").map((id) => ({ id, title: id })));
  const starText = (s) => (s.teff_k ? `${s.id} (Teff ${s.teff_k} K, log g ${s.logg}, [M/H] ${s.mh ?? s.m_h ?? 0})`
    : s.kind === "upload" ? `${s.id} (uploaded, ${s.min_nm.toFixed(1)}-${s.max_nm.toFixed(1)} nm)` : s.id);
  fillSelect($("star"), stars.map((s) => [s.id, starText(s)]), "M2V");
  fillSelect($("site"), sites.map((s) => [s.id, s.name ? `${s.id} (${s.name})` : s.id]), "kitt_peak");
  fillSelect($("mismatch_site"), sites.map((s) => [s.id, s.name ? `${s.id} (${s.name})` : s.id]), "maunakea");
  fillSelect($("instrument"), [["", "custom (below)"], ...instruments.map((i) =>
    [i.id, `${i.id} (${i.min_nm}-${i.max_nm} nm, R ${i.resolving_power ?? "?"})`])], "");
  $("star-params").hidden = !state.starParams;
  $("methods-list").replaceChildren(...state.methods.map((m) => {
    const div = document.createElement("div");
    div.className = "check";
    const box = Object.assign(document.createElement("input"), { type: "checkbox", id: `method_${m.id}`, value: m.id, checked: true });
    const label = Object.assign(document.createElement("label"), { htmlFor: box.id, textContent: m.title || m.id });
    div.append(box, label);
    return div;
  }));
  $("compute").disabled = false;
  $("sweep").disabled = false;
}

$("instrument").addEventListener("change", () => {
  const custom = $("instrument").value === "";
  for (const id of ["resolving_power", "sampling_px_per_resel", "coverage_min_nm", "coverage_max_nm", "coverage_n_orders"]) {
    $(id).disabled = !custom;
  }
});
$("exposure_on").addEventListener("change", () => { $("exposure-fields").hidden = !$("exposure_on").checked; });

// ------------------------------------------------------------------ the request

function num(id) {
  const v = $(id).value.trim();
  return v === "" ? undefined : Number(v);
}

function parseRanges(text) {
  return text.split(/[,\s]+/).filter(Boolean).map((item) => {
    const m = /^(\d+(?:\.\d*)?)-(\d+(?:\.\d*)?)$/.exec(item);
    return m ? { min_nm: Number(m[1]), max_nm: Number(m[2]) } : { preset: item };
  });
}

function prune(obj) {
  for (const [k, v] of Object.entries(obj)) {
    if (v === undefined) delete obj[k];
    else if (v && typeof v === "object" && !Array.isArray(v)) prune(v);
  }
  return obj;
}

function buildRequest() {
  const body = {
    // an uploaded spectrum (POST /v1/stars, listed with kind "upload") is named as {upload: id}
    star: $("star").value.startsWith("upload-") ? { upload: $("star").value } : $("star").value,
    star_source: $("star_source").value,
    site: $("site").value,
    mismatch_site: $("mismatch_site").value,
    nights: { n_nights: num("n_nights"), bc_amplitude_km_s: num("bc_amplitude_km_s"), seed: num("seed") },
    snr_photon: num("snr_photon"),
    snr_weights: num("snr_weights"),
    methods: state.methods.map((m) => m.id).filter((id) => $(`method_${id}`).checked),
  };
  if (state.starParams && ["teff_k", "logg", "m_h", "vsini_km_s"].some((id) => $(id).value.trim() !== "")) {
    body.star = { teff_k: num("teff_k"), logg: num("logg"), m_h: num("m_h"), vsini_km_s: num("vsini_km_s") };
  }
  if ($("instrument").value) {
    body.instrument = $("instrument").value;
  } else {
    body.resolving_power = num("resolving_power");
    body.sampling_px_per_resel = num("sampling_px_per_resel");
    body.coverage = { min_nm: num("coverage_min_nm"), max_nm: num("coverage_max_nm"), n_orders: num("coverage_n_orders") };
  }
  const ranges = parseRanges($("ranges").value);
  if (ranges.length) body.ranges = ranges;
  // a real target (both coordinates; one alone is sent as it is, for the server's 422 to name)
  if ($("target_ra_deg").value.trim() !== "" || $("target_dec_deg").value.trim() !== "") {
    body.nights.target = { ra_deg: num("target_ra_deg"), dec_deg: num("target_dec_deg") };
  }
  const start = $("nights_start").value.trim();
  if (start) body.nights.start = start;
  body.nights.max_airmass = num("max_airmass");
  if (num("target_precision_m_s") !== undefined) body.target_precision_m_s = num("target_precision_m_s");
  if ($("exposure_on").checked) {
    body.exposure = { band: $("exp_band").value };
    for (const f of ["magnitude", "aperture_m", "obstruction_m", "throughput", "exposure_s", "read_noise_e", "dark_e_s", "spatial_px"]) {
      body.exposure[f] = num(`exp_${f}`);
    }
  }
  return prune(body);
}

// ------------------------------------------------------------------ problems

function clearProblems() {
  $("problem").hidden = true;
  $("problem").replaceChildren();
  for (const el of document.querySelectorAll(".field-error[data-for]")) el.remove();
  for (const el of document.querySelectorAll("[aria-invalid]")) {
    el.removeAttribute("aria-invalid");
    el.classList.remove("invalid");
    el.removeAttribute("aria-describedby");
  }
}

function fieldElements(field) {
  const f = field.replace(/^base\./, "");
  const all = [...document.querySelectorAll("#design [data-field]")];
  const exact = all.filter((el) => f === el.dataset.field || f.startsWith(el.dataset.field + "."));
  if (exact.length) {
    const longest = Math.max(...exact.map((el) => el.dataset.field.length));
    return exact.filter((el) => el.dataset.field.length === longest);
  }
  return all.filter((el) => el.dataset.field.startsWith(f + "."));  // a whole object: all its inputs
}

function markField(field, message) {
  const els = fieldElements(field);
  els.forEach((el, i) => {
    el.setAttribute("aria-invalid", "true");
    el.classList.add("invalid");
    if (i > 0) return;
    const note = document.createElement(el.tagName === "FIELDSET" ? "p" : "span");
    note.className = "field-error";
    note.dataset.for = field;
    note.id = `error-${el.id || "field"}-${Math.random().toString(36).slice(2, 8)}`;
    note.textContent = `${field}: ${message}`;
    el.setAttribute("aria-describedby", note.id);
    if (el.tagName === "FIELDSET") el.append(note); else el.after(note);
  });
  return els.length > 0;
}

function say(parent, tag, text) {
  const el = document.createElement(tag);
  el.textContent = text;
  parent.append(el);
  return el;
}

function showProblem(err) {
  const box = $("problem");
  box.replaceChildren();
  box.hidden = false;
  const p = err.problem || {};
  const status = err.status || p.status;
  box.dataset.status = status || "";
  say(box, "strong", `${p.title || "Error"}${status ? ` (${status})` : ""}`);
  if (status === 422 && Array.isArray(p.errors)) {
    say(box, "p", "Fix the marked field(s) and compute again:");
    const list = document.createElement("ul");
    for (const e of p.errors) {
      const placed = markField(e.field, e.message);
      say(list, "li", `${e.field}: ${e.message}${placed ? "" : " (not a field of this form)"}`);
    }
    box.append(list);
  } else if (status === 429) {
    const after = (err.headers && err.headers.get("Retry-After")) || p.retry_after_s;
    say(box, "p", `The server is busy: ${p.detail || ""}`);
    say(box, "p", `Retry in ${after} s${after ? ` (at ${new Date(Date.now() + 1000 * after).toLocaleTimeString()})` : ""}.`);
  } else if (status === 503) {
    say(box, "p", p.detail || "The service is not ready.");
    if (p.type && /data-missing/.test(p.type) || p.missing) {
      say(box, "p", "A data product this budget reads is not built, and no job builds it. On the server "
        + "run the command named for each (or start it with `telluric-rv serve --analytic-inputs` for the "
        + "demo mode).");
      if (Array.isArray(p.products) && p.products.length) {
        const list = document.createElement("ul");
        for (const d of p.products) say(list, "li", `${d.id} (${d.state}): ${d.build}`);
        box.append(list);
      } else if (Array.isArray(p.missing) && p.missing.length) say(box, "p", `Missing: ${p.missing.join(", ")}`);
    }
    const after = err.headers && err.headers.get("Retry-After");
    if (after) say(box, "p", `Retry in ${after} s.`);
  } else if (status === 401) {
    say(box, "p", p.detail || "A bearer token is required.");
  } else {
    say(box, "p", p.detail || err.message || String(err));
    if (p.incident) say(box, "p", `Incident: ${p.incident}`);
  }
  box.focus();
}

// ------------------------------------------------------------------ budgets and jobs

function setProgress(job) {
  $("job").hidden = false;
  $("job-progress").value = job.progress || 0;
  const pct = Math.round(100 * (job.progress || 0));
  $("job-status").textContent = `${job.state}: ${job.stage}${job.message ? ` (${job.message})` : ""}, ${pct} %`;
}

async function follow(job) {
  state.job = job;
  state.cancelled = false;
  $("cancel").disabled = false;
  setProgress(job);
  while (job.state === "queued" || job.state === "running") {
    job = (await api(`/v1/jobs/${job.job_id}?wait=5`)).body;  // long poll: answers when the job ends
    if (state.job === null || state.job.job_id !== job.job_id) return null;
    setProgress(job);
  }
  $("cancel").disabled = true;
  state.job = null;
  if (job.state === "done") return (await api(job.result_url || `/v1/jobs/${job.job_id}/result`)).body;
  const p = job.problem || {};
  throw new ApiError(p.status || 500, p, null);
}

$("cancel").addEventListener("click", async () => {
  const job = state.job;
  if (!job) return;
  $("cancel").disabled = true;
  state.cancelled = true;
  try {
    const out = (await api(`/v1/jobs/${job.job_id}`, { method: "DELETE" })).body;
    // the answer is final: stop following (the long poll in flight may have ended first)
    if (state.job && state.job.job_id === job.job_id) state.job = null;
    $("job-progress").value = out.progress || 0;
    $("job-status").textContent = out.state;
  } catch (err) {
    showProblem(err);
  }
});

async function compute(event) {
  event.preventDefault();
  clearProblems();
  $("compute").disabled = true;
  $("result").hidden = true;
  try {
    const request = buildRequest();
    state.request = request;
    const answer = await api("/v1/budgets", { json: request });
    let budget = answer.body;
    let jobId = null;
    if (answer.status === 202) {
      jobId = budget.job_id;
      budget = await follow(budget);
    } else {
      $("job").hidden = false;
      $("job-progress").value = 1;
      $("job-status").textContent = "done: served from the cache";
    }
    if (budget) await showResult(budget, jobId);
  } catch (err) {
    if (!(state.cancelled && err.status === 409)) showProblem(err);
    else $("job-status").textContent = "cancelled";
  } finally {
    $("compute").disabled = false;
  }
}

// ------------------------------------------------------------------ the result

function fmt(v, digits = 3) {
  if (v === null || v === undefined) return "n/a";
  if (v === 0) return "0";
  return Math.abs(v) >= 1000 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(2) : v.toPrecision(digits);
}

function rangeSpec(r) {
  return `${r.min_nm}-${r.max_nm}`;
}

function methodTitle(id) {
  const m = state.methods.find((x) => x.id === id);
  return m ? m.title : id;
}

function apiLink(parent, href, text, filename) {
  const a = document.createElement("a");
  a.href = href;
  a.textContent = text;
  a.addEventListener("click", async (event) => {
    if (!state.token || href.startsWith("blob:")) return;  // a plain link works without a token
    event.preventDefault();
    const url = await apiBlobUrl(href);
    Object.assign(document.createElement("a"), { href: url, download: filename }).click();
  });
  if (href.startsWith("blob:")) a.download = filename;
  parent.append(a, " ");
  return a;
}

function renderTable(budget) {
  const methods = [...new Set(budget.ranges.flatMap((r) => Object.keys(r.methods)))];
  const head = document.createElement("tr");
  for (const h of ["Range", "nm", "Orders", "Photon limit"]) say(head, "th", h).scope = "col";
  for (const m of methods) say(head, "th", methodTitle(m)).scope = "col";
  $("budget-table").tHead.replaceChildren(head);
  const rows = budget.ranges.map((r) => {
    const tr = document.createElement("tr");
    say(tr, "th", r.name).scope = "row";
    say(tr, "td", `${r.min_nm}-${r.max_nm}`);
    say(tr, "td", String(r.n_orders));
    const photon = say(tr, "td", fmt(r.photon_limited_m_s));
    photon.dataset.range = r.name;
    photon.dataset.method = "photon";
    for (const m of methods) {
      const b = r.methods[m];
      const td = say(tr, "td", b ? fmt(b.rms_m_s) : "");
      td.dataset.range = r.name;
      td.dataset.method = m;
      if (b && b.rms_ci68_m_s) td.title = `68 %: ${b.rms_ci68_m_s.map((x) => fmt(x)).join(" to ")}`;
    }
    return tr;
  });
  $("budget-table").tBodies[0].replaceChildren(...rows);
  return methods;
}

function renderNights(budget) {
  // with a target: the nights' start (the season's, when none was given) and the skipped nights
  const meta = $("nights-meta");
  meta.hidden = budget.nights_start === undefined && budget.nights_skipped === undefined;
  if (meta.hidden) return;
  const n = (state.request && state.request.nights && state.request.nights.n_nights) || 365;
  const parts = [];
  if (budget.nights_start !== undefined) {
    const given = state.request && state.request.nights && state.request.nights.start;
    parts.push(`Nights from ${budget.nights_start}${given ? "" : " (the target's season)"}`);
  }
  if (budget.nights_skipped !== undefined) {
    parts.push(`${budget.nights_skipped} of ${n} nights skipped (the target could not be observed), `
      + `${n - budget.nights_skipped} observed`);
  }
  meta.textContent = `${parts.join("; ")}.`;
  meta.dataset.start = budget.nights_start || "";
  meta.dataset.skipped = budget.nights_skipped ?? "";
}

function precisionText(t) {
  if (!t.reachable) return `not reachable: telluric floor ${fmt(t.telluric_floor_m_s)} m/s`;
  const exposure = t.exposure_s !== null && t.exposure_s !== undefined ? `, exposure ${fmt(t.exposure_s)} s` : "";
  return `SNR ${fmt(t.snr)}${exposure}`;
}

function renderPrecision(budget, methods) {
  // the inverse question: per range and method, the SNR (and exposure) that reaches the target
  const table = $("precision-table");
  const any = budget.ranges.some((r) => Object.values(r.methods).some((b) => b.for_target));
  table.hidden = !any;
  if (!any) return;
  const target = budget.ranges.flatMap((r) => Object.values(r.methods)).find((b) => b.for_target).for_target.target_m_s;
  $("precision-caption").textContent = `What reaches ${fmt(target)} m/s (photon and telluric in quadrature), `
    + "per range and method";
  const head = document.createElement("tr");
  say(head, "th", "Range").scope = "col";
  for (const m of methods) say(head, "th", methodTitle(m)).scope = "col";
  table.tHead.replaceChildren(head);
  table.tBodies[0].replaceChildren(...budget.ranges.map((r) => {
    const tr = document.createElement("tr");
    say(tr, "th", r.name).scope = "row";
    for (const m of methods) {
      const t = r.methods[m] && r.methods[m].for_target;
      const td = say(tr, "td", t ? precisionText(t) : "");
      td.dataset.range = r.name;
      td.dataset.method = m;
      if (t) {
        td.dataset.reachable = String(t.reachable);
        if (t.note) td.title = t.note;
      }
    }
    return tr;
  }));
}

async function showResult(budget, jobId) {
  state.budget = budget;
  $("result").hidden = false;
  const sid = budget.simulation_id;
  $("result-meta").textContent = `Simulation ${sid}, engine ${budget.provenance.engine_version}. `
    + "SNR is per detector pixel. Values in m/s.";
  const methods = renderTable(budget);
  renderNights(budget);
  renderPrecision(budget, methods);
  $("warnings").replaceChildren(...budget.warnings.map((w) => { const li = document.createElement("li"); li.textContent = w; return li; }));
  const dl = $("downloads");
  dl.replaceChildren("Download: ");
  const json = URL.createObjectURL(new Blob([JSON.stringify(budget, null, 2)], { type: "application/json" }));
  apiLink(dl, json, "budget JSON", `budget-${sid}.json`);
  if (jobId) apiLink(dl, `/v1/jobs/${jobId}/result`, "budget JSON (job result)", `budget-${sid}.json`);
  const snr = $("snr_photon").value || 100;
  apiLink(dl, `/v1/simulations/${sid}`, "simulation JSON", `simulation-${sid}.json`);
  // CSV (and ECSV) wherever the schema says a route offers it
  const tables = [
    ["budget", "/v1/jobs/{job_id}/result", jobId && `/v1/jobs/${jobId}/result?`],
    ["orders", "/v1/simulations/{simulation_id}/orders", `/v1/simulations/${sid}/orders?snr=${snr}&`],
    ["nights", "/v1/simulations/{simulation_id}/nights", `/v1/simulations/${sid}/nights?`],
  ];
  for (const [what, path, base] of tables) {
    for (const f of (base && state.formats[path]) || []) {
      apiLink(dl, `${base}format=${f}`, `${what} ${f.toUpperCase()}`, `${what}-${sid}.${f}`);
    }
  }
  fillSelect($("series_range"), budget.ranges.map((r) => [rangeSpec(r), r.name]), rangeSpec(budget.ranges[0]));
  fillSelect($("series_method"), methods.map((m) => [m, methodTitle(m)]), methods[0]);
  showImage($("orders-img"), `/v1/simulations/${sid}/figures/orders_rms.png`);
  await showSeries();
}

async function showImage(img, path) {
  if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);  // the previous figure's bytes
  img.removeAttribute("src");
  const note = img.parentElement.querySelector(".figure-error");
  if (note) note.remove();
  try {
    img.src = await apiBlobUrl(path);
  } catch (err) {
    const p = say(img.parentElement, "p", `Figure not available: ${err.message}`);
    p.className = "figure-error";
  }
}

async function showSeries() {
  const budget = state.budget;
  if (!budget) return;
  const sid = budget.simulation_id;
  const range = $("series_range").value;
  const method = $("series_method").value;
  const q = `range=${encodeURIComponent(range)}`;
  try {
    const nights = (await api(`/v1/simulations/${sid}/nights?${q}`)).body;
    const pts = nights.nights.map((n) => [n.day, n.rv_m_s[method]]).filter(([x, y]) => x !== null && y !== null);
    drawPlot($("series-svg"), [{ name: methodTitle(method), points: pts, line: false }], "day of year", "RV (m/s)");
    $("series-caption").textContent = `Nightly weighted RV over ${nights.selection}, ${methodTitle(method)}: ${pts.length} nights.`;
  } catch (err) {
    $("series-caption").textContent = `Nightly RV not available: ${err.message}`;
  }
  try {
    const pg = (await api(`/v1/simulations/${sid}/periodogram?${q}&method=${method}`)).body;
    $("periodogram-text").textContent = `${pg.mimics}. Strongest peak: P = ${fmt(pg.best.period_d)} d, `
      + `K = ${fmt(pg.best.k_m_s)} m/s, false-alarm probability ${fmt(pg.best.fap, 2)}; `
      + `an Earth twin has K = ${fmt(pg.earth_twin.k_m_s)} m/s.`;
  } catch (err) {
    $("periodogram-text").textContent = `Periodogram not available: ${err.message}`;
  }
  showImage($("periodogram-img"), `/v1/simulations/${sid}/periodogram.png?${q}&method=${method}`);
}

$("series_range").addEventListener("change", showSeries);
$("series_method").addEventListener("change", showSeries);

// ------------------------------------------------------------------ inline SVG plots

const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#555555"];

function svgEl(tag, attrs, text) {
  const el = document.createElementNS($("sweep-svg").namespaceURI, tag);  // the inline <svg>'s namespace
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

function drawPlot(svg, series, xLabel, yLabel) {
  const [W, H] = svg.getAttribute("viewBox").split(" ").slice(2).map(Number);
  const m = { l: 64, r: 150, t: 12, b: 40 };
  const all = series.flatMap((s) => s.points);
  svg.replaceChildren();
  if (!all.length) { svg.append(svgEl("text", { x: 20, y: 30 }, "no points yet")); return; }
  let [x0, x1] = [Math.min(...all.map((p) => p[0])), Math.max(...all.map((p) => p[0]))];
  let [y0, y1] = [Math.min(...all.map((p) => p[1])), Math.max(...all.map((p) => p[1]))];
  if (x0 === x1) { x0 -= 1; x1 += 1; }
  if (y0 === y1) { y0 -= Math.abs(y0) * 0.1 || 1; y1 += Math.abs(y1) * 0.1 || 1; }
  const X = (x) => m.l + (W - m.l - m.r) * (x - x0) / (x1 - x0);
  const Y = (y) => H - m.b - (H - m.t - m.b) * (y - y0) / (y1 - y0);
  svg.append(svgEl("rect", { x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b, class: "frame" }));
  for (let i = 0; i <= 4; i++) {
    const xv = x0 + (x1 - x0) * i / 4;
    const yv = y0 + (y1 - y0) * i / 4;
    svg.append(svgEl("text", { x: X(xv), y: H - m.b + 14, "text-anchor": "middle", class: "tick" }, fmt(xv)));
    svg.append(svgEl("text", { x: m.l - 4, y: Y(yv) + 4, "text-anchor": "end", class: "tick" }, fmt(yv)));
  }
  svg.append(svgEl("text", { x: (m.l + W - m.r) / 2, y: H - 6, "text-anchor": "middle" }, xLabel));
  svg.append(svgEl("text", { x: 12, y: (H - m.b) / 2, transform: `rotate(-90 12 ${(H - m.b) / 2})`, "text-anchor": "middle" }, yLabel));
  series.forEach((s, i) => {
    const colour = COLOURS[i % COLOURS.length];
    const g = svgEl("g", { fill: colour, stroke: colour, "data-series": s.name });
    if (s.line && s.points.length > 1) {
      const sorted = [...s.points].sort((a, b) => a[0] - b[0]);
      g.append(svgEl("polyline", { points: sorted.map((p) => `${X(p[0])},${Y(p[1])}`).join(" "), fill: "none", "stroke-dasharray": s.dashed ? "4 3" : "" }));
    }
    for (const p of s.points) g.append(svgEl("circle", { cx: X(p[0]), cy: Y(p[1]), r: 3, class: "point" }));
    svg.append(g);
    svg.append(svgEl("text", { x: W - m.r + 8, y: m.t + 14 + 16 * i, fill: colour }, s.name));
  });
}

// ------------------------------------------------------------------ sweeps

function sweepValues() {
  const a = num("sweep_from");
  const b = num("sweep_to");
  const n = Math.max(2, Math.round(num("sweep_steps") || 2));
  const integer = $("sweep_axis").value === "n_nights";
  return Array.from({ length: n }, (_, i) => {
    const v = a + (b - a) * i / (n - 1);
    return integer ? Math.round(v) : Number(v.toPrecision(6));
  });
}

function sweepPlot(sweep) {
  const axis = Object.keys(sweep.axes)[0];
  const done = sweep.points.filter((p) => p.budget);
  const names = [...new Set(done.flatMap((p) => p.budget.ranges.map((r) => r.name)))];
  if (names.length && ![...$("sweep_range").options].some((o) => names.includes(o.value))) {
    fillSelect($("sweep_range"), names.map((n) => [n, n]), names[0]);
  }
  const range = $("sweep_range").value;
  const methods = [...new Set(done.flatMap((p) => p.budget.ranges.flatMap((r) => Object.keys(r.methods))))];
  const at = (p) => p.budget.ranges.find((r) => r.name === range);
  const series = methods.map((m) => ({
    name: methodTitle(m), line: true,
    points: done.filter((p) => at(p) && at(p).methods[m] && at(p).methods[m].rms_m_s !== null)
      .map((p) => [p.values[axis], at(p).methods[m].rms_m_s]),
  }));
  series.push({ name: "photon limit", line: true, dashed: true,
    points: done.filter((p) => at(p) && at(p).photon_limited_m_s !== null).map((p) => [p.values[axis], at(p).photon_limited_m_s]) });
  drawPlot($("sweep-svg"), series, axis, "RMS (m/s)");
  $("sweep-caption").textContent = `RMS of ${range || "each range"} against ${axis}; each point appears as its job ends.`;
  $("sweep-status").textContent = `${sweep.state}: ${sweep.points_done} of ${sweep.points_total} points done, `
    + `${Math.round(100 * sweep.progress)} %`;
}

async function sweep() {
  clearProblems();
  $("sweep").disabled = true;
  try {
    const axis = $("sweep_axis").value;
    const answer = await api("/v1/sweeps", { json: { base: buildRequest(), axes: { [axis]: sweepValues() } } });
    let out = answer.body;
    $("sweep-result").hidden = false;
    const dl = $("sweep-downloads");
    dl.replaceChildren("Download: ");
    apiLink(dl, `/v1/sweeps/${out.sweep_id}`, "sweep JSON", `sweep-${out.sweep_id}.json`);
    apiLink(dl, `/v1/sweeps/${out.sweep_id}?format=csv`, "sweep CSV", `sweep-${out.sweep_id}.csv`);
    sweepPlot(out);
    while (out.state === "running") {
      await new Promise((resolve) => setTimeout(resolve, 1000));
      out = (await api(`/v1/sweeps/${out.sweep_id}`)).body;
      sweepPlot(out);
    }
    const failed = out.points.filter((p) => p.problem);
    if (failed.length) showProblem(new ApiError(failed[0].problem.status, failed[0].problem, null));
  } catch (err) {
    showProblem(err);
  } finally {
    $("sweep").disabled = false;
  }
}

$("sweep_range").addEventListener("change", async () => {
  const link = $("sweep-downloads").querySelector("a");
  if (link) sweepPlot((await api(link.getAttribute("href"))).body);
});
$("design").addEventListener("submit", compute);
$("sweep").addEventListener("click", sweep);
$("compute").disabled = true;
$("sweep").disabled = true;
init();
