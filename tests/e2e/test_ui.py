"""The surgeon's browser UI end to end: a real server with a real worker, Debian's Chromium, tiny real trainings.

The story of issue 6: sign in, open the reference subject, write a plan with an edit (a bad one first, to see the
inline message), queue a tiny retrain and watch its progress bar finish, compare with the baseline and check that
every number on the screen is the API's, save a new version and diff it; cancel a running training; and no page,
script or API answers without a session. Screenshots of each screen land in test-artifacts/e2e/.
"""

from __future__ import annotations

import json
import re

import httpx
import pytest
from playwright.sync_api import expect

from app.planner.recovery import DEFAULT_RETRAIN_STEPS
from app.planner.training import RECIPES
from app.rl.train import minimum_steps
from app.sim.envelope import _shipped_reference_path
from tests.e2e import axe
from tests.e2e.conftest import signed_in_context

SEEDS = [0, 1, 2]  # three seeds a side, so the page has a seed spread to judge each difference against
#: env steps of a tiny warm-started retrain: the fewest that surely update the brain (the replay buffer's fill,
#: then a couple of updates), so the protocol runs dominate
TINY_STEPS = max(minimum_steps(recipe(), critic_warmup=True) for recipe in RECIPES.values())
JOB_LIMIT_MS = 240_000  # generous: on a busy 2-core box a tiny job still waits for torch and the protocol
MOVE_Y_MM = -5.0  # right superficial masseter insertion 5 mm anterior (−y), the mild what-if of benchmarks/RESULTS.md


def _number(text: str) -> float:
    """The figure shown in a cell ("1.23 ± 0.04 (n=2)", "+0.153", "−12.5 %") → its first number."""
    match = re.search(r"[+\-−]?\d+(?:\.\d+)?(?:e[+\-−]?\d+)?", text.replace("≈", ""))
    assert match, f"no number in {text!r}"
    return float(match.group(0).replace("−", "-"))


def _shown_equals(shown: str, value: float) -> None:
    """The UI shows 3 significant figures: equal to the API's value within half a unit of the last shown digit."""
    figure = _number(shown)
    digits = re.search(r"\d+(?:\.(\d+))?", shown.replace("≈", "")).group(1) or ""
    assert figure == pytest.approx(value, abs=0.5 * 10 ** -len(digits) + 1e-12), (shown, value)


def _script_errors(page, base_url: str) -> list[str]:
    """Uncaught exceptions and console errors of the UI's own pages (the viewer's iframe has its own tests), but
    not Chromium's note on each 4xx reply: the test provokes 422s and 404s on purpose and the page shows them."""
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(f"uncaught: {exc}"))

    def on_console(msg):
        url = (msg.location or {}).get("url", "")
        expected = msg.text.startswith("Failed to load resource: the server responded with a status of 4")
        if msg.type == "error" and url.startswith(base_url) and "/viewer/" not in url and not expected:
            errors.append(f"console: {msg.text} ({url})")

    page.on("console", on_console)
    return errors


def _queue_unedited_baseline(server) -> int:
    """The baseline the comparison needs: an unedited plan, trained tiny through the API (the queue runs in order,
    so it is done before the browser's plan is)."""
    with server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
        plan = api.post("/api/v1/plans", json={"subject_id": subject_id, "name": "unedited", "edits": []}).json()
        reply = api.post(f"/api/v1/plans/{plan['id']}/jobs", json={"seeds": SEEDS, "total_steps": TINY_STEPS})
        assert reply.status_code == 202, reply.text
        return plan["id"]


def test_pages_scripts_and_api_refuse_access_without_a_session(live_server):
    with httpx.Client(base_url=live_server.base_url, follow_redirects=False) as anon:
        assert anon.get("/").status_code == 303 and anon.get("/").headers["location"] == "/login"
        assert anon.get("/static/js/app.js").status_code == 401  # the app's code wants a session too
        assert anon.get("/static/js/pages/plan.js").status_code == 401
        assert anon.get("/login").status_code == 200  # the sign-in page and what it loads are public
        login_js = anon.get("/static/js/login.js")
        assert login_js.status_code == 200
        assert login_js.headers["content-type"].startswith("text/javascript")  # else no module would run
        assert "script-src 'self'" in anon.get("/login").headers["content-security-policy"]
        assert anon.get("/static/style.css").status_code == 200
        assert anon.get("/static/../api/pages.py").status_code == 404  # nothing outside app/frontend
        assert anon.get("/static/%2e%2e/api/pages.py").status_code == 404
        assert anon.get("/api/v1/subjects").status_code == 401
    with httpx.Client(base_url=live_server.base_url, cookies={"posselt_session": "x" * 43}) as forged:
        assert forged.get("/", follow_redirects=False).status_code == 303  # a made-up cookie is no session
        assert forged.get("/api/v1/subjects").status_code == 401


def test_a_page_opened_without_a_session_goes_to_sign_in(anon_page):
    anon_page.goto("/#/plans/1")
    expect(anon_page).to_have_url(re.compile(r"/login#/plans/1$"))
    expect(anon_page.locator("#login-form")).to_be_visible()


def test_a_session_without_the_csrf_header_cannot_change_anything(browser, live_server):
    context = signed_in_context(browser, live_server)
    try:
        subjects = context.request.get("/api/v1/subjects").json()
        reply = context.request.post(
            "/api/v1/plans", data={"subject_id": subjects["items"][0]["id"], "name": "forged", "edits": []}
        )
        assert reply.status == 403 and "x-csrf-token" in reply.json()["detail"]
    finally:
        context.close()


def test_sign_in_shows_wrong_passwords_and_leads_to_the_page_asked_for(anon_page, live_server, artifacts):
    page = anon_page
    page.goto("/#/subjects")
    expect(page).to_have_url(re.compile(r"/login#/subjects$"))
    page.fill("#username", "alice")
    page.fill("#password", "not her password")
    page.keyboard.press("Enter")
    expect(page.locator("#login-error")).to_have_text("wrong username or password")
    artifacts.shot(page, "01-login-wrong-password")
    page.fill("#password", live_server.users["alice"].password)
    page.click("#login-button")
    expect(page.locator("#whoami")).to_contain_text("alice · surgeon · Team A")
    expect(page).to_have_url(re.compile(r"/#/subjects$"))
    expect(page.locator("#subjects-table")).to_contain_text("reference")
    page.click("#logout")
    expect(page).to_have_url(re.compile(r"/login$"))
    page.goto("/")
    expect(page).to_have_url(re.compile(r"/login$"))  # signed out means signed out


def test_api_errors_are_shown_as_messages(browser, live_server, page):
    page.goto("/#/plans/999999")
    expect(page.locator("#view [role=alert]")).to_contain_text("not found")
    viewer = signed_in_context(browser, live_server, "vera").new_page()  # a viewer cannot write
    try:
        viewer.goto("/#/subjects")
        viewer.click("#subjects-table a")
        viewer.click("#new-plan")
        viewer.fill("#plan-name", "not allowed")
        viewer.click("#save-plan")
        expect(viewer.locator("#save-messages [role=alert]")).to_contain_text("viewer")
    finally:
        viewer.context.close()


def test_surgeon_plans_an_edit_retrains_and_compares_with_the_baseline(page, live_server, artifacts):
    baseline_id = _queue_unedited_baseline(live_server)
    script_errors = _script_errors(page, live_server.base_url)

    # subjects → the reference subject, with its envelope figures
    page.goto("/")
    page.fill("#subject-search", "refer")
    expect(page.locator("#subjects-table tbody tr")).to_have_count(1)
    artifacts.shot(page, "02-subjects")
    page.click("#subjects-table a:text('reference')")
    expect(page.locator("#subject-envelope svg.chart")).to_have_count(3)
    shipped_volume = json.loads(_shipped_reference_path().read_text())["hull_volume_mm3"]
    expect(page.locator("#subject-envelope")).to_contain_text(f"hull {shipped_volume:.0f} mm³")
    artifacts.shot(page, "03-subject")

    # a new plan with one edit: first an offset over the 30 mm limit, whose message appears at the edit
    page.click("#new-plan")
    page.fill("#plan-name", "rsm insertion 5 mm anterior")
    page.select_option("#new-edit-type", "move_attachment")
    page.focus("#add-edit")
    page.keyboard.press("Enter")  # buttons are buttons: the keyboard works too
    row = page.locator(".edit-row").first
    expect(row.get_by_label("Muscle")).to_be_focused()
    row.get_by_label("Muscle").select_option("rsm")
    row.get_by_label("End").select_option("insertion")
    row.get_by_label("y (+ = posterior)").fill("-45")
    page.click("#save-plan")
    expect(row.locator(".field-error")).to_contain_text("exceeds the 30 mm limit")
    expect(row.get_by_label("y (+ = posterior)")).to_have_attribute("aria-invalid", "true")
    artifacts.shot(page, "04-plan-invalid-edit")
    row.get_by_label("y (+ = posterior)").fill(str(MOVE_Y_MM))
    page.click("#save-plan")
    expect(page).to_have_url(re.compile(r"#/plans/\d+$"))
    plan_id = int(page.url.rsplit("/", 1)[1])
    with live_server.api() as api:
        saved = api.get(f"/api/v1/plans/{plan_id}").json()
    assert saved["edits"] == [
        {"type": "move_attachment", "muscle": "rsm", "end": "insertion", "offset_mm": [0.0, MOVE_Y_MM, 0.0]}
    ]

    # the edited envelope is not computed yet: the plan page says so and offers the (minutes-long) job
    expect(page.locator("#plan-envelope")).to_contain_text("not computed yet")
    expect(page.locator("#plan-envelope .compute-envelope")).to_be_visible()

    # a tiny retrain per seed; each bar follows its job over SSE until it is full; a muscle plan warm-starts
    expect(page.locator("#train-start option").first).to_have_text("as the plan suggests: the subject's baseline brain")
    expect(page.locator("#train-budget")).to_have_value(str(DEFAULT_RETRAIN_STEPS))  # the suggested budget
    page.fill("#train-seeds", ", ".join(map(str, SEEDS)))
    page.select_option("#train-budget-kind", "total_steps")
    page.fill("#train-budget", str(TINY_STEPS))
    page.click("#queue-training")
    jobs = page.locator("#plan-jobs .job")
    expect(jobs).to_have_count(len(SEEDS))
    artifacts.shot(page, "05-plan-training")
    for k in range(len(SEEDS)):
        job = jobs.nth(k)
        expect(job).to_have_attribute("data-state", "succeeded", timeout=JOB_LIMIT_MS)
        assert job.locator("progress").evaluate("el => el.value") == 100
        expect(job.locator(".cancel-job")).to_be_hidden()
    expect(page.locator("#plan-results table.metrics")).to_be_visible()
    artifacts.shot(page, "06-plan-trained")

    # the comparison: every figure on screen is the API's
    page.click("#compare-plan")
    table = page.locator("#comparison-table")
    expect(table).to_be_visible()
    with live_server.api() as api:
        assert {j["state"] for j in api.get(f"/api/v1/jobs?plan_id={baseline_id}").json()["items"]} == {"succeeded"}
        comparison = api.get("/api/v1/comparisons", params={"plans": str(plan_id)}).json()
    assert comparison["baseline"]["plan_id"] == baseline_id
    verdicts = []
    for metric in comparison["metrics"]:
        tr = table.locator(f"tr[data-metric='{metric['metric']}']")
        base, row = metric["baseline"], metric["plans"][0]
        assert base["n"] == row["n"] == len(SEEDS)
        mean_sd = tr.locator("[data-role=baseline] .value").inner_text().split("±")
        _shown_equals(mean_sd[0], base["mean"])
        _shown_equals(mean_sd[1], base["sd"])
        mean_sd = tr.locator("[data-role=mean] .value").inner_text().split("±")
        _shown_equals(mean_sd[0], row["mean"])
        _shown_equals(mean_sd[1], row["sd"])
        _shown_equals(tr.locator("[data-role=delta]").inner_text(), row["delta"])
        if row["percent_change"] is not None:
            _shown_equals(tr.locator("[data-role=percent]").inner_text(), row["percent_change"])
        assert float(tr.locator("[data-role=mean]").get_attribute("data-value")) == row["mean"]
        # the API's verdict over seeds is shown as it is: a difference that is not significant is marked (≈, greyed)
        spread, delta = tr.locator("[data-role=spread]").inner_text(), tr.locator("[data-role=delta]").inner_text()
        verdict = (row.get("statistics") or {}).get("verdict")
        if verdict == "significant":
            assert spread.startswith("significant") and not delta.startswith("≈")
        elif verdict == "not significant":
            assert spread == "not significant" and delta.startswith("≈")
        else:  # the API could not judge it: said so, never a verdict
            assert spread.startswith("spread unknown") and not delta.startswith("≈")
        verdicts.append(verdict)
    assert len(verdicts) == 11  # the five metrics and their six raw quantities
    expect(page.locator("svg.chart polygon.radar")).to_have_count(2)
    expect(page.locator("#per-target-chart rect.bar")).to_have_count(2 * 21)  # 21 protocol targets, 2 sides
    heatmaps = page.locator("#heatmaps figure.heatmap svg")
    expect(heatmaps).to_have_count(2)
    assert heatmaps.first.locator("rect").count() > 24 * 50  # 24 muscles × the movement sequence's time bins
    page.select_option("#heatmap-seed-1", label="1")  # the plan's second seed
    expect(page.locator("#heatmaps figure.heatmap").nth(1)).to_have_attribute(
        "data-evaluation", str(comparison["plans"][0]["evaluation_ids"][1])
    )
    expect(heatmaps.nth(1)).to_contain_text("seed 1")
    artifacts.shot(page, "07-compare")
    assert page.evaluate("document.documentElement.scrollWidth") <= 1280  # fits 1280×800 without sideways scrolling
    # every chart carries its numbers as a table; better/worse is said in words, not by colour alone
    expect(page.locator("#per-target-chart details.chart-data tr")).to_have_count(1 + 21)
    expect(page.locator("#heatmaps details.chart-data tbody tr")).to_have_count(2 * 24)
    for kind in ("better", "worse"):
        for cell in page.locator(f"#comparison-table td.{kind}:not(.within-spread)").all():
            assert cell.evaluate("el => getComputedStyle(el, '::after').content") == f'" {kind}"'
    axe.assert_clean(page, "the comparison with results (table, radar, per-target bars, heatmaps)")

    with page.expect_download() as download:
        page.click("#download-csv")
    csv_text = open(download.value.path()).read()
    header = csv_text.splitlines()[0].split(",")
    assert header[:2] == ["metric", "unit"] and "plan_id" in header and f",{plan_id}," in csv_text
    with page.expect_download() as download:
        page.click("#download-json")
    assert json.loads(open(download.value.path()).read())["metrics"] == comparison["metrics"]

    # the subject page now shows the baseline's metrics (mean over its seeds, as the API has them)
    page.goto("/#/subjects")
    page.click("#subjects-table a:text('reference')")
    baseline_cell = page.locator("#baseline-metrics tr[data-metric='mean_error_mm'] td")
    expect(baseline_cell).to_have_attribute("data-value", re.compile(r"\d"))
    mean_error = next(m for m in comparison["metrics"] if m["metric"] == "mean_error_mm")["baseline"]["mean"]
    assert float(baseline_cell.get_attribute("data-value")) == pytest.approx(mean_error, rel=1e-12)
    assert baseline_cell.inner_text().endswith(" mm")
    expect(page.locator("#plans-table")).to_contain_text("rsm insertion 5 mm anterior")
    page.check(f"#pick-{plan_id}")
    page.click("#show-hulls")
    expect(page.locator("iframe.viewer-frame")).to_have_attribute(
        "src", f"/viewer/?subject={saved['subject_id']}&plans={plan_id}"
    )

    # the plan has results now: a change is saved as version 2, and the diff says what changed
    page.goto(f"/#/plans/{plan_id}")
    expect(page.locator("#save-plan")).to_have_text("Save as a new version")
    page.locator(".edit-row").first.get_by_label("y (+ = posterior)").fill("-3")
    page.click("#save-plan")
    expect(page.locator("h1 .badge").first).to_have_text("v2")
    expect(page.locator("[role=status]").first).to_contain_text("Saved as version 2")
    page.select_option("#diff-from", str(plan_id))
    page.click("#diff-button")
    expect(page.locator("#diff-result .diff-changed")).to_contain_text("5")
    expect(page.locator("#diff-result .diff-changed")).to_contain_text("3")
    artifacts.shot(page, "08-plan-v2-diff")
    assert script_errors == []  # no script error and no content-security-policy violation on any page


def test_a_running_training_can_be_cancelled_from_its_progress_bar(page, live_server, artifacts):
    with live_server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
        edits = [{"type": "remove_muscle", "muscles": ["rsp"]}]
        plan = api.post("/api/v1/plans", json={"subject_id": subject_id, "name": "to cancel", "edits": edits}).json()
    page.goto(f"/#/plans/{plan['id']}")
    expect(page.locator("#train-seeds")).to_have_value("0, 1, 2")  # three seeds unless asked otherwise
    page.fill("#train-seeds", "0")  # one job to cancel (three would leave two long trainings queued)
    page.select_option("#train-budget-kind", "minutes")
    page.fill("#train-budget", "30")
    page.click("#queue-training")
    job = page.locator("#plan-jobs .job").first
    expect(job).to_have_attribute("data-state", "running", timeout=JOB_LIMIT_MS)
    job.locator(".cancel-job").click()
    expect(job).to_have_attribute("data-state", "cancelled", timeout=JOB_LIMIT_MS)
    artifacts.shot(page, "09-plan-cancelled")
    with live_server.api() as api:
        job_id = api.get(f"/api/v1/jobs?plan_id={plan['id']}").json()["items"][0]["id"]
        assert api.get(f"/api/v1/jobs/{job_id}").json()["state"] == "cancelled"
    page.click("nav a:text('Jobs')")
    expect(page.locator(f"#jobs-table tr[data-job-id='{job_id}']")).to_contain_text("cancelled")


def test_the_editor_writes_removals_from_the_muscle_grid_and_strength_as_a_percentage(page, live_server):
    with live_server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
    page.goto(f"/#/plans/new?subject={subject_id}")
    page.fill("#plan-name", "pterygoids out, temporalis weak")
    page.select_option("#new-edit-type", "remove_muscle")
    page.click("#add-edit")
    page.get_by_label("right superior lateral pterygoid (rsp)").check()
    page.get_by_label("left superior lateral pterygoid (lsp)").check()
    page.select_option("#new-edit-type", "scale_strength")
    page.click("#add-edit")
    weaken = page.locator(".edit-row").nth(1)
    weaken.get_by_label("Muscle").select_option("rmt")
    weaken.get_by_label("Strength").fill("40")
    page.click("#save-plan")
    expect(page).to_have_url(re.compile(r"#/plans/\d+$"))
    with live_server.api() as api:
        saved = api.get(f"/api/v1/plans/{page.url.rsplit('/', 1)[1]}").json()
    assert saved["edits"] == [
        {"type": "remove_muscle", "muscles": ["rsp", "lsp"]},
        {"type": "scale_strength", "muscle": "rmt", "factor": 0.4},
    ]
    expect(page.locator(".edit-row").nth(1).get_by_label("Strength")).to_have_value("40")


def test_saving_over_a_change_made_elsewhere_is_refused_with_a_message(page, live_server):
    with live_server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
        plan = api.post("/api/v1/plans", json={"subject_id": subject_id, "name": "shared plan", "edits": []}).json()
        page.goto(f"/#/plans/{plan['id']}")
        expect(page.locator("#plan-name")).to_have_value("shared plan")
        assert api.patch(f"/api/v1/plans/{plan['id']}", json={"notes": "a colleague's note"}).status_code == 200
    page.fill("#plan-name", "my name for it")
    page.click("#save-plan")
    expect(page.locator("#save-messages [role=alert]")).to_contain_text("changed since you read it")
    with live_server.api() as api:
        assert api.get(f"/api/v1/plans/{plan['id']}").json()["name"] == "shared plan"
    page.get_by_role("button", name=re.compile("Reload the plan")).click()
    expect(page.locator("#plan-notes")).to_have_value("a colleague's note")


def test_the_plan_page_draws_an_unedited_plans_envelope_with_its_readout_at_once(page, live_server, artifacts):
    with live_server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
        plan = api.post("/api/v1/plans", json={"subject_id": subject_id, "name": "as is", "edits": []}).json()
        envelope = api.get(f"/api/v1/plans/{plan['id']}/envelope").json()  # no edits: the shipped envelope
    page.goto(f"/#/plans/{plan['id']}")
    figure = page.locator("#plan-envelope")
    expect(figure.locator("svg.chart")).to_have_count(3)  # frontal, sagittal, horizontal
    expect(figure.locator("polygon.hull")).to_have_count(3)  # no edits: nothing to draw it over
    expect(figure.locator("circle.endpoint")).to_have_count(3 * len(envelope["endpoints_mm"]))
    expect(figure.locator(".legend")).to_contain_text(f"plan as is v1 (hull {envelope['hull_volume_mm3']:.0f} mm³)")
    expect(figure.locator("[data-role=clinical-table] tr[data-figure=molar_left_n] td.num")).to_contain_text(
        f"{envelope['bite_force']['molar_left_n']:.0f} N"
    )
    artifacts.shot(page, "10-plan-envelope-preview")
