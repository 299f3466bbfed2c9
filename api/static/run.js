// sphflow dashboard, a run's page: the diagnostics plots and the frame view with its scrubber, from
// the JSON API. While the run goes, only what is new is fetched: the diagnostics from the first
// frame not yet shown (?since=), and a frame once (kept by index and field). A picture is
// replaced only when its successor is ready, so a drawn picture never goes blank.
"use strict";

(function () {
  const POSITIONS = ["x", "y", "z"];
  const VELOCITY = ["vx", "vy", "vz"];
  const KEEP_FRAMES = 200;

  function start() {
    const root = document.getElementById("pictures");
    if (!root || !window.uPlot || !window.sphflow.frameView) return;
    const run = root.dataset.run, dim = Number(root.dataset.dim);
    const preview = document.getElementById("preview"), slider = document.getElementById("frame");
    const play = document.getElementById("play"), label = document.getElementById("frame-label");
    const fieldBox = document.getElementById("field"), scale = document.getElementById("colour-scale");
    const plotsRoot = document.getElementById("diagnostics"), limitsNote = document.getElementById("limits");
    const walls = document.getElementById("walls");
    let diag = null, plots = null, view = null, kind = null, dx = 0, follow = true, playing = false;
    let wanted = null, drawing = false;
    const cache = new Map();

    const status = () => (document.getElementById("run-status") || {}).textContent || "";
    const going = () => /queued|running/.test(status());

    function problem(message) {
      let p = document.getElementById("read-problem");
      if (!p) {
        p = document.createElement("p");
        p.id = "read-problem";
        p.className = "failure";
        root.prepend(p);
      }
      p.textContent = message;
    }

    function fields(variables) {
      const out = [];
      if (variables.includes("vx")) out.push("speed");
      for (const v of variables) if (!POSITIONS.includes(v)) out.push(v);
      return out;
    }

    function needed(field) {
      const base = POSITIONS.slice(0, dim);
      return field === "speed" ? [...base, ...VELOCITY.slice(0, dim)] : [...base, field];
    }

    async function frame(k, field) {
      const key = k + "|" + field;
      if (cache.has(key)) return cache.get(key);
      const first = kind === null;  // the particles' kinds come once, with the first frame
      const f = await sphflow.getJSON("/runs/" + run + "/frames/" + k + "?variables=" +
                                      [...needed(field), ...(first ? ["kind"] : [])].join(","));
      if (first) {
        kind = f.variables.kind;
        dx = Number((JSON.parse(document.querySelector("pre.spec").textContent) || {}).dx) || 0;
      }
      const v = f.variables, n = kind.length;
      let t;
      if (field === "speed") {
        t = new Float64Array(n);
        for (let i = 0; i < n; i++) {
          let s = 0;
          for (let a = 0; a < dim; a++) s += v[VELOCITY[a]][i] ** 2;
          t[i] = Math.sqrt(s);
        }
      } else {
        t = Float64Array.from(v[field]);
      }
      const out = { index: f.index, time: f.time, pos: POSITIONS.slice(0, dim).map((a) => v[a]), values: t,
                    unit: field === "speed" ? "m s-1" : f.units[field] };
      cache.set(key, out);
      if (cache.size > KEEP_FRAMES) cache.delete(cache.keys().next().value);
      return out;
    }

    // draw the newest wish; wishes made meanwhile replace each other (the scrubber can run ahead)
    async function show(k) {
      wanted = k;
      if (drawing) return;
      drawing = true;
      try {
        while (wanted !== null) {
          const target = wanted, field = fieldBox.value;
          wanted = null;
          const f = await frame(target, field);
          const [lo, hi] = sphflow.limits(f.values, kind);
          const t = Array.from(f.values, (v) => (v - lo) / (hi - lo));
          if (!view) {
            view = sphflow.frameView(preview, dim);
            preview.replaceChildren(view.canvas);
          }
          view.draw({ pos: f.pos, kind, t, dx, walls: walls.checked });
          preview.dataset.drawn = "true";
          preview.dataset.frame = String(f.index);
          preview.dataset.field = field;
          label.textContent = "frame " + f.index + " of " + (diag.time.length - 1) + " · t = " +
            Number(f.time.toPrecision(4)) + " s";
          // enough digits to tell the ends apart (a density of 1000 +- 0.1)
          const digits = Math.min(12, Math.max(3, Math.ceil(Math.log10(Math.max(Math.abs(lo), Math.abs(hi)) /
                                                                     (hi - lo))) + 2));
          scale.textContent = field + " from " + Number(lo.toPrecision(digits)) + " to " +
            Number(hi.toPrecision(digits)) + " " + (f.unit || "");
        }
      } catch (err) {
        problem("The frame cannot be shown: " + (err.message || err));
      } finally {
        drawing = false;
      }
    }

    function merge(d) {
      if (!diag || d.start === 0) { diag = d; return; }
      if (d.start !== diag.time.length) { diag = null; return; }  // the file changed under us: start again
      for (const key of Object.keys(d)) {
        if (Array.isArray(d[key]) && Array.isArray(diag[key]) && key !== "variables") diag[key] = diag[key].concat(d[key]);
      }
      diag.frames = d.frames;
      diag.steps_limited_by = d.steps_limited_by;
    }

    async function poll() {
      const since = diag ? diag.time.length : 0;
      const r = await fetch("/runs/" + run + "/diagnostics?since=" + since, { cache: "no-store",
                                                                              headers: sphflow.headers(false) });
      if (r.status === 404) return;  // no frames yet
      const body = await r.json().catch(() => null);
      if (!r.ok) { problem(sphflow.describe(body, r.status)); return; }
      merge(body);
      if (!diag) return;  // started again at the next poll
      if (!plots) {
        plots = sphflow.diagnosticsPlots(plotsRoot);
        for (const f of fields(diag.variables)) {
          const o = document.createElement("option");
          o.textContent = f;
          fieldBox.appendChild(o);
        }
        fieldBox.disabled = slider.disabled = play.disabled = false;
      }
      if (body.time.length === 0 && plotsRoot.dataset.drawn === "true") return;
      plots.update(diag);
      const counts = Object.entries(diag.steps_limited_by).filter(([, n]) => n > 0)
        .map(([name, n]) => name + " " + n.toLocaleString()).join(", ");
      limitsNote.textContent = counts ? "· steps limited by " + counts : "";
      const last = diag.time.length - 1;
      slider.max = String(last);
      if (follow && last >= 0) { slider.value = String(last); show(last); }
    }

    async function loop() {
      const wasGoing = going();
      try { await poll(); } catch (err) { /* the service restarting: next time */ }
      if (wasGoing || going()) setTimeout(loop, 1000);
    }

    slider.addEventListener("input", () => {
      follow = Number(slider.value) === Number(slider.max) && going();
      show(Number(slider.value));
    });
    fieldBox.addEventListener("change", () => show(Number(slider.value)));
    walls.addEventListener("change", () => show(Number(slider.value)));
    play.addEventListener("click", async () => {
      playing = !playing;
      play.textContent = playing ? "❚❚" : "▶";
      play.setAttribute("aria-label", playing ? "pause" : "play");
      follow = false;
      if (playing && Number(slider.value) >= Number(slider.max)) slider.value = "0";
      while (playing) {
        const k = Number(slider.value);
        await show(k);
        await new Promise((done) => setTimeout(done, 80));
        if (!playing) break;
        if (k >= Number(slider.max)) { playing = false; break; }
        slider.value = String(k + 1);
      }
      play.textContent = "▶";
      play.setAttribute("aria-label", "play");
    });
    loop();
  }

  document.addEventListener("DOMContentLoaded", start);
})();
