// Hand-written SVG charts: envelope projections, radar, grouped bars, excitation heatmaps. Every chart has a
// title and an accessible description; numbers are in the units the axis names.

const SVG = "http://www.w3.org/2000/svg";

function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) if (v !== null && v !== undefined) el.setAttribute(k, String(v));
  for (const c of children.flat()) if (c !== null && c !== undefined) el.append(c instanceof Node ? c : String(c));
  return el;
}

function svgRoot(width, height, label) {
  return s("svg", { viewBox: `0 0 ${width} ${height}`, width, height, role: "img", "aria-label": label, class: "chart" },
    s("title", {}, label));
}

function fmt(v) {
  return Math.abs(v) >= 100 ? v.toFixed(0) : Math.abs(v) >= 10 ? v.toFixed(1) : v.toFixed(2);
}

function niceTicks(lo, hi, count = 5) {
  const span = hi - lo || 1;
  const step0 = span / count;
  const mag = 10 ** Math.floor(Math.log10(step0));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((m) => m >= step0) || mag * 10;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9; t += step) out.push(Math.abs(t) < 1e-12 ? 0 : t);
  return out;
}

function hull2d(points) {
  const p = points.map((q) => [q[0], q[1]]).sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  if (p.length < 3) return p;
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lower = [];
  for (const q of p) {
    while (lower.length >= 2 && cross(lower[lower.length - 2], lower[lower.length - 1], q) <= 0) lower.pop();
    lower.push(q);
  }
  const upper = [];
  for (const q of p.slice().reverse()) {
    while (upper.length >= 2 && cross(upper[upper.length - 2], upper[upper.length - 1], q) <= 0) upper.pop();
    upper.push(q);
  }
  return lower.slice(0, -1).concat(upper.slice(0, -1));
}

const VIEWS = [
  // [title, horizontal axis (index, sign, label), vertical axis (index, sign, label)]
  ["Frontal (seen from the front)", [0, 1, "x: subject's left → (mm)"], [2, 1, "z: superior ↑ (mm)"]],
  ["Sagittal (seen from the left)", [1, -1, "anterior → (−y, mm)"], [2, 1, "z: superior ↑ (mm)"]],
  ["Horizontal (seen from above)", [0, 1, "x: subject's left → (mm)"], [1, -1, "anterior ↑ (−y, mm)"]],
];

/**
 * Envelope of motion as three projections of its boundary (relative to ICP, mm).
 * layers: [{label, envelope, cls}] — envelope as GET /subjects/{id}/envelope returns it.
 */
export function envelopeFigure(layers) {
  const wrap = document.createElement("div");
  wrap.className = "envelope-figure";
  const rel = layers.map((layer) => {
    const icp = layer.envelope.icp_mm || layer.envelope.endpoints_mm.ICP;
    const sub = (p) => [p[0] - icp[0], p[1] - icp[1], p[2] - icp[2]];
    return {
      ...layer,
      boundary: (layer.envelope.boundary_mm || []).map(sub),
      ends: Object.entries(layer.envelope.endpoints_mm || {}).map(([n, p]) => [n, sub(p)]),
    };
  });
  for (const [title, [hi, hs, hl], [vi, vs, vl]] of VIEWS) {
    const W = 300, H = 260, m = { l: 44, r: 10, t: 24, b: 38 };
    const all = rel.flatMap((r) => [...r.boundary, ...r.ends.map((e) => e[1])]);
    const xs = all.map((p) => hs * p[hi]), ys = all.map((p) => vs * p[vi]);
    let x0 = Math.min(...xs, 0), x1 = Math.max(...xs, 0), y0 = Math.min(...ys, 0), y1 = Math.max(...ys, 0);
    const span = Math.max(x1 - x0, y1 - y0) * 1.08 + 2;
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    x0 = cx - span / 2; x1 = cx + span / 2; y0 = cy - span / 2; y1 = cy + span / 2;
    const pw = W - m.l - m.r, ph = H - m.t - m.b, side = Math.min(pw, ph);
    const X = (v) => m.l + ((v - x0) / (x1 - x0)) * side;
    const Y = (v) => m.t + side - ((v - y0) / (y1 - y0)) * side;
    const svg = svgRoot(W, H, `Envelope of motion, ${title}`);
    svg.append(s("text", { x: m.l, y: 15, class: "chart-title" }, title));
    for (const t of niceTicks(x0, x1)) {
      svg.append(s("line", { x1: X(t), x2: X(t), y1: m.t, y2: m.t + side, class: "grid" }));
      svg.append(s("text", { x: X(t), y: m.t + side + 13, class: "tick", "text-anchor": "middle" }, fmt(t)));
    }
    for (const t of niceTicks(y0, y1)) {
      svg.append(s("line", { x1: m.l, x2: m.l + side, y1: Y(t), y2: Y(t), class: "grid" }));
      svg.append(s("text", { x: m.l - 4, y: Y(t) + 3, class: "tick", "text-anchor": "end" }, fmt(t)));
    }
    svg.append(s("text", { x: m.l + side / 2, y: H - 6, class: "axis-label", "text-anchor": "middle" }, hl));
    svg.append(s("text", { x: 10, y: m.t + side / 2, class: "axis-label", "text-anchor": "middle",
      transform: `rotate(-90 10 ${m.t + side / 2})` }, vl));
    rel.forEach((r, k) => {
      const pts = [...r.boundary, ...r.ends.map((e) => e[1])].map((p) => [X(hs * p[hi]), Y(vs * p[vi])]);
      const outline = hull2d(pts);
      if (outline.length >= 3) {
        svg.append(s("polygon", { points: outline.map((q) => q.join(",")).join(" "), class: `hull series-${k}` }));
      }
      for (const [n, p] of r.ends) {
        const x = X(hs * p[hi]), y = Y(vs * p[vi]);
        svg.append(s("circle", { cx: x, cy: y, r: 2.5, class: `endpoint series-${k}` }, s("title", {}, `${r.label}: ${n}`)));
        if (k === 0) svg.append(s("text", { x: x + 4, y: y - 3, class: "endpoint-label" }, n));
      }
    });
    wrap.append(svg);
  }
  const legend = document.createElement("ul");
  legend.className = "legend";
  rel.forEach((r, k) => {
    const li = document.createElement("li");
    li.innerHTML = "";
    li.append(s("svg", { width: 12, height: 12, "aria-hidden": "true" }, s("rect", { width: 12, height: 12, class: `swatch series-${k}` })));
    li.append(` ${r.label} (hull ${r.envelope.hull_volume_mm3 != null ? r.envelope.hull_volume_mm3.toFixed(0) : "–"} mm³)`);
    legend.append(li);
  });
  wrap.append(legend);
  return wrap;
}

/** Radar: axes [{label}], series [{label, values: [ratio to baseline]}]; 1 = the baseline. */
export function radarChart(axes, series, { title = "Metrics relative to the baseline (baseline = 1)" } = {}) {
  const W = 420, H = 360, cx = 210, cy = 185, R = 130;
  const maxV = Math.max(1.5, ...series.flatMap((x) => x.values.filter((v) => Number.isFinite(v))));
  const svg = svgRoot(W, H, title);
  svg.append(s("text", { x: 10, y: 16, class: "chart-title" }, title));
  const angle = (i) => -Math.PI / 2 + (2 * Math.PI * i) / axes.length;
  const pt = (i, v) => [cx + Math.cos(angle(i)) * (R * v) / maxV, cy + Math.sin(angle(i)) * (R * v) / maxV];
  for (const ring of niceTicks(0, maxV, 3).filter((t) => t > 0)) {
    const poly = axes.map((_, i) => pt(i, ring).join(",")).join(" ");
    svg.append(s("polygon", { points: poly, class: ring === 1 ? "grid grid-strong" : "grid" }));
    svg.append(s("text", { x: cx + 3, y: cy - (R * ring) / maxV - 2, class: "tick" }, fmt(ring)));
  }
  axes.forEach((a, i) => {
    const [x, y] = pt(i, maxV);
    svg.append(s("line", { x1: cx, y1: cy, x2: x, y2: y, class: "grid" }));
    const [lx, ly] = pt(i, maxV * 1.13);
    svg.append(s("text", { x: lx, y: ly + 4, class: "axis-label", "text-anchor": lx < cx - 5 ? "end" : lx > cx + 5 ? "start" : "middle" }, a.label));
  });
  series.forEach((ser, k) => {
    const pts = ser.values.map((v, i) => pt(i, Number.isFinite(v) ? Math.max(0, v) : 0));
    svg.append(s("polygon", { points: pts.map((p) => p.join(",")).join(" "), class: `radar series-${k}` },
      s("title", {}, `${ser.label}: ${ser.values.map((v, i) => `${axes[i].label} ${Number.isFinite(v) ? v.toFixed(2) : "–"}`).join(", ")}`)));
  });
  return withLegend(svg, series.map((x) => x.label));
}

/** Grouped bars: categories (x), series [{label, values}], y axis label with unit. */
export function groupedBarChart(categories, series, { title, yLabel }) {
  const W = Math.max(640, 34 * categories.length * Math.max(1, series.length) / 1.5 + 80), H = 300;
  const m = { l: 54, r: 10, t: 26, b: 70 };
  const maxV = Math.max(1e-9, ...series.flatMap((x) => x.values.filter((v) => Number.isFinite(v))));
  const ticks = niceTicks(0, maxV * 1.05, 5);
  const top = Math.max(maxV * 1.05, ticks[ticks.length - 1] || 1);
  const pw = W - m.l - m.r, ph = H - m.t - m.b;
  const Y = (v) => m.t + ph - (v / top) * ph;
  const svg = svgRoot(W, H, title);
  svg.append(s("text", { x: 10, y: 16, class: "chart-title" }, title));
  for (const t of ticks) {
    svg.append(s("line", { x1: m.l, x2: m.l + pw, y1: Y(t), y2: Y(t), class: "grid" }));
    svg.append(s("text", { x: m.l - 4, y: Y(t) + 3, class: "tick", "text-anchor": "end" }, fmt(t)));
  }
  svg.append(s("text", { x: 12, y: m.t + ph / 2, class: "axis-label", "text-anchor": "middle",
    transform: `rotate(-90 12 ${m.t + ph / 2})` }, yLabel));
  const gw = pw / categories.length, bw = (gw * 0.8) / Math.max(1, series.length);
  categories.forEach((c, i) => {
    const gx = m.l + i * gw + gw * 0.1;
    series.forEach((ser, k) => {
      const v = ser.values[i];
      if (!Number.isFinite(v)) return;
      svg.append(s("rect", { x: gx + k * bw, y: Y(v), width: Math.max(1, bw - 1), height: Y(0) - Y(v), class: `bar series-${k}` },
        s("title", {}, `${ser.label}, ${c}: ${v.toFixed(2)}`)));
    });
    const lx = gx + gw * 0.4, ly = m.t + ph + 8;
    svg.append(s("text", { x: lx, y: ly, class: "tick", "text-anchor": "end", transform: `rotate(-50 ${lx} ${ly})` }, c));
  });
  return withLegend(svg, series.map((x) => x.label));
}

function withLegend(svg, labels) {
  const wrap = document.createElement("figure");
  wrap.className = "chart-wrap";
  wrap.append(svg);
  const legend = document.createElement("figcaption");
  legend.className = "legend";
  labels.forEach((label, k) => {
    const item = document.createElement("span");
    item.append(s("svg", { width: 12, height: 12, "aria-hidden": "true" }, s("rect", { width: 12, height: 12, class: `swatch series-${k}` })));
    item.append(` ${label}`);
    legend.append(item);
  });
  wrap.append(legend);
  return wrap;
}

/**
 * Excitation heatmap as in Fig. 6 of Abdi et al. 2020: one row per muscle, time across, the movement sequence's
 * targets marked. run: a protocol run (names, steps_per_target, step_s, muscles, excitations [steps][24]).
 */
export function excitationHeatmap(run, { title, maxColumns = 240 } = {}) {
  const steps = run.excitations.length, muscles = run.muscles;
  const bin = Math.max(1, Math.ceil(steps / maxColumns));
  const cols = Math.ceil(steps / bin);
  const cellW = Math.max(1, Math.min(4, 720 / cols)), cellH = 9;
  const m = { l: 40, r: 60, t: 24, b: 40 };
  const W = m.l + cols * cellW + m.r, H = m.t + muscles.length * cellH + m.b;
  const label = title || "Muscle excitations over the movement sequence";
  const svg = svgRoot(W, H, label);
  svg.append(s("text", { x: 4, y: 15, class: "chart-title" }, label));
  for (let j = 0; j < muscles.length; j++) {
    svg.append(s("text", { x: m.l - 4, y: m.t + j * cellH + cellH - 1.5, class: "tick tick-small", "text-anchor": "end" }, muscles[j]));
    for (let c = 0; c < cols; c++) {
      let sum = 0, n = 0;
      for (let t = c * bin; t < Math.min(steps, (c + 1) * bin); t++) { sum += run.excitations[t][j]; n++; }
      const v = n ? sum / n : 0;
      svg.append(s("rect", { x: m.l + c * cellW, y: m.t + j * cellH, width: cellW + 0.05, height: cellH, fill: heat(v) }));
    }
  }
  const per = run.steps_per_target, stepS = run.step_s;
  run.names.forEach((name, i) => {
    const x = m.l + ((i * per) / bin) * cellW;
    svg.append(s("line", { x1: x, x2: x, y1: m.t, y2: m.t + muscles.length * cellH + 4, class: "segment" }));
    svg.append(s("text", { x: x + 2, y: m.t + muscles.length * cellH + 14, class: "tick" }, name));
  });
  svg.append(s("text", { x: m.l, y: H - 6, class: "axis-label" },
    `time → (${(steps * stepS).toFixed(1)} s in all, ${(per * stepS).toFixed(1)} s per target)`));
  // colour scale
  const sx = m.l + cols * cellW + 14;
  for (let k = 0; k <= 10; k++) {
    svg.append(s("rect", { x: sx, y: m.t + (10 - k) * 8, width: 10, height: 8, fill: heat(k / 10) }));
  }
  svg.append(s("text", { x: sx + 13, y: m.t + 7, class: "tick" }, "1"));
  svg.append(s("text", { x: sx + 13, y: m.t + 88, class: "tick" }, "0"));
  return svg;
}

/** 0 → pale, 1 → dark red (excitation is dimensionless, in [0, 1]). */
export function heat(v) {
  const t = Math.max(0, Math.min(1, v));
  const r = Math.round(255 - 70 * t), g = Math.round(250 - 220 * t), b = Math.round(235 - 200 * t);
  return `rgb(${r},${g},${b})`;
}
