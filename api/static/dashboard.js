// sphflow dashboard: refresh the live part of a page, post the submit form (a run or a sweep),
// cancel a run, choose runs to compare. No build step; the plots and frames are in plots.js,
// frames.js and run.js.
"use strict";

window.sphflow = window.sphflow || {};

// --- live part: #live[data-src] is re-fetched every data-poll ms (on its first child); 0 stops.
// What the reader set inside it (ticked boxes) is kept across a refresh.
function startRefresh() {
  const live = document.getElementById("live");
  if (!live) return;
  let shown = null;
  const period = () => {
    const inner = live.querySelector("[data-poll]");
    return inner ? Number(inner.dataset.poll) : 0;
  };
  async function tick() {
    try {
      const r = await fetch(live.dataset.src, { cache: "no-store" });
      if (r.ok) {
        const html = await r.text();
        if (html !== shown) {  // unchanged: leave the page alone
          shown = html;
          const ticked = new Set([...live.querySelectorAll("input[type=checkbox]:checked")].map((e) => e.value));
          live.innerHTML = html;
          live.querySelectorAll("input[type=checkbox]").forEach((e) => { e.checked = ticked.has(e.value); });
          document.dispatchEvent(new CustomEvent("sphflow:live"));
        }
      }
    } catch (err) {
      // the service restarting: try again at the next tick
    }
    schedule();
  }
  function schedule() {
    const ms = period();
    if (ms > 0) setTimeout(tick, ms);
  }
  schedule();
}

function token() {
  const input = document.getElementById("token");
  if (input && input.value) sessionStorage.setItem("sphflow-token", input.value);
  return sessionStorage.getItem("sphflow-token");
}

// every request of the dashboard: the token typed in (if any), and the header that lets the
// sign-in cookie carry a write (api.auth)
function headers(json) {
  const h = { "X-Requested-With": "sphflow-dashboard" };
  if (json) h["Content-Type"] = "application/json";
  const t = token();
  if (t) h["Authorization"] = "Bearer " + t;
  return h;
}
sphflow.headers = headers;

function describe(body, status) {
  if (body && typeof body.detail === "string") return body.detail;
  return "the service answered " + status;
}
sphflow.describe = describe;

// --- the submit form
function parseValue(text, kind) {
  if (kind === "string") return text;
  if (kind === "number" || kind === "integer") {
    const n = Number(text);
    return text.trim() !== "" && Number.isFinite(n) ? n : text;  // text: the service names the field
  }
  try { return JSON.parse(text); } catch (err) { return text; }
}

// what the browser can tell before asking the service (the service checks everything again)
function localProblem(text, kind) {
  if (text.trim() === "") return "";
  if (kind === "number" || kind === "integer") {
    const n = Number(text);
    if (!Number.isFinite(n)) return "not a number";
    if (kind === "integer" && !Number.isInteger(n)) return "a whole number, please";
  }
  if (kind === "json") {
    try { JSON.parse(text); } catch (err) { return "not JSON: " + err.message; }
  }
  return "";
}

function clearErrors(form) {
  form.querySelectorAll(".error").forEach((e) => { e.textContent = ""; });
  form.querySelectorAll("[aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
}

function inputFor(form, key) {
  return form.querySelector('[data-key="' + CSS.escape(key) + '"]') ||
    form.querySelector('[data-vector="' + CSS.escape(key) + '"] input') ||
    ({ extra: "extra", grid: "grid", max_wall_time_s: "max-wall-time" }[key] &&
      document.getElementById({ extra: "extra", grid: "grid", max_wall_time_s: "max-wall-time" }[key]));
}

function showError(form, key, message) {
  const slot = form.querySelector('[data-error-for="' + CSS.escape(key) + '"]');
  if (!slot) return false;
  slot.textContent = slot.textContent ? slot.textContent + "; " + message : message;
  const input = inputFor(form, key);
  if (input) input.setAttribute("aria-invalid", "true");
  return true;
}

// An error's loc (["body", "overrides", "numerics", "cfl"], ["body", "dx"], ["query", ...]) to the
// field it names: the whole dotted path, then its first and its last part; an override typed in
// the free text goes next to that box, a swept key next to the grid; anything else next to the button.
function placeError(form, loc, message, extraKeys, gridKeys) {
  const parts = loc.map(String);
  if (parts[0] === "body" || parts[0] === "query") parts.shift();
  if (parts[0] === "base") parts.shift();
  if (parts[0] === "grid") {
    parts.shift();
    if (parts[0] && parts[0].startsWith("point ")) parts.shift();
    else return showError(form, "grid", (parts.length ? parts[0] + ": " : "") + message);
  }
  if (parts[0] === "overrides") parts.shift();
  if (parts[0] === "scene" && parts.length === 1) return showError(form, "scene", message);
  const candidates = [parts.join("."), parts[0], parts[parts.length - 1]].filter(Boolean);
  for (const key of candidates) {
    if (gridKeys.has(key)) return showError(form, "grid", key + ": " + message);
  }
  for (const key of candidates) {
    if (form.querySelector('[data-key="' + CSS.escape(key) + '"]') ||
        form.querySelector('[data-vector="' + CSS.escape(key) + '"]') || key === "max_wall_time_s") {
      return showError(form, key, message);
    }
  }
  for (const key of candidates) {
    if (extraKeys.has(key)) return showError(form, "extra", key + ": " + message);
  }
  const where = parts.length ? parts.join(".") + ": " : "";
  return showError(form, "_form", where + message);
}

function readLines(form, id, onLine) {
  let bad = false;
  document.getElementById(id).value.split("\n").forEach((line, i) => {
    if (!line.trim()) return;
    const at = line.indexOf("=");
    if (at < 1) {
      showError(form, id, "line " + (i + 1) + ": write key = value");
      bad = true;
      return;
    }
    onLine(line.slice(0, at).trim(), line.slice(at + 1).trim());
  });
  return !bad;
}

function gridValues(text) {
  // "0.01, 0.02" -> [0.01, 0.02]; a JSON list as it is
  const t = text.trim();
  if (t.startsWith("[")) { try { return JSON.parse(t); } catch (err) { return [t]; } }
  return t.split(",").map((v) => parseValue(v.trim(), "json"));
}

function dimOf(form) {
  const dim = form.querySelector('[data-key="dim"]');
  return dim && dim.value ? Number(dim.value) : Number(dim && dim.options[0].textContent.match(/\d/)[0]) || 2;
}

function syncVector(form) {
  const three = dimOf(form) === 3;
  form.querySelectorAll("[data-vector]").forEach((box) => {
    const defaults = (three ? box.dataset.default3d : box.dataset.default).split(",");
    box.querySelectorAll("input").forEach((input, i) => {
      input.hidden = i >= defaults.length;
      if (i < defaults.length) input.placeholder = "xyz"[i] + ": " + defaults[i];
    });
  });
}

function startForm() {
  const form = document.getElementById("submit-form");
  if (!form) return;
  const scene = document.getElementById("scene");
  scene.addEventListener("change", () => {
    location.search = "?scene=" + encodeURIComponent(scene.value);
  });
  syncVector(form);
  form.addEventListener("change", (event) => {
    if (event.target.dataset.key === "dim") syncVector(form);
  });
  // validation next to each field as it is typed: what the browser can tell alone
  form.addEventListener("input", (event) => {
    const input = event.target;
    const key = input.dataset.key || (input.closest("[data-vector]") || {}).dataset?.vector;
    if (!key) return;
    const slot = form.querySelector('[data-error-for="' + CSS.escape(key) + '"]');
    const problem = localProblem(input.value, input.dataset.kind);
    if (slot) slot.textContent = problem;
    if (problem) input.setAttribute("aria-invalid", "true"); else input.removeAttribute("aria-invalid");
  });
  const gridCount = document.getElementById("grid-count");
  document.getElementById("grid").addEventListener("input", () => {
    let n = 1, keys = 0;
    document.getElementById("grid").value.split("\n").forEach((line) => {
      const at = line.indexOf("=");
      if (at > 0) { n *= gridValues(line.slice(at + 1)).length; keys += 1; }
    });
    gridCount.textContent = keys ? n + " runs (at most " + form.dataset.maxPoints + ")" : "";
  });
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    const overrides = {};
    let bad = false;
    form.querySelectorAll("[data-key]").forEach((input) => {
      if (input.value === "") return;
      const problem = localProblem(input.value, input.dataset.kind);
      if (problem) { showError(form, input.dataset.key, problem); bad = true; return; }
      overrides[input.dataset.key] = parseValue(input.value, input.dataset.kind);
    });
    form.querySelectorAll("[data-vector]").forEach((box) => {
      const inputs = [...box.querySelectorAll("input")].filter((i) => !i.hidden);
      if (!inputs.some((i) => i.value.trim() !== "")) return;  // untouched: the scene's vector
      inputs.forEach((input, i) => {
        const text = input.value.trim() || input.placeholder.split(": ")[1];
        const problem = localProblem(text, "number");
        if (problem) { showError(form, box.dataset.vector, "xyz"[i] + ": " + problem); bad = true; return; }
        overrides[box.dataset.vector + "." + i] = Number(text);  // the spec's vector, component by component
      });
    });
    const extraKeys = new Set();
    bad = !readLines(form, "extra", (key, value) => {
      overrides[key] = parseValue(value, "json");
      extraKeys.add(key);
    }) || bad;
    const grid = {};
    bad = !readLines(form, "grid", (key, value) => { grid[key] = gridValues(value); }) || bad;
    if (bad) return;
    const gridKeys = new Set(Object.keys(grid));
    const sweep = gridKeys.size > 0;
    let url = sweep ? "/sweeps" : "/runs";
    const cap = document.getElementById("max-wall-time").value.trim();
    if (cap && !sweep) url += "?max_wall_time_s=" + encodeURIComponent(cap);
    const body = sweep ? { base: { scene: scene.value, overrides }, grid } : { scene: scene.value, overrides };
    const button = document.getElementById("submit");
    button.disabled = true;
    try {
      const r = await fetch(url, { method: "POST", headers: headers(true), body: JSON.stringify(body) });
      const answer = await r.json().catch(() => null);
      if (r.status === 202) {
        location.assign((sweep ? "/dashboard/sweeps/" : "/dashboard/runs/") + answer.id);
        return;
      }
      if (r.status === 422 && answer && Array.isArray(answer.detail)) {
        answer.detail.forEach((e) => placeError(form, e.loc || [], e.msg, extraKeys, gridKeys));
      } else if (r.status === 401) {
        if (!showError(form, "token", describe(answer, r.status))) showError(form, "_form", describe(answer, r.status));
      } else {
        showError(form, "_form", describe(answer, r.status));
      }
    } catch (err) {
      showError(form, "_form", "no answer from the service: " + err);
    } finally {
      button.disabled = false;
    }
  });
}

// --- the run page's cancel button (event delegation: the live part is replaced while the run goes)
function startCancel() {
  document.addEventListener("click", async (event) => {
    const url = event.target.dataset && event.target.dataset.cancel;
    if (!url) return;
    event.target.disabled = true;
    const r = await fetch(url, { method: "POST", headers: headers(false) });
    if (r.status !== 202) {
      const body = await r.json().catch(() => null);
      const slot = document.querySelector('[data-error-for="cancel"]');
      if (slot) slot.textContent = describe(body, r.status);
      event.target.disabled = false;
    }
  });
}

// --- the runs list: the compare button counts the ticked boxes
function startCompare() {
  const button = document.getElementById("compare");
  if (!button) return;
  const update = () => {
    const n = document.querySelectorAll('input[name="ids"]:checked').length;
    button.disabled = n < 2;
    button.textContent = n >= 2 ? "Compare the " + n + " chosen runs" : "Compare the chosen runs";
  };
  document.addEventListener("change", (event) => { if (event.target.name === "ids") update(); });
  document.addEventListener("sphflow:live", update);
  update();
}

document.addEventListener("DOMContentLoaded", () => {
  startRefresh();
  startForm();
  startCancel();
  startCompare();
});
