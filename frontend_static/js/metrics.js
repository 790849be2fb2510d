// The five metrics of the protocol (app/planner/metrics.py), each with the raw quantities it is made of.
import { h, num } from "./ui.js";

export const FIVE = [
  { key: "accuracy_per_mm", short: "Accuracy", label: "Accuracy (Ac)", unit: "1/mm",
    raw: [["mean_error_mm", "mean final distance", "mm"], ["median_error_mm", "median final distance", "mm"]] },
  { key: "metabolic_efficiency_per_n", short: "Efficiency", label: "Metabolic efficiency (ME)", unit: "1/N",
    raw: [["mean_tension_n", "mean muscle tension", "N"]] },
  { key: "agility_per_s", short: "Agility", label: "Agility (Ag)", unit: "1/s", raw: [["mean_reach_time_s", "mean time to within 1 mm", "s"]] },
  { key: "rom_percent", short: "ROM", label: "Range of motion (ROM)", unit: "%", raw: [["rom_volume_mm3", "hull of reached points", "mm³"]] },
  { key: "symmetry", short: "Symmetry", label: "Symmetry (Sym)", unit: "1", raw: [["mean_asymmetry", "mean left–right excitation difference", "1"]] },
];

/** Every compared quantity in display order: [{key, label, unit, primary}] */
export function allRows() {
  const out = [];
  for (const m of FIVE) {
    out.push({ key: m.key, label: m.label, unit: m.unit, primary: true });
    for (const [key, label, unit] of m.raw) out.push({ key, label, unit, primary: false });
  }
  return out;
}

export function unitText(unit) {
  return unit && unit !== "1" ? unit : "";
}

export function meanSd(values) {
  const v = values.filter((x) => typeof x === "number" && Number.isFinite(x));
  if (!v.length) return { mean: null, sd: null, n: 0 };
  const mean = v.reduce((a, b) => a + b, 0) / v.length;
  const sd = v.length >= 2 ? Math.sqrt(v.reduce((a, b) => a + (b - mean) ** 2, 0) / (v.length - 1)) : null;
  return { mean, sd, n: v.length };
}

export function meanSdText({ mean, sd, n }, unit = "") {
  if (mean === null || mean === undefined) return "–";
  const u = unitText(unit);
  const body = sd === null || sd === undefined ? num(mean) : `${num(mean)} ± ${num(sd)}`;
  return `${body}${u ? " " + u : ""}`;
}

/** A table of the five metrics and their raw quantities for one plan's evaluations (one per seed). */
export function evaluationsTable(evaluations, caption) {
  const seeds = evaluations.map((e) => e.seed);
  const rows = allRows().map((r) => {
    const stats = meanSd(evaluations.map((e) => e.metrics[r.key]));
    return h("tr", { class: r.primary ? "primary" : "raw", "data-metric": r.key },
      h("th", { scope: "row" }, r.primary ? r.label : h("span", { class: "raw-label" }, r.label)),
      h("td", { class: "num", "data-value": stats.mean ?? "" }, meanSdText(stats, r.unit)));
  });
  return h("table", { class: "metrics" },
    h("caption", {}, caption || `mean ± sd over ${seeds.length} seed${seeds.length === 1 ? "" : "s"} (${seeds.join(", ")})`),
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "metric"), h("th", { scope: "col", class: "num" }, "mean ± sd"))),
    h("tbody", {}, rows));
}
