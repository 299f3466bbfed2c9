// sphflow dashboard: refresh the live part of a page, post the submit form, cancel a run.
// No build step, no library: the pages are rendered by the service; this only fetches.
"use strict";

// --- live part: #live[data-src] is re-fetched every data-poll ms (on its first child); 0 stops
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
        if (html !== shown) {  // unchanged: leave the page (and its pictures) alone
          shown = html;
          live.innerHTML = html;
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

function headers() {
  const h = { "Content-Type": "application/json" };
  const t = token();
  if (t) h["Authorization"] = "Bearer " + t;
  return h;
}

function describe(body, status) {
  if (body && typeof body.detail === "string") return body.detail;
  return "the service answered " + status;
}

// --- the submit form
function parseValue(text, kind) {
  if (kind === "string") return text;
  if (kind === "number" || kind === "integer") {
    const n = Number(text);
    return text.trim() !== "" && Number.isFinite(n) ? n : text;  // text: the service names the field
  }
  try { return JSON.parse(text); } catch (err) { return text; }
}

function clearErrors(form) {
  form.querySelectorAll(".error").forEach((e) => { e.textContent = ""; });
  form.querySelectorAll("[aria-invalid]").forEach((e) => e.removeAttribute("aria-invalid"));
}

function showError(form, key, message) {
  const slot = form.querySelector('[data-error-for="' + CSS.escape(key) + '"]');
  if (!slot) return false;
  slot.textContent = slot.textContent ? slot.textContent + "; " + message : message;
  const input = form.querySelector('[data-key="' + CSS.escape(key) + '"]') ||
    (key === "extra" ? document.getElementById("extra") : null) ||
    (key === "max_wall_time_s" ? document.getElementById("max-wall-time") : null);
  if (input) input.setAttribute("aria-invalid", "true");
  return true;
}

// An error's loc (["body", "overrides", "numerics", "cfl"], ["body", "dx"], ["query", ...]) to the
// field it names: the whole dotted path, then its first and its last part; an override typed in
// the free text goes next to that box; anything else next to the button.
function placeError(form, loc, message, extraKeys) {
  const parts = loc.map(String);
  if (parts[0] === "body" || parts[0] === "query") parts.shift();
  if (parts[0] === "overrides") parts.shift();
  if (parts[0] === "scene" && parts.length > 0) return showError(form, "scene", message);
  const candidates = [parts.join("."), parts[0], parts[parts.length - 1]].filter(Boolean);
  for (const key of candidates) {
    if (form.querySelector('[data-key="' + CSS.escape(key) + '"]') || key === "max_wall_time_s") {
      return showError(form, key, message);
    }
  }
  for (const key of candidates) {
    if (extraKeys.has(key)) return showError(form, "extra", key + ": " + message);
  }
  const where = parts.length ? parts.join(".") + ": " : "";
  return showError(form, "_form", where + message);
}

function startForm() {
  const form = document.getElementById("submit-form");
  if (!form) return;
  const scene = document.getElementById("scene");
  scene.addEventListener("change", () => {
    location.search = "?scene=" + encodeURIComponent(scene.value);
  });
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    const overrides = {};
    form.querySelectorAll("[data-key]").forEach((input) => {
      if (input.value !== "") overrides[input.dataset.key] = parseValue(input.value, input.dataset.kind);
    });
    const extraKeys = new Set();
    let bad = false;
    document.getElementById("extra").value.split("\n").forEach((line, i) => {
      if (!line.trim()) return;
      const at = line.indexOf("=");
      if (at < 1) {
        showError(form, "extra", "line " + (i + 1) + ": write key = value");
        bad = true;
        return;
      }
      const key = line.slice(0, at).trim();
      overrides[key] = parseValue(line.slice(at + 1).trim(), "json");
      extraKeys.add(key);
    });
    if (bad) return;
    let url = "/runs";
    const cap = document.getElementById("max-wall-time").value.trim();
    if (cap) url += "?max_wall_time_s=" + encodeURIComponent(cap);
    const button = document.getElementById("submit");
    button.disabled = true;
    try {
      const r = await fetch(url, {
        method: "POST", headers: headers(), body: JSON.stringify({ scene: scene.value, overrides }),
      });
      const body = await r.json().catch(() => null);
      if (r.status === 202) {
        location.assign("/dashboard/runs/" + body.id);
        return;
      }
      if (r.status === 422 && body && Array.isArray(body.detail)) {
        body.detail.forEach((e) => placeError(form, e.loc || [], e.msg, extraKeys));
      } else if (r.status === 401) {
        if (!showError(form, "token", describe(body, r.status))) showError(form, "_form", describe(body, r.status));
      } else {
        showError(form, "_form", describe(body, r.status));
      }
    } catch (err) {
      showError(form, "_form", "no answer from the service: " + err);
    } finally {
      button.disabled = false;
    }
  });
}

// --- the run page: colour field, cancel, a picture that cannot be drawn (event delegation:
// the live part is replaced while the run goes)
function startRunPage() {
  document.addEventListener("change", (event) => {
    if (event.target.id === "field") {
      const q = new URLSearchParams(location.search);
      q.set("field", event.target.value);
      location.search = "?" + q.toString();
    }
  });
  document.addEventListener("click", async (event) => {
    const url = event.target.dataset && event.target.dataset.cancel;
    if (!url) return;
    event.target.disabled = true;
    const r = await fetch(url, { method: "POST", headers: headers() });
    if (r.status !== 202) {
      const body = await r.json().catch(() => null);
      const slot = document.querySelector('[data-error-for="cancel"]');
      if (slot) slot.textContent = describe(body, r.status);
      event.target.disabled = false;
    }
  });
  document.addEventListener("error", (event) => {
    const img = event.target;
    if (img.tagName === "IMG" && img.dataset.fallback) {
      const note = document.createElement("p");
      note.className = "empty";
      note.textContent = img.dataset.fallback;
      img.replaceWith(note);
    }
  }, true);
}

document.addEventListener("DOMContentLoaded", () => {
  startRefresh();
  startForm();
  startRunPage();
});
