// sphflow dashboard: plots drawn in the browser with uPlot (vendored, api/static/vendor) from the
// service's JSON: a run's diagnostics, several runs' diagnostics on one plot, a sweep's metric.
"use strict";

window.sphflow = window.sphflow || {};

(function () {
  const COLOURS = ["#2459c9", "#d1495b", "#2a9d8f", "#e9a03b", "#6a4c93", "#3d405b", "#8ab17d", "#c05299",
                   "#4d908e", "#7f5539"];
  const fmt = (v) => (v == null || !Number.isFinite(v) ? "–" : Math.abs(v) >= 1e4 || (Math.abs(v) < 1e-3 && v !== 0)
    ? v.toExponential(3) : Number(v.toPrecision(4)).toString());

  // a chart's width: its parent's, or half of it where the parent lays charts two a row (the run page)
  function width(el) {
    const w = el.clientWidth || 560, two = getComputedStyle(el).display === "grid" && w >= 620;
    return Math.max(280, Math.min(two ? 420 : 900, (two ? w / 2 : w) - 12));
  }

  // one small chart: x = simulated time [s]; series [{label, colour, value?}]; log scale on request
  function chart(parent, title, yLabel, series, opts) {
    const box = document.createElement("div");
    box.className = "chart";
    parent.appendChild(box);
    const plot = new uPlot({
      title, width: width(parent), height: (opts && opts.height) || 170,
      scales: { x: { time: false }, y: { distr: opts && opts.log ? 3 : 1 } },
      axes: [{ label: "t [s]", size: 36 }, { label: yLabel, size: 64, values: (u, vals) => vals.map(fmt) }],
      series: [{ label: "t", value: (u, v) => fmt(v) },
               ...series.map((s, i) => ({ label: s.label, stroke: s.colour || COLOURS[i % COLOURS.length], width: 1.5,
                                          spanGaps: true, value: s.value || ((u, v) => fmt(v)),
                                          points: { show: false } }))],
      legend: { live: true },
    }, [[], ...series.map(() => [])], box);
    return plot;
  }

  // a run's diagnostics: energy, largest speed, time steps (with the limit in the legend), iterations
  sphflow.diagnosticsPlots = function (root) {
    let d = null;
    const limitOf = (u, v, si, i) => (v == null ? "–" : fmt(v) + (d && d.dt_limit[i] ? " (" + d.dt_limit[i] + ")" : ""));
    const charts = [
      [chart(root, "Kinetic energy", "J", [{ label: "kinetic energy" }]), (x) => [x.kinetic_energy]],
      [chart(root, "Largest speed", "m/s", [{ label: "largest speed" }]), (x) => [x.max_speed]],
      [chart(root, "Time step and its limit", "s", [{ label: "dt (limit)", value: limitOf },
                                                       { label: "smallest dt" }, { label: "mean dt" }], { log: true }),
       (x) => [x.dt, x.dt_min || x.dt.map(() => null), x.dt_mean || x.dt.map(() => null)]],
      [chart(root, "Solver iterations", "per step", [{ label: "viscous CG" }, { label: "pressure" }]),
       (x) => [x.viscous_iterations || x.time.map(() => 0), x.pressure_iterations || x.time.map(() => 0)]],
    ];
    return {
      update(all) {
        d = all;
        for (const [plot, pick] of charts) plot.setData([all.time, ...pick(all)]);
        root.dataset.frames = String(all.time.length);
        root.dataset.drawn = all.time.length > 0 ? "true" : "false";
      },
    };
  };

  async function getJSON(url) {
    const r = await fetch(url, { cache: "no-store", headers: sphflow.headers ? sphflow.headers(false) : {} });
    const body = await r.json().catch(() => null);
    if (!r.ok) throw new Error((body && (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)))
                               || "the service answered " + r.status);
    return body;
  }
  sphflow.getJSON = getJSON;

  // the union of the runs' frame times, each run's values on it (null where it has no frame)
  function aligned(list, key) {
    const times = [...new Set(list.flatMap((d) => d.time))].sort((a, b) => a - b);
    const at = new Map(times.map((t, i) => [t, i]));
    const columns = list.map((d) => {
      const col = new Array(times.length).fill(null);
      d.time.forEach((t, i) => { col[at.get(t)] = d[key] ? d[key][i] : null; });
      return col;
    });
    return [times, ...columns];
  }

  // several runs: their diagnostics on shared plots, one line per run
  async function startCompare() {
    const root = document.getElementById("compare-plots");
    if (!root) return;
    const ids = root.dataset.runs.split(","), names = root.dataset.names.split("|");
    const got = await Promise.all(ids.map((id) => getJSON("/runs/" + id + "/diagnostics").catch((e) => ({ error: e }))));
    const ok = got.map((d, i) => [d, names[i]]).filter(([d]) => !d.error);
    got.forEach((d, i) => {
      if (d.error) {
        const p = document.createElement("p");
        p.className = "failure";
        p.textContent = names[i] + ": " + d.error.message;
        root.appendChild(p);
      }
    });
    if (!ok.length) return;
    const series = ok.map(([, name], i) => ({ label: name, colour: COLOURS[i % COLOURS.length] }));
    const list = ok.map(([d]) => d);
    for (const [title, unit, key, log] of [["Kinetic energy", "J", "kinetic_energy", false],
                                           ["Largest speed", "m/s", "max_speed", false],
                                           ["Time step", "s", "dt", true]]) {
      chart(root, title, unit, series, { log, height: 200 }).setData(aligned(list, key));
    }
    root.dataset.drawn = "true";
  }

  // a sweep: the chosen metric over the chosen swept parameter, one line per value of the others
  async function startSweep() {
    const root = document.getElementById("sweep-chart");
    if (!root) return;
    const metricBox = document.getElementById("sweep-metric"), xBox = document.getElementById("sweep-x");
    const note = document.getElementById("sweep-note");
    let data = null, plot = null;
    function draw() {
      if (!data) return;
      const xKey = xBox.value, metric = metricBox.value;
      const others = Object.keys(data.grid).filter((k) => k !== xKey);
      const xs = data.grid[xKey];
      const numeric = xs.every((v) => typeof v === "number");
      const xPos = (v) => (numeric ? v : xs.indexOf(v));
      const groups = new Map();
      for (const p of data.points) {
        const label = others.map((k) => k + " = " + p.values[k]).join(", ") || metric;
        if (!groups.has(label)) groups.set(label, new Map());
        groups.get(label).set(xPos(p.values[xKey]), p.metrics[metric]);
      }
      const xValues = [...new Set(xs.map(xPos))].sort((a, b) => a - b);
      const columns = [...groups.values()].map((m) => xValues.map((x) => (m.has(x) ? m.get(x) : null)));
      const labels = [...groups.keys()];
      if (plot) { plot.destroy(); root.innerHTML = ""; }
      plot = new uPlot({
        title: metric + " over " + xKey, width: Math.max(320, Math.min(900, root.clientWidth || 800)), height: 320,
        scales: { x: { time: false } },
        axes: [{ label: xKey + (numeric ? "" : " (as listed)"), values: (u, vals) => vals.map((v) => (numeric ? fmt(v) : xs[v] ?? "")) },
               { label: data.metrics[metric], size: 70, values: (u, vals) => vals.map(fmt) }],
        series: [{ label: xKey, value: (u, v) => (numeric ? fmt(v) : String(xs[v])) },
                 ...labels.map((l, i) => ({ label: l, stroke: COLOURS[i % COLOURS.length], width: 2, spanGaps: true,
                                            points: { show: true, size: 7 }, value: (u, v) => fmt(v) }))],
      }, [xValues, ...columns], root);
      const known = data.points.filter((p) => p.metrics[metric] != null).length;
      note.textContent = known + " of " + data.points.length + " points have it" +
        (known < data.points.length ? " (the others have not run yet or failed)" : "");
      root.dataset.drawn = known > 0 ? "true" : "false";
    }
    async function load() {
      try {
        data = await getJSON("/sweeps/" + root.dataset.sweep + "/metrics");
      } catch (err) {
        note.textContent = String(err.message || err);
        return;
      }
      if (!metricBox.options.length) {
        for (const [name, meaning] of Object.entries(data.metrics)) {
          const o = document.createElement("option");
          o.value = name;
          o.textContent = name;
          o.title = meaning;
          metricBox.appendChild(o);
        }
      }
      draw();
      if (data.points.some((p) => p.status === "queued" || p.status === "running")) setTimeout(load, 2000);
    }
    metricBox.addEventListener("change", draw);
    xBox.addEventListener("change", draw);
    load();
  }

  document.addEventListener("DOMContentLoaded", () => {
    if (!window.uPlot) return;
    startCompare();
    startSweep();
  });
})();
