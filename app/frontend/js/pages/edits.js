// The edit list of a plan: add, change and remove edits (move an origin/insertion by an offset in mm or to a
// point, remove muscles, weaken to a percentage, resect one side of the mandible), with the API's validation
// messages shown at the edit they name. The resection's positions, reconstructions and defect classes come from
// the API's catalog (app/sim/resection.py is their one source).
import { CATALOG } from "../metrics.js";
import { MUSCLE_NAMES, groupedMuscles, muscleLabel } from "../muscles.js";
import { clear, h } from "../ui.js";

const TYPES = {
  move_attachment: "Move an origin or insertion",
  remove_muscle: "Remove muscles",
  scale_strength: "Weaken or strengthen to a percentage",
  resect_mandible: "Resect mandible",
};
const RESECTION = CATALOG.resection;
const POSITION_LABELS = {
  midline: "midline", canine: "canine", premolar4: "first premolar", premolar5: "second premolar",
  molar6: "first molar", angle: "angle", condyle: "condyle (through the neck)",
};
const RECONSTRUCTION_LABELS = {
  none: "none", fibula: "fibula free flap", fibula_condyle: "fibula free flap with a condylar head",
};

function plainSelect(values, value, id, field, labels = {}) {
  return h("select", { id, "data-field": field },
    values.map((v) => h("option", { value: v, selected: v === value }, labels[v] || v)));
}
const AXES = [["x", "x (+ = subject's left)"], ["y", "y (+ = posterior)"], ["z", "z (+ = superior)"]];

let uid = 0;
const nextId = (stem) => `${stem}-${++uid}`;

function muscleSelect(value, id) {
  const select = h("select", { id, "data-field": "muscle", class: "muscle-select" });
  for (const { group, muscles } of groupedMuscles()) {
    select.append(h("optgroup", { label: group }, muscles.map((m) => h("option", { value: m, selected: m === value }, muscleLabel(m)))));
  }
  if (value) select.value = value;
  return select;
}

function numberInput(value, id, field, attrs = {}) {
  return h("input", { type: "number", id, "data-field": field, value: value ?? 0, step: "any", class: "num-input", ...attrs });
}

function labelled(id, text, control, unit) {
  return h("span", { class: "field" }, h("label", { for: id }, text), control, unit ? h("span", { class: "unit" }, unit) : null);
}

function readNumber(input) {
  return input.value.trim() === "" ? null : Number(input.value);
}

/** One edit as form controls; .read() gives the edit's JSON back. */
function editRow(edit, onRemove) {
  const fields = h("div", { class: "edit-fields" });
  const errorBox = h("p", { class: "field-error", role: "alert", hidden: true });
  const typeLabel = h("span", { class: "edit-type" }, TYPES[edit.type] || edit.type);
  const removeButton = h("button", { type: "button", class: "secondary remove-edit" }, "Remove this edit");
  const row = h("li", { class: "edit-row", "data-type": edit.type }, h("div", { class: "edit-head" }, typeLabel, removeButton), fields, errorBox);
  removeButton.addEventListener("click", () => onRemove(row));
  let read;

  if (edit.type === "move_attachment") {
    const mid = nextId("muscle"), eid = nextId("end"), modeId = nextId("mode");
    const muscle = muscleSelect(edit.muscle, mid);
    const end = h("select", { id: eid, "data-field": "end" },
      ["insertion", "origin"].map((v) => h("option", { value: v, selected: v === (edit.end || "insertion") }, v)));
    const toMode = Array.isArray(edit.to_mm);
    const mode = h("select", { id: modeId, "data-field": "mode" },
      h("option", { value: "offset_mm", selected: !toMode }, "by an offset"), h("option", { value: "to_mm", selected: toMode }, "to a point"));
    const values = toMode ? edit.to_mm : edit.offset_mm || [0, 0, 0];
    const coords = AXES.map(([axis, text], i) => {
      const id = nextId(axis);
      return [labelled(id, text, numberInput(values[i], id, `${toMode ? "to_mm" : "offset_mm"}[${i}]`, { "data-axis": i }), "mm"), id];
    });
    mode.addEventListener("change", () => coords.forEach(([, id], i) => {
      fields.querySelector(`#${id}`).dataset.field = `${mode.value}[${i}]`;
    }));
    fields.append(labelled(mid, "Muscle", muscle), labelled(eid, "End", end), labelled(modeId, "Move", mode),
      h("span", { class: "coords" }, coords.map((c) => c[0])));
    read = () => ({
      type: "move_attachment", muscle: muscle.value, end: end.value,
      [mode.value]: coords.map(([, id]) => readNumber(fields.querySelector(`#${id}`))),
    });
  } else if (edit.type === "remove_muscle") {
    const chosen = new Set(edit.muscles || []);
    const table = h("table", { class: "muscle-grid" },
      h("caption", {}, "Muscles to remove (grouped by muscle and side)"),
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "muscle"), h("th", { scope: "col" }, "right"), h("th", { scope: "col" }, "left"))),
      h("tbody", {}, groupedMuscles().map(({ group, muscles }) => h("tr", {},
        h("th", { scope: "row" }, group),
        muscles.map((m) => {
          const id = nextId(`rm-${m}`);
          return h("td", {}, h("input", { type: "checkbox", id, value: m, checked: chosen.has(m), "data-field": "muscles", "aria-label": muscleLabel(m) }));
        })))));
    fields.append(table);
    read = () => ({ type: "remove_muscle", muscles: [...table.querySelectorAll("input:checked")].map((c) => c.value) });
  } else if (edit.type === "scale_strength") {
    const mid = nextId("muscle"), pid = nextId("percent");
    const muscle = muscleSelect(edit.muscle, mid);
    const percent = numberInput(edit.factor !== undefined ? +(edit.factor * 100).toFixed(4) : 50, pid, "factor", { min: 0, max: 200, step: 1 });
    fields.append(labelled(mid, "Muscle", muscle), labelled(pid, "Strength", percent, "% of normal (0 silences it, 200 doubles it)"));
    read = () => {
      const p = readNumber(percent);
      return { type: "scale_strength", muscle: muscle.value, factor: p === null ? null : p / 100 };
    };
  } else if (edit.type === "resect_mandible") {
    const sid = nextId("side"), fid = nextId("from"), tid = nextId("to"), rid = nextId("reconstruction");
    const cid = nextId("defect-class");
    const side = plainSelect(RESECTION.sides, edit.side, sid, "side");
    const from = plainSelect(RESECTION.from_positions, edit.from, fid, "from", POSITION_LABELS);
    const to = plainSelect(RESECTION.to_positions, edit.to, tid, "to", POSITION_LABELS);
    const reconstruction = plainSelect(RESECTION.reconstructions, edit.reconstruction, rid, "reconstruction",
      RECONSTRUCTION_LABELS);
    // the defect class is a way to fill from and to, not a field of the edit: it follows them
    const defect = h("select", { id: cid, class: "defect-class" },
      h("option", { value: "" }, "(by position)"),
      RESECTION.defect_classes.map((c) => h("option", { value: c.name }, `${c.name}: ${POSITION_LABELS[c.from]} to ${POSITION_LABELS[c.to]}`)));
    const matchDefect = () => {
      const found = RESECTION.defect_classes.find((c) => c.from === from.value && c.to === to.value);
      defect.value = found ? found.name : "";
    };
    defect.addEventListener("change", () => {
      const c = RESECTION.defect_classes.find((x) => x.name === defect.value);
      if (!c) return;
      from.value = c.from;
      to.value = c.to;
      matchDefect(); // Brown and Urken name some defects alike: show the first of the names
    });
    from.addEventListener("change", matchDefect);
    to.addEventListener("change", matchDefect);
    matchDefect();
    // implant-borne teeth need a graft to stand in: offered only with one
    const iid = nextId("implants");
    const implants = h("input", { type: "checkbox", id: iid, "data-field": "implants", checked: edit.implants === true });
    const implantsNeedAGraft = () => {
      implants.disabled = reconstruction.value === "none";
      if (implants.disabled) implants.checked = false;
    };
    reconstruction.addEventListener("change", implantsNeedAGraft);
    implantsNeedAGraft();
    fields.append(labelled(cid, "Defect class", defect), labelled(sid, "Side", side), labelled(fid, "From", from),
      labelled(tid, "To", to), labelled(rid, "Reconstruction", reconstruction),
      labelled(iid, "Implant-borne teeth on the graft", implants));
    read = () => ({ type: "resect_mandible", side: side.value, from: from.value, to: to.value,
      reconstruction: reconstruction.value, ...(implants.checked ? { implants: true } : {}) });
  } else {
    // an edit type this page does not know: kept as it is
    fields.append(h("code", {}, JSON.stringify(edit)));
    read = () => edit;
  }
  row.read = read;
  row.showError = (text, field) => {
    errorBox.textContent = text;
    errorBox.hidden = false;
    row.classList.add("invalid");
    // "edits[0].offset_mm[1]" marks that coordinate, "edits[0].offset_mm" all three, "edits[0]" the first control
    const sub = field ? field.replace(/^edits\[\d+\]\.?/, "") : "";
    const controls = [...fields.querySelectorAll("[data-field]")];
    let targets = sub ? controls.filter((el) => el.dataset.field === sub) : [];
    if (!targets.length && sub) targets = controls.filter((el) => el.dataset.field.startsWith(sub + "["));
    if (!targets.length && sub) targets = controls.filter((el) => sub.startsWith(el.dataset.field));
    if (!targets.length) targets = controls.slice(0, 1);
    targets.forEach((el) => el.setAttribute("aria-invalid", "true"));
    return targets[0];
  };
  row.clearError = () => {
    errorBox.hidden = true;
    row.classList.remove("invalid");
    fields.querySelectorAll("[aria-invalid]").forEach((el) => el.removeAttribute("aria-invalid"));
  };
  return row;
}

/** The editor: {element, read(), showErrors(apiError) → whether any error was placed, clearErrors()}. */
export function editsEditor(initial = []) {
  const list = h("ol", { class: "edit-list", id: "edit-list" });
  const empty = h("p", { class: "muted" }, "No edits: this plan is the unedited jaw.");
  const refresh = () => { empty.hidden = list.children.length > 0; };
  const remove = (row) => { row.remove(); refresh(); };
  for (const e of initial) list.append(editRow(e, remove));
  const typeId = "new-edit-type";
  const typeSelect = h("select", { id: typeId }, Object.entries(TYPES).map(([v, text]) => h("option", { value: v }, text)));
  const add = h("button", { type: "button", id: "add-edit" }, "Add edit");
  add.addEventListener("click", () => {
    const type = typeSelect.value;
    const blank = type === "move_attachment" ? { type, muscle: "rsm", end: "insertion", offset_mm: [0, 0, 0] }
      : type === "remove_muscle" ? { type, muscles: [] }
      : type === "resect_mandible" ? { type, side: "right", from: "canine", to: "condyle", reconstruction: "fibula" }
      : { type, muscle: "rsm", factor: 0.5 };
    const row = editRow(blank, remove);
    list.append(row);
    refresh();
    row.querySelector("select, input")?.focus();
  });
  refresh();
  const element = h("div", { class: "edits-editor" },
    h("p", { class: "muted small" }, "Offsets and points in mm, subject frame: +x subject's left, +y posterior, +z superior."),
    list, empty,
    h("div", { class: "toolbar" }, h("label", { for: typeId }, "New edit"), typeSelect, add));

  // The 3D view only shows a clicked muscle; its explicit "Add … to the plan" button (naming the side) posts
  // {type: "posselt:muscle", muscle}. That appends a NEW edit of the kind chosen under "New edit" for that muscle:
  // an edit already in the list, saved or not, is never changed by the 3D view.
  const picked = h("p", { class: "muted small", role: "status", id: "picked-muscle" });
  element.append(picked);
  const blankFor = (type, muscle) => (type === "remove_muscle" ? { type, muscles: [muscle] }
    : type === "scale_strength" ? { type, muscle, factor: 0.5 } : { type: "move_attachment", muscle, end: "insertion", offset_mm: [0, 0, 0] });
  const onMessage = (e) => {
    if (!element.isConnected) return window.removeEventListener("message", onMessage);
    if (e.origin !== location.origin || !e.data || e.data.type !== "posselt:muscle") return;
    const muscle = String(e.data.muscle);
    if (!MUSCLE_NAMES.includes(muscle)) return;
    const type = TYPES[typeSelect.value] && typeSelect.value !== "resect_mandible" ? typeSelect.value : "move_attachment";
    const row = editRow(blankFor(type, muscle), remove);
    list.append(row);
    refresh();
    row.querySelector("select, input")?.focus();
    picked.textContent = `Edit ${list.children.length} added from the 3D view: ${TYPES[type].toLowerCase()}, `
      + `${muscleLabel(muscle)}. Not saved yet.`;
  };
  window.addEventListener("message", onMessage);

  return {
    element,
    read: () => [...list.children].map((row) => row.read()),
    clearErrors: () => [...list.children].forEach((row) => row.clearError()),
    /** Put each of the error's fields next to its edit; returns the fields it could not place. */
    showErrors(err) {
      const rest = [];
      const fields = err.fields && err.fields.length ? err.fields : [{ field: err.field, message: err.message }];
      let focused = false;
      for (const f of fields) {
        const m = f.field && f.field.match(/^edits\[(\d+)\]/);
        const row = m && list.children[Number(m[1])];
        if (!row) { rest.push(f); continue; }
        const target = row.showError(f.message, f.field);
        if (!focused && target) { target.focus(); focused = true; }
      }
      return rest;
    },
    clear: () => { clear(list); refresh(); },
  };
}
