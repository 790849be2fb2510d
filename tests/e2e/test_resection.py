"""The editor builds a bone-surgery plan from a defect-class picker, and what it saves is the resect_mandible edit
(implants offered only with a graft); the plan and compare pages flag the readout of a jaw held by the scar model
(its condyle resected, not replaced) as not validated."""

from __future__ import annotations

import json
import re
from pathlib import Path

from playwright.sync_api import expect

from app.planner.clinical import known_bite_force, known_clinical
from app.sim.reference import reference_subject
from app.sim.resection import NOT_VALIDATED_REASON
from app.store.audit import Actor
from app.store.db import forget_engine, get_engine, session_scope
from app.store.results import store_envelope


def _new_resection_row(page, live_server, name: str = ""):
    """The new-plan editor on the reference with one resect_mandible row added: that row."""
    with live_server.api() as api:
        subject_id = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
    page.goto(f"/#/plans/new?subject={subject_id}")
    if name:
        page.fill("#plan-name", name)
    page.select_option("#new-edit-type", "resect_mandible")
    page.click("#add-edit")
    return page.locator(".edit-row").nth(0)


def _saved_edits(page, live_server) -> list[dict]:
    """Save the plan; the edits the API stored."""
    page.click("#save-plan")
    expect(page).to_have_url(re.compile(r"#/plans/\d+$"))
    with live_server.api() as api:
        return api.get(f"/api/v1/plans/{page.url.rsplit('/', 1)[1]}").json()["edits"]


def test_the_editor_builds_a_hemimandibulectomy_from_its_defect_class(page, live_server):
    row = _new_resection_row(page, live_server, "right hemimandibulectomy, no reconstruction")
    row.get_by_label("Defect class").select_option("Brown I")  # premolar4 → angle
    expect(row.get_by_label("From")).to_have_value("premolar4")
    expect(row.get_by_label("To")).to_have_value("angle")
    row.get_by_label("Defect class").select_option("Brown IIc")
    expect(row.get_by_label("From")).to_have_value("canine")
    expect(row.get_by_label("To")).to_have_value("condyle")
    row.get_by_label("Side").select_option("right")
    row.get_by_label("Reconstruction").select_option("none")
    assert _saved_edits(page, live_server) == [
        {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle", "reconstruction": "none"}
    ]
    # reopened, the row shows the saved edit and names its class
    expect(page.locator(".edit-row").nth(0).get_by_label("Defect class")).to_have_value("Brown IIc")
    # a bone plan's retrain starts from scratch unless chosen otherwise (the API's retrain_warm_starts)
    expect(page.locator("#train-start")).to_have_value("")
    expect(page.locator("#train-start option").first).to_have_text(
        "as the plan suggests: from scratch (the plan resects bone)"
    )


def test_changing_from_or_to_by_hand_clears_a_class_that_no_longer_fits(page, live_server):
    row = _new_resection_row(page, live_server)
    expect(row.get_by_label("Defect class")).to_have_value("Brown IIc")  # the blank: canine → condyle
    row.get_by_label("From").select_option("molar6")
    expect(row.get_by_label("Defect class")).to_have_value("")


def test_implants_are_offered_only_with_a_graft_and_saved_as_the_edits_option(page, live_server):
    row = _new_resection_row(page, live_server, "right hemimandibulectomy, fibula with implants")
    implants = row.get_by_label("Implant-borne teeth on the graft")
    row.get_by_label("Reconstruction").select_option("fibula")
    implants.check()
    row.get_by_label("Reconstruction").select_option("none")
    expect(implants).to_be_disabled()
    expect(implants).not_to_be_checked()
    row.get_by_label("Reconstruction").select_option("fibula")
    implants.check()
    cut = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle", "reconstruction": "fibula"}
    assert _saved_edits(page, live_server) == [{**cut, "implants": True}]
    expect(page.locator(".edit-row").nth(0).get_by_label("Implant-borne teeth on the graft")).to_be_checked()


def _store_readout(live_server, plan: dict) -> None:
    """The plan's envelope row as the envelope job stores it (the reference's figures under the plan's hash)."""
    reference = reference_subject().model_hash()
    envelope = json.loads(Path("app/sim/reference/envelope.json").read_text())
    clinical = {**known_clinical(reference), "model_hash": plan["model_hash"]}
    bite = {**known_bite_force(reference), "model_hash": plan["model_hash"]}
    engine = get_engine(live_server.db_url)
    try:
        with session_scope(engine) as s:
            store_envelope(s, Actor.system("test"), {**envelope, "model_hash": plan["model_hash"],
                                                     "clinical": clinical, "bite_force": bite})  # fmt: skip
    finally:
        forget_engine(live_server.db_url)


def test_the_plan_and_compare_pages_flag_a_jaw_held_by_the_scar_as_not_validated(page, live_server):
    edit = {"type": "resect_mandible", "side": "right", "from": "canine", "to": "condyle"}
    with live_server.api() as api:
        subject = api.get("/api/v1/subjects", params={"code": "reference"}).json()["items"][0]["id"]
        plans = {r: api.post("/api/v1/plans", json={"subject_id": subject, "name": f"hemi {r}",
                                                    "edits": [{**edit, "reconstruction": r}]}).json()
                 for r in ("none", "fibula_condyle")}  # fmt: skip
    for plan in plans.values():
        _store_readout(live_server, plan)

    page.goto(f"/#/plans/{plans['none']['id']}")
    expect(page.locator("#plan-envelope [data-role=clinical-table]")).to_be_visible()
    flag = page.locator("#plan-envelope [data-role=not-validated]")
    expect(flag).to_have_count(1)
    expect(flag).to_contain_text(f"plan hemi none v1: {NOT_VALIDATED_REASON}")

    page.goto(f"/#/plans/{plans['fibula_condyle']['id']}")
    expect(page.locator("#plan-envelope [data-role=clinical-table]")).to_be_visible()
    expect(page.locator("[data-role=not-validated]")).to_have_count(0)

    page.goto(f"/#/compare?plans={plans['none']['id']},{plans['fibula_condyle']['id']}")
    expect(page.locator("[data-role=clinical-table]")).to_be_visible()
    flag = page.locator("[data-role=not-validated]")
    expect(flag).to_have_count(1)
    expect(flag).to_contain_text(f"hemi none v1: {NOT_VALIDATED_REASON}")
