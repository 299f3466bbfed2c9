// sphflow dashboard: one frame's particles drawn in the browser, coloured by a field: a 2D canvas
// for 2D runs, a WebGL point cloud (regl, vendored) that turns under the mouse for 3D runs, and a
// canvas projection of the same where the browser has no WebGL. Walls are grey.
"use strict";

window.sphflow = window.sphflow || {};

(function () {
  // viridis at nine stops (matplotlib's colour map, the server pictures' one)
  const STOPS = [[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141], [39, 173, 129],
                 [92, 200, 99], [170, 220, 50], [253, 231, 37]];
  const WALL = [166, 166, 166];

  function colour(t) {
    if (!Number.isFinite(t)) return WALL;
    const x = Math.min(1, Math.max(0, t)) * (STOPS.length - 1), i = Math.min(STOPS.length - 2, Math.floor(x));
    const f = x - i, a = STOPS[i], b = STOPS[i + 1];
    return [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])];
  }
  sphflow.colour = colour;

  // the colour scale of a frame: 1st to 99th percentile of the fluid's values (robust to a splash)
  sphflow.limits = function (values, kind) {
    const v = [];
    for (let i = 0; i < values.length; i++) if (kind[i] === 0 && Number.isFinite(values[i])) v.push(values[i]);
    if (!v.length) return [0, 1];
    v.sort((a, b) => a - b);
    const lo = v[Math.floor(0.01 * (v.length - 1))], hi = v[Math.ceil(0.99 * (v.length - 1))];
    return [lo, hi > lo ? hi : lo + 1e-12];
  };

  function bounds(pos, dim) {
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let a = 0; a < dim; a++) for (const v of pos[a]) { if (v < lo[a]) lo[a] = v; if (v > hi[a]) hi[a] = v; }
    return { lo, hi };
  }

  function makeCanvas(root) {
    const canvas = document.createElement("canvas");
    const w = Math.max(300, Math.min(620, root.clientWidth || 560)), h = Math.round(w * 0.75);
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    canvas.style.width = w + "px";
    canvas.style.height = h + "px";
    return canvas;
  }

  // 2D: x right, y up, equal aspect, the box of the first frame (grown if particles leave it)
  function view2d(root) {
    const canvas = makeCanvas(root), ctx = canvas.getContext("2d");
    let box = null;
    return {
      canvas,
      draw(frame) {
        const [x, y] = frame.pos, n = x.length;
        const b = bounds(frame.pos, 2);
        box = box ? { lo: [Math.min(box.lo[0], b.lo[0]), Math.min(box.lo[1], b.lo[1])],
                      hi: [Math.max(box.hi[0], b.hi[0]), Math.max(box.hi[1], b.hi[1])] } : b;
        const pad = 10 * (window.devicePixelRatio || 1);
        const sx = (canvas.width - 2 * pad) / (box.hi[0] - box.lo[0] || 1);
        const sy = (canvas.height - 2 * pad) / (box.hi[1] - box.lo[1] || 1);
        const s = Math.min(sx, sy);
        const size = Math.max(1.5, Math.min(8, s * frame.dx * 0.9));
        ctx.fillStyle = "#fff";
        ctx.fillRect(0, 0, canvas.width, canvas.height);
        for (let i = 0; i < n; i++) {
          if (!frame.walls && frame.kind[i] !== 0) continue;
          const c = frame.kind[i] === 0 ? colour(frame.t[i]) : WALL;
          ctx.fillStyle = "rgb(" + (c[0] | 0) + "," + (c[1] | 0) + "," + (c[2] | 0) + ")";
          ctx.fillRect(pad + (x[i] - box.lo[0]) * s - size / 2, canvas.height - pad - (y[i] - box.lo[1]) * s - size / 2,
                       size, size);
        }
      },
    };
  }

  // 3D: turn (drag) and zoom (wheel) about the centre of the first frame's box
  function orbit(canvas, redraw) {
    const o = { yaw: -0.6, pitch: 0.45, zoom: 1 };
    let last = null;
    canvas.addEventListener("pointerdown", (e) => { last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointerup", () => { last = null; });
    canvas.addEventListener("pointermove", (e) => {
      if (!last) return;
      o.yaw += (e.clientX - last[0]) * 0.01;
      o.pitch = Math.max(-1.5, Math.min(1.5, o.pitch + (e.clientY - last[1]) * 0.01));
      last = [e.clientX, e.clientY];
      redraw();
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      o.zoom = Math.max(0.3, Math.min(8, o.zoom * Math.exp(-e.deltaY * 0.001)));
      redraw();
    }, { passive: false });
    return o;
  }

  // the rotation of the orbit as a 3x3 matrix (rows): z up, turned by yaw about z, then pitch about x
  function rotation(o) {
    const cy = Math.cos(o.yaw), sy = Math.sin(o.yaw), cp = Math.cos(o.pitch), sp = Math.sin(o.pitch);
    return [cy, -sy, 0, sp * sy, sp * cy, cp, cp * sy, cp * cy, -sp];
  }

  // the particles shown (walls only when asked), about the box's centre, scaled so that the box's
  // diagonal fits whichever way it is turned
  function centred(frame, box) {
    const all = frame.pos[0].length, idx = [];
    for (let i = 0; i < all; i++) if (frame.walls || frame.kind[i] === 0) idx.push(i);
    const n = idx.length, xyz = new Float32Array(3 * n), rgb = new Float32Array(3 * n);
    const c = [0, 1, 2].map((a) => (box.lo[a] + box.hi[a]) / 2);
    const r = Math.hypot(...[0, 1, 2].map((a) => box.hi[a] - box.lo[a])) / 2 || 1;
    idx.forEach((i, j) => {
      for (let a = 0; a < 3; a++) xyz[3 * j + a] = (frame.pos[a][i] - c[a]) / r;
      const col = frame.kind[i] === 0 ? colour(frame.t[i]) : WALL;
      rgb[3 * j] = col[0] / 255; rgb[3 * j + 1] = col[1] / 255; rgb[3 * j + 2] = col[2] / 255;
    });
    return { xyz, rgb, n, r };
  }

  function view3dGL(root) {
    const canvas = makeCanvas(root);
    let regl;
    try {
      regl = window.createREGL && window.createREGL({ canvas, attributes: { preserveDrawingBuffer: true } });
    } catch (err) {
      regl = null;
    }
    if (!regl) return null;
    let cloud = null, box = null, lastFrame = null;
    const redraw = () => { if (lastFrame) paint(); };
    const o = orbit(canvas, redraw);
    const points = regl({
      vert: `precision mediump float;
        attribute vec3 position; attribute vec3 colour; uniform mat3 turn; uniform float zoom, size;
        varying vec3 c;
        void main() { vec3 p = turn * position; c = colour;
          gl_Position = vec4(p.x * zoom * 0.75, p.y * zoom, p.z * 0.5, 1.0); gl_PointSize = size; }`,
      frag: `precision mediump float; varying vec3 c;
        void main() { vec2 d = gl_PointCoord - 0.5; if (dot(d, d) > 0.25) discard; gl_FragColor = vec4(c, 1.0); }`,
      attributes: { position: regl.prop("xyz"), colour: regl.prop("rgb") },
      uniforms: { turn: regl.prop("turn"), zoom: regl.prop("zoom"), size: regl.prop("size") },
      count: regl.prop("n"), primitive: "points", depth: { enable: true },
    });
    function paint() {
      regl.clear({ color: [1, 1, 1, 1], depth: 1 });
      const m = rotation(o);  // regl takes column-major: the transpose of the rows
      points({ xyz: cloud.xyz, rgb: cloud.rgb, n: cloud.n, zoom: o.zoom * 0.9,
               turn: [m[0], m[3], m[6], m[1], m[4], m[7], m[2], m[5], m[8]],
               size: Math.max(2, Math.min(10, (canvas.height / 2) * o.zoom * lastFrame.dx / cloud.r)) });
    }
    return {
      canvas, webgl: true,
      draw(frame) {
        box = box || bounds(frame.pos, 3);
        lastFrame = frame;
        cloud = centred(frame, box);
        paint();
      },
    };
  }

  // no WebGL: the same orbit projected on a 2D canvas, far points first
  function view3dCanvas(root) {
    const canvas = makeCanvas(root), ctx = canvas.getContext("2d");
    let box = null, lastFrame = null;
    const o = orbit(canvas, () => lastFrame && paint());
    function paint() {
      const cloud = centred(lastFrame, box), m = rotation(o), n = cloud.n;
      const px = new Float32Array(n), py = new Float32Array(n), pz = new Float32Array(n), order = new Uint32Array(n);
      const s = (canvas.height / 2) * o.zoom * 0.9;
      for (let i = 0; i < n; i++) {
        const x = cloud.xyz[3 * i], y = cloud.xyz[3 * i + 1], z = cloud.xyz[3 * i + 2];
        px[i] = canvas.width / 2 + s * (m[0] * x + m[1] * y + m[2] * z);
        py[i] = canvas.height / 2 - s * (m[3] * x + m[4] * y + m[5] * z);
        pz[i] = m[6] * x + m[7] * y + m[8] * z;
        order[i] = i;
      }
      order.sort((a, b) => pz[b] - pz[a]);
      ctx.fillStyle = "#fff";
      ctx.fillRect(0, 0, canvas.width, canvas.height);
      const size = Math.max(1.5, Math.min(8, s * lastFrame.dx / cloud.r));
      for (const i of order) {
        ctx.fillStyle = "rgb(" + (cloud.rgb[3 * i] * 255 | 0) + "," + (cloud.rgb[3 * i + 1] * 255 | 0) + "," +
          (cloud.rgb[3 * i + 2] * 255 | 0) + ")";
        ctx.fillRect(px[i] - size / 2, py[i] - size / 2, size, size);
      }
    }
    return {
      canvas, webgl: false,
      draw(frame) { box = box || bounds(frame.pos, 3); lastFrame = frame; paint(); },
    };
  }

  sphflow.frameView = function (root, dim) {
    const view = dim === 3 ? (view3dGL(root) || view3dCanvas(root)) : view2d(root);
    root.dataset.webgl = String(Boolean(view.webgl));
    return view;
  };
})();
