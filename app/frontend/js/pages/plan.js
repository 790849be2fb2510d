// A plan: its edits (editor with inline validation, saved as a new version once it has results), a preview of
// the edited envelope, retraining (seeds, budget, live progress, cancel), its results (day 0 and adapted per
// seed, the recovery curve), versions and diffs.
import { api } from "../api.js";
import { CATALOG, evaluationsTable } from "../metrics.js";
import { loadRecovery } from "../recovery.js";
import { busy, clear, h, leavePage, link, message, section, setTitle, when } from "../ui.js";
import { editsEditor } from "./edits.js";
import { watchJob } from "./jobs.js";
import { latestPerSeed, loadEnvelope, viewerFrame } from "./subjects.js";

function nameField(value) {
  const input = h("input", { id: "plan-name", name: "name", value: value || "", required: true, maxlength: 200 });
  const error = h("p", { class: "field-error", role: "alert", hidden: true, id: "plan-name-error" });
  return { input, error, element: h("div", { class: "field-block" }, h("label", { for: "plan-name" }, "Plan name"), input, error) };
}

function notesField(value) {
  const input = h("textarea", { id: "plan-notes", rows: 2, maxlength: 20000 }, value || "");
  return { input, element: h("div", { class: "field-block" }, h("label", { for: "plan-notes" }, "Notes"), input) };
}

/** Show an API error: fields of edits at their edit, the name at the name, anything else in `box`. */
function showSaveError(err, editor, name, box) {
  editor.clearErrors();
  name.error.hidden = true;
  name.input.removeAttribute("aria-invalid");
  if (err.status === 412) {
    const reload = h("button", { type: "button", class: "secondary" }, "Reload the plan (your changes here are lost)");
    reload.addEventListener("click", () => window.dispatchEvent(new HashChangeEvent("hashchange")));
    box.append(message(`${err.message}: someone saved it meanwhile. Reload to see their version, then edit again.`), reload);
    return;
  }
  if (err.status !== 422 && err.status !== 409) {
    box.append(message(err.message));
    return;
  }
  const rest = editor.showErrors(err).filter((f) => {
    if (f.field === "name") {
      name.error.textContent = f.message;
      name.error.hidden = false;
      name.input.setAttribute("aria-invalid", "true");
      name.input.focus();
      return false;
    }
    return true;
  });
  box.append(message(rest.length ? rest.map((f) => (f.field ? `${f.field}: ${f.message}` : f.message)).join("; ")
    : "The plan was not saved: see the messages at the edits above."));
}

export async function newPlanPage(view, { params }) {
  const subjectId = Number(params.get("subject"));
  if (!subjectId) throw new Error("No subject given: open a subject and choose “New plan”.");
  const subject = await api.get(`/subjects/${subjectId}`);
  setTitle("New plan");
  const name = nameField("");
  const notes = notesField("");
  const editor = editsEditor([]);
  const box = h("div", { id: "save-messages", "aria-live": "polite" });
  const save = h("button", { type: "submit", id: "save-plan" }, "Create plan");
  const form = h("form", { id: "plan-form", novalidate: true }, name.element, notes.element,
    h("h2", {}, "Edits"), editor.element, box, h("div", { class: "toolbar" }, save));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    busy(save, null, async () => {
      box.replaceChildren();
      try {
        const plan = await api.post("/plans", { subject_id: subjectId, name: name.input.value.trim(), notes: notes.input.value, edits: editor.read() });
        location.hash = `#/plans/${plan.id}`;
      } catch (err) {
        showSaveError(err, editor, name, box);
      }
    });
  });
  clear(view,
    h("p", { class: "crumbs" }, link("#/subjects", "Subjects"), " / ", link(`#/subjects/${subjectId}`, subject.code), " / new plan"),
    h("h1", {}, `New plan for ${subject.code}`),
    section("Plan", form));
  name.input.focus();
}

export async function planPage(view, { args: [id], params }) {
  const { data: plan, etag } = await api.request("GET", `/plans/${id}`);
  const subject = await api.get(`/subjects/${plan.subject_id}`);
  setTitle(plan.name);

  const name = nameField(plan.name);
  const notes = notesField(plan.notes);
  const editor = editsEditor(plan.edits);
  const saveBox = h("div", { id: "save-messages", "aria-live": "polite" });
  const save = h("button", { type: "submit", id: "save-plan" }, plan.frozen ? "Save as a new version" : "Save");
  const form = h("form", { id: "plan-form", novalidate: true }, name.element, notes.element, h("h3", {}, "Edits"), editor.element, saveBox,
    h("div", { class: "toolbar" }, save,
      h("span", { class: "muted small" }, plan.frozen
        ? "This version has results, so it stays as it is: saving makes a new version."
        : "No results yet: saving changes this version in place.")));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    busy(save, null, async () => {
      saveBox.replaceChildren();
      try {
        const reply = await api.patch(`/plans/${id}`, { name: name.input.value.trim(), notes: notes.input.value, edits: editor.read() },
          { headers: etag ? { "If-Match": etag } : {} });
        const saved = reply.plan;
        const target = `#/plans/${saved.id}?saved=${reply.new_version ? "version" : "in-place"}`;
        if (location.hash !== target) {
          location.hash = target; // the router draws the saved plan
        } else {
          leavePage();
          await planPage(view, { args: [saved.id], params: new URLSearchParams("saved=in-place") });
        }
      } catch (err) {
        showSaveError(err, editor, name, saveBox);
      }
    });
  });

  const savedNote = params.get("saved") === "version" ? message(`Saved as version ${plan.version}.`, "ok")
    : params.get("saved") === "in-place" ? message("Saved.", "ok") : null;

  // the edited envelope over the unedited one, with the clinical readout and bite force of both: loaded with
  // the page for every plan; where the envelope job has not run yet, the box says so and offers to queue it
  const envelopeBox = h("div", { id: "plan-envelope" });
  const showEnvelope = async () => {
    let base = null;
    if (plan.edits.length) {
      try {
        base = { label: "unedited", envelope: await api.get(`/subjects/${plan.subject_id}/envelope`) };
      } catch {
        base = null; // the unedited envelope is only for contrast
      }
    }
    return loadEnvelope(envelopeBox, `/plans/${id}/envelope`, `plan ${plan.name} v${plan.version}`, base, {
      missing: "The edited jaw's envelope, clinical readout (mm) and bite force (N) are not computed yet.",
      compute: "Compute the envelope, clinical readout and bite force (an envelope job, a few minutes)",
    });
  };

  // retraining
  const jobsBox = h("div", { id: "plan-jobs" });
  const resultsBox = h("div", { id: "plan-results" });
  const recoveryBox = h("div", { id: "plan-recovery" });
  const trainBox = h("div", { "aria-live": "polite" });
  // three seeds by default: the fewest from which a comparison can tell an effect from seed noise
  const seeds = h("input", { id: "train-seeds", value: "0, 1, 2", inputmode: "numeric", "aria-describedby": "train-seeds-help" });
  const budgetKind = h("select", { id: "train-budget-kind" }, h("option", { value: "total_steps" }, "environment steps"), h("option", { value: "minutes" }, "minutes"));
  const budget = h("input", { id: "train-budget", type: "number", value: CATALOG.training_limits.suggested_total_steps, min: 1, step: "any" });
  // where training starts: the plan's default (the server's rule: a bone plan from scratch) unless chosen
  const planDefault = plan.retrain_warm_starts ? "the subject's baseline brain" : "from scratch (the plan resects bone)";
  const start = h("select", { id: "train-start", "aria-describedby": "train-start-help" },
    h("option", { value: "" }, `as the plan suggests: ${planDefault}`),
    h("option", { value: "baseline" }, "the subject's baseline brain"),
    h("option", { value: "scratch" }, "from scratch"));
  const queue = h("button", { type: "submit", id: "queue-training" }, "Queue training");
  const trainForm = h("form", { id: "train-form", novalidate: true, class: "train-form" },
    h("span", { class: "field" }, h("label", { for: "train-seeds" }, "Seeds"), seeds,
      h("span", { id: "train-seeds-help", class: "muted small" }, "comma-separated, one job each")),
    h("span", { class: "field" }, h("label", { for: "train-budget" }, "Budget"), budget, h("label", { for: "train-budget-kind", class: "sr-only" }, "budget unit"), budgetKind),
    h("span", { class: "field" }, h("label", { for: "train-start" }, "Start from"), start,
      h("span", { id: "train-start-help", class: "muted small" }, "day 0 is the baseline brain on this jaw either way")),
    queue);
  trainForm.addEventListener("submit", (e) => {
    e.preventDefault();
    busy(queue, trainBox, async () => {
      const list = seeds.value.split(/[\s,]+/).filter(Boolean);
      const parsed = list.map(Number);
      if (!list.length || parsed.some((s) => !Number.isInteger(s) || s < 0)) {
        seeds.setAttribute("aria-invalid", "true");
        seeds.focus();
        throw new Error("Seeds: whole numbers ≥ 0, separated by commas (e.g. 0, 1, 2).");
      }
      seeds.removeAttribute("aria-invalid");
      const amount = Number(budget.value);
      const body = { seeds: parsed, [budgetKind.value]: budgetKind.value === "total_steps" ? Math.round(amount) : amount };
      if (start.value) body.warm_start = start.value === "baseline";
      const reply = await api.post(`/plans/${id}/jobs`, body);
      trainBox.append(message(`Queued ${reply.jobs.length} job${reply.jobs.length === 1 ? "" : "s"}.`, "ok"));
      for (const job of reply.jobs) watchJob(job, jobsBox, { onEnd: () => loadResults() });
    });
  });

  const loadResults = async () => {
    try {
      loadRecovery(recoveryBox, id);
      const results = await api.get(`/plans/${id}/results`);
      // the retrained results; day 0 rows (and seeds whose brain never moved) are in the recovery below
      const evaluations = latestPerSeed(results.evaluations);
      if (!evaluations.length) {
        clear(resultsBox, h("p", { class: "muted" }, results.evaluations.length
          ? "No retrained result yet: the budget ended before the brain's first update (day 0 only, below)."
          : "No results yet: queue a training."));
        return;
      }
      clear(resultsBox, evaluationsTable(evaluations),
        h("div", { class: "toolbar" },
          h("a", { class: "button", id: "compare-plan", href: `#/compare?plans=${id}` }, "Compare with the baseline"),
          evaluations.map((e) => h("a", { href: `/api/v1/evaluations/${e.id}/trajectories.csv`, download: "" }, `trajectory CSV, seed ${e.seed}`))));
    } catch (err) {
      clear(resultsBox, message(err.message));
    }
  };

  // versions and diffs
  const versions = (await api.get(`/plans/${id}/versions?limit=200`)).items;
  const diffBox = h("div", { id: "diff-result", "aria-live": "polite" });
  const pick = (sid, selected) => h("select", { id: sid }, versions.map((v) => h("option", { value: v.id, selected: v.id === selected }, `v${v.version} (plan ${v.id})`)));
  const fromSel = pick("diff-from", plan.previous_version_id || versions[0].id);
  const toSel = pick("diff-to", id);
  const diffButton = h("button", { type: "button", id: "diff-button" }, "Show differences");
  diffButton.addEventListener("click", () => busy(diffButton, diffBox, async () => {
    const diff = await api.get(`/plans/${toSel.value}/diff?against=${fromSel.value}`);
    const items = diff.edits.map((op) => h("li", { class: `diff-${op.op}` }, h("strong", {}, op.op), " ", op.description));
    clear(diffBox,
      diff.name ? h("p", {}, `name: “${diff.name.from}” → “${diff.name.to}”`) : null,
      diff.notes ? h("p", {}, "notes changed") : null,
      items.length ? h("ul", { class: "diff" }, items) : h("p", { class: "muted" }, "Neither has edits."),
      h("p", { class: "muted small" }, diff.identical_model ? "Both give the same jaw model." : "The jaw models differ."));
  }));

  clear(view,
    h("p", { class: "crumbs" }, link("#/subjects", "Subjects"), " / ", link(`#/subjects/${subject.id}`, subject.code), " / ", plan.name),
    h("h1", {}, `${plan.name} `, h("span", { class: "badge" }, `v${plan.version}`), plan.frozen ? h("span", { class: "badge" }, "has results") : null,
      plan.archived_at ? h("span", { class: "badge badge-warn" }, "archived") : null),
    plan.is_latest ? null : message("This is not the newest version of the plan: see Versions below.", "info"),
    savedNote,
    h("div", { class: "grid-2" },
      section("Edits", form),
      section("Envelope and clinical readout", h("p", { class: "muted small" },
        "The edited jaw's envelope of motion over the unedited one, and what a clinician measures on both: ",
        "opening, protrusion and laterotrusions in mm, bite force in N. Saved edits only: save to see a change."), envelopeBox)),
    section("Retrain", trainForm, trainBox, jobsBox),
    section("Results", resultsBox),
    section("Recovery", h("p", { class: "muted small" },
      "Day 0 is the starting brain on the edited jaw before any update; adapted is the brain after retraining."), recoveryBox),
    section("Versions", h("p", { class: "muted small" }, `${versions.length} version${versions.length === 1 ? "" : "s"}; created ${when(plan.created_at)}.`),
      h("div", { class: "toolbar" }, h("label", { for: "diff-from" }, "From"), fromSel, h("label", { for: "diff-to" }, "to"), toSel, diffButton), diffBox),
    section("3D view", viewerFrame(`/viewer/?subject=${plan.subject_id}&plans=${id}`, `3D view of plan ${plan.name}`)));

  loadResults();
  showEnvelope();
  try {
    const jobs = await api.get(`/jobs?plan_id=${id}&limit=20`);
    for (const job of jobs.items.filter((j) => j.kind === "train" && (j.state === "queued" || j.state === "running"))) {
      watchJob(job, jobsBox, { onEnd: () => loadResults() });
    }
  } catch (err) {
    jobsBox.append(message(err.message));
  }
}
