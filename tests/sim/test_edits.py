"""Specification of surgical edits: what each does to the reference subject, and what a plan may not say."""

from __future__ import annotations

import json
import math
from dataclasses import FrozenInstanceError

import pytest

from app.sim.anatomy import MUSCLE_NAMES, Muscle
from app.sim.edits import (
    BOUNDS_MARGIN_MM,
    EditError,
    MoveAttachment,
    RemoveMuscle,
    ScaleStrength,
    apply_edits,
    attachment_bounds_mm,
    describe_edit,
    load_plan,
    parse_edit,
    parse_plan,
    plan_to_dict,
)
from app.sim.reference import reference_subject

# Coordinates are sums of two decimal numbers; 1e-9 mm is far below anything physical but above float noise.
COORD_TOL_MM = 1e-9

# From app/sim/reference/muscles.csv.
RSM_ORIGIN_MM = (-50.71, -49.04, -13.98)
RSM_INSERTION_MM = (-41.42, -28.19, -58.2)


def move(muscle="rsm", end="insertion", **where) -> dict:
    return {"type": "move_attachment", "muscle": muscle, "end": end, **where}


def remove(*muscles) -> dict:
    return {"type": "remove_muscle", "muscles": list(muscles)}


def scale(muscle="rmt", factor=0.5) -> dict:
    return {"type": "scale_strength", "muscle": muscle, "factor": factor}


def apply_plan(*edits: dict):
    return apply_edits(reference_subject(), parse_plan({"edits": list(edits)}))


def muscles_except(subject, name: str) -> list[Muscle]:
    return [m for m in subject.muscles if m.name != name]


# -- what each edit does -----------------------------------------------------------------------------------


def test_move_insertion_by_offset_adds_the_offset_and_leaves_everything_else():
    before = reference_subject()
    after = apply_plan(move(offset_mm=[0, -5, 0]))
    rsm = after.muscle("rsm")
    assert rsm.insertion_mm == pytest.approx((-41.42, -33.19, -58.2), abs=COORD_TOL_MM)
    assert rsm.origin_mm == RSM_ORIGIN_MM
    assert rsm.insertion_body == "jaw"
    assert muscles_except(after, "rsm") == muscles_except(before, "rsm")
    assert after.capsules == before.capsules and after.incisor_mm == before.incisor_mm


def test_move_origin_to_a_point_puts_it_exactly_there():
    after = apply_plan(move(end="origin", to_mm=[-48.0, -45.5, -12.25]))
    rsm = after.muscle("rsm")
    assert rsm.origin_mm == (-48.0, -45.5, -12.25)
    assert rsm.insertion_mm == RSM_INSERTION_MM


def test_remove_muscle_sets_removed_keeps_its_slot_and_zeroes_its_force():
    before = reference_subject()
    after = apply_plan(remove("rsp", "lsp"))
    assert tuple(m.name for m in after.muscles) == MUSCLE_NAMES
    for name in ("rsp", "lsp"):
        assert after.muscle(name).removed is True
        assert after.muscle(name).force_n == 0.0
        assert after.muscles.index(after.muscle(name)) == MUSCLE_NAMES.index(name)
    assert [m for m in after.muscles if m.name not in ("rsp", "lsp")] == [
        m for m in before.muscles if m.name not in ("rsp", "lsp")
    ]


def test_scale_strength_multiplies_the_strength_factor():
    after = apply_plan(scale("rmt", 0.5))
    rmt = after.muscle("rmt")
    assert rmt.strength_factor == 0.5
    assert rmt.force_n == pytest.approx(95.6 * 0.5, rel=1e-12)
    assert rmt.removed is False


def test_scale_strength_compounds_across_edits():
    assert apply_plan(scale("rmt", 0.5), scale("rmt", 0.5)).muscle("rmt").strength_factor == 0.25


def test_scale_strength_to_zero_silences_but_does_not_remove():
    rmt = apply_plan(scale("rmt", 0)).muscle("rmt")
    assert rmt.strength_factor == 0.0 and rmt.force_n == 0.0
    assert rmt.removed is False


def test_factor_limits_zero_and_two_are_allowed():
    assert apply_plan(scale("rmt", 2)).muscle("rmt").strength_factor == 2.0


def test_offset_of_exactly_thirty_mm_is_allowed():
    after = apply_plan(move(offset_mm=[0, -30, 0]))
    assert after.muscle("rsm").insertion_mm[1] == pytest.approx(-58.19, abs=COORD_TOL_MM)


# -- composition -------------------------------------------------------------------------------------------


def test_edits_apply_in_order_so_order_matters():
    to_then_offset = apply_plan(move(to_mm=[-40, -30, -55]), move(offset_mm=[1, 0, 0]))
    offset_then_to = apply_plan(move(offset_mm=[1, 0, 0]), move(to_mm=[-40, -30, -55]))
    assert to_then_offset.muscle("rsm").insertion_mm == pytest.approx((-39, -30, -55), abs=COORD_TOL_MM)
    assert offset_then_to.muscle("rsm").insertion_mm == (-40, -30, -55)


def test_two_offsets_add_up():
    after = apply_plan(move(offset_mm=[1, 2, 3]), move(offset_mm=[-0.5, 0, 4]))
    expected = (-41.42 + 0.5, -28.19 + 2, -58.2 + 7)
    assert after.muscle("rsm").insertion_mm == pytest.approx(expected, abs=COORD_TOL_MM)


def test_edits_compose_like_applying_them_one_plan_at_a_time():
    edits = parse_plan([move(offset_mm=[0, -5, 0]), remove("rsp"), scale("rmt", 0.5)])
    at_once = apply_edits(reference_subject(), edits)
    stepwise = reference_subject()
    for edit in edits:
        stepwise = apply_edits(stepwise, [edit])
    assert at_once.model_hash() == stepwise.model_hash()


# -- identity: model_hash ----------------------------------------------------------------------------------


def test_an_edit_changes_the_model_hash():
    assert apply_plan(scale("rmt", 0.5)).model_hash() != reference_subject().model_hash()


def test_equal_plans_give_equal_hashes():
    plan = {"edits": [move(offset_mm=[0, -5, 0]), remove("rsp", "lsp"), scale("rmt", 0.5)]}
    from_dict = apply_edits(reference_subject(), parse_plan(plan))
    from_json = apply_edits(reference_subject(), parse_plan(json.dumps(plan)))
    assert from_dict.model_hash() == from_json.model_hash() == apply_plan(*plan["edits"]).model_hash()


def test_empty_plan_is_the_identity():
    assert parse_plan({"edits": []}) == ()
    after = apply_edits(reference_subject(), parse_plan('{"edits": []}'))
    assert after.model_hash() == reference_subject().model_hash()


def test_the_input_subject_is_never_changed():
    subject = reference_subject()
    before = subject.to_json()
    apply_edits(subject, parse_plan([move(offset_mm=[0, -5, 0]), remove("rsp"), scale("rmt", 0.1)]))
    assert subject.to_json() == before
    with pytest.raises(FrozenInstanceError):
        subject.muscles[0].removed = True  # type: ignore[misc]


def test_nothing_is_half_applied_when_the_third_edit_fails():
    subject = reference_subject()
    hash_before = subject.model_hash()
    plan = [move(offset_mm=[0, -5, 0]), remove("rsp"), move(muscle="rmt", to_mm=[500, 0, 0])]
    with pytest.raises(EditError) as err:
        apply_edits(subject, parse_plan(plan))
    assert err.value.field == "edits[2].to_mm"
    assert subject.model_hash() == hash_before
    assert subject.muscle("rsm").insertion_mm == RSM_INSERTION_MM
    assert subject.muscle("rsp").removed is False


# -- plan JSON round trip ----------------------------------------------------------------------------------


PLAN = (
    MoveAttachment("rsm", "insertion", offset_mm=(0.0, -5.0, 0.0)),
    MoveAttachment("lmp", "origin", to_mm=(30.0, -30.0, -18.0)),
    RemoveMuscle(("rsp", "lsp")),
    ScaleStrength("rmt", 0.5),
)


def test_plan_round_trips_through_dict_and_json():
    as_dict = plan_to_dict(PLAN)
    assert as_dict["edits"][0] == {
        "type": "move_attachment",
        "muscle": "rsm",
        "end": "insertion",
        "offset_mm": [0.0, -5.0, 0.0],
    }
    assert parse_plan(as_dict) == PLAN
    assert parse_plan(json.dumps(as_dict)) == PLAN


def test_load_plan_reads_a_file(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan_to_dict(PLAN), indent=2))
    assert load_plan(path) == PLAN


def test_a_bare_list_of_edits_is_a_plan():
    assert parse_plan([scale("rmt", 0.5)]) == (ScaleStrength("rmt", 0.5),)
    assert parse_plan('[{"type": "remove_muscle", "muscles": ["rsp"]}]') == (RemoveMuscle(("rsp",)),)


def test_integer_coordinates_are_normalised_to_floats():
    (edit,) = parse_plan([move(offset_mm=[0, -5, 0])])
    assert edit.offset_mm == (0.0, -5.0, 0.0)
    assert all(type(v) is float for v in edit.offset_mm)


def test_parse_edit_names_its_index():
    with pytest.raises(EditError) as err:
        parse_edit(scale(factor=3), index=7)
    assert err.value.field == "edits[7].factor"


def test_edits_built_in_python_are_checked_when_applied():
    with pytest.raises(EditError) as err:
        apply_edits(reference_subject(), [ScaleStrength("rmt", 0.5), ScaleStrength("rmt", -1)])
    assert err.value.field == "edits[1].factor"


# -- bad input: each case names the field ------------------------------------------------------------------

BAD_EDITS = {
    "unknown edit type": ({"type": "transplant", "muscle": "rsm"}, "edits[0].type", "transplant"),
    "missing type": ({"muscle": "rsm", "factor": 1}, "edits[0].type", "missing"),
    "edit is not an object": ("scale rmt", "edits[0]", "object"),
    "unknown muscle": (scale("rxx"), "edits[0].muscle", "valid: rat, lat"),
    "muscle not a string": (scale(7), "edits[0].muscle", "string"),
    "unknown end": (move(end="belly", offset_mm=[1, 0, 0]), "edits[0].end", "belly"),
    "extra field": ({**scale(), "side": "left"}, "edits[0].side", "unknown field"),
    "missing factor": ({"type": "scale_strength", "muscle": "rmt"}, "edits[0].factor", "missing"),
    "missing muscle": ({"type": "scale_strength", "factor": 1}, "edits[0].muscle", "missing"),
    "neither offset nor target": (move(), "edits[0].offset_mm", "to_mm"),
    "both offset and target": (
        move(offset_mm=[1, 0, 0], to_mm=[-40, -30, -55]),
        "edits[0].to_mm",
        "not both",
    ),
    "string offset": (move(offset_mm="5,0,0"), "edits[0].offset_mm", "[x, y, z]"),
    "two-number offset": (move(offset_mm=[1, 2]), "edits[0].offset_mm", "three numbers"),
    "four-number offset": (move(offset_mm=[1, 2, 3, 4]), "edits[0].offset_mm", "three numbers"),
    "string coordinate": (move(offset_mm=[1, "2", 3]), "edits[0].offset_mm[1]", "number"),
    "bool coordinate": (move(to_mm=[True, -30, -55]), "edits[0].to_mm[0]", "number"),
    "NaN coordinate": (move(offset_mm=[math.nan, 0, 0]), "edits[0].offset_mm[0]", "finite"),
    "infinite target": (move(to_mm=[0, math.inf, 0]), "edits[0].to_mm[1]", "finite"),
    "offset over 30 mm": (move(offset_mm=[0, -41.2, 0]), "edits[0].offset_mm", "41.2 mm exceeds the 30 mm"),
    "factor above 2": (scale(factor=2.5), "edits[0].factor", "outside [0, 2]"),
    "negative factor": (scale(factor=-0.1), "edits[0].factor", "outside [0, 2]"),
    "NaN factor": (scale(factor=math.nan), "edits[0].factor", "finite"),
    "infinite factor": (scale(factor=math.inf), "edits[0].factor", "finite"),
    "string factor": (scale(factor="0.5"), "edits[0].factor", "number"),
    "bool factor": (scale(factor=True), "edits[0].factor", "number"),
    "empty muscles list": (remove(), "edits[0].muscles", "empty"),
    "muscles not a list": ({"type": "remove_muscle", "muscles": "rsp"}, "edits[0].muscles", "list"),
    "unknown muscle in list": (remove("rsp", "lxx"), "edits[0].muscles[1]", "valid: rat"),
    "muscle listed twice": (remove("rsp", "rsp"), "edits[0].muscles[1]", "twice"),
}


@pytest.mark.parametrize("edit, field, fragment", BAD_EDITS.values(), ids=BAD_EDITS.keys())
def test_a_malformed_edit_is_rejected_naming_the_field(edit, field, fragment):
    with pytest.raises(EditError) as err:
        parse_plan({"edits": [edit]})
    assert err.value.field == field
    assert str(err.value).startswith(f"{field}: ")
    assert fragment in str(err.value)


def test_errors_in_later_edits_name_their_index():
    with pytest.raises(EditError) as err:
        parse_plan([scale("rmt", 1), remove("rsp"), move(offset_mm=[0, 0, 41.2])])
    assert err.value.field == "edits[2].offset_mm"
    assert str(err.value) == "edits[2].offset_mm: offset of 41.2 mm exceeds the 30 mm limit"


def test_edit_error_is_a_value_error():
    assert issubclass(EditError, ValueError)


BAD_PLANS = {
    "malformed JSON": ('{"edits": [', "plan", "malformed JSON"),
    "duplicate key": ('{"edits": [{"type": "scale_strength", "muscle": "rmt", "factor": 1, "factor": 2}]}',
                      "plan", "duplicate key 'factor'"),
    "NaN in JSON": ('{"edits": [{"type": "scale_strength", "muscle": "rmt", "factor": NaN}]}',
                    "edits[0].factor", "finite"),
    "missing edits": ({}, "edits", "missing"),
    "edits not a list": ({"edits": {"type": "remove_muscle"}}, "edits", "list"),
    "extra top-level field": ({"edits": [], "edit": []}, "edit", "unknown field"),
    "not a plan at all": (42, "plan", "expected"),
    "JSON of a number": ("42", "plan", "expected"),
}  # fmt: skip


@pytest.mark.parametrize("plan, field, fragment", BAD_PLANS.values(), ids=BAD_PLANS.keys())
def test_a_malformed_plan_is_rejected_naming_the_field(plan, field, fragment):
    with pytest.raises(EditError) as err:
        parse_plan(plan)
    assert err.value.field == field
    assert fragment in str(err.value)


def test_load_plan_of_a_missing_file_names_the_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(EditError) as err:
        load_plan(path)
    assert err.value.field == str(path)
    assert str(err.value) == f"{path}: plan file not found"


def test_load_plan_of_malformed_json_names_the_file(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text('{"edits": [\n  {"type": "remove_muscle",\n')
    with pytest.raises(EditError) as err:
        load_plan(path)
    assert err.value.field == str(path)
    assert str(err.value).startswith(f"{path}: malformed JSON at line 3")


def test_load_plan_errors_inside_the_file_name_the_file_and_the_field(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps({"edits": [scale(factor=9)]}))
    with pytest.raises(EditError) as err:
        load_plan(path)
    assert err.value.field == "edits[0].factor"
    assert str(err.value).startswith(f"{path}: edits[0].factor: ")


# -- bad edits for this subject ----------------------------------------------------------------------------


def test_removing_a_muscle_twice_across_edits_is_rejected():
    with pytest.raises(EditError) as err:
        apply_plan(remove("rsp"), scale("rmt"), remove("lsp", "rsp"))
    assert err.value.field == "edits[2].muscles[1]"
    assert "removed by edits[0]" in str(err.value)


def test_removing_a_muscle_already_removed_in_the_subject_is_rejected():
    subject = apply_plan(remove("rsp"))
    with pytest.raises(EditError) as err:
        apply_edits(subject, parse_plan([remove("rsp")]))
    assert err.value.field == "edits[0].muscles[0]"
    assert "in the subject already" in str(err.value)


@pytest.mark.parametrize("edit", [move(muscle="rsp", offset_mm=[1, 0, 0]), scale("rsp", 0.5)], ids=["move", "scale"])
def test_editing_a_removed_muscle_is_rejected(edit):
    with pytest.raises(EditError) as err:
        apply_plan(remove("rsp"), edit)
    assert err.value.field == "edits[1].muscle"
    assert "'rsp' was removed by edits[0]" in str(err.value)


def test_skull_bounds_are_the_landmark_box_grown_by_twenty_mm():
    low, high = attachment_bounds_mm(reference_subject())
    # extremes of the reference landmarks: x from rpt.origin / lpt.origin, y from tooth / rpt.origin,
    # z from rpm.insertion (hyoid) / lmt.origin
    assert BOUNDS_MARGIN_MM == 20.0
    assert low == pytest.approx((-67.11 - 20, -94.2 - 20, -92.99 - 20), abs=COORD_TOL_MM)
    assert high == pytest.approx((75.73 + 20, 29.19 + 20, 51.87 + 20), abs=COORD_TOL_MM)


def test_a_target_on_the_bounds_is_allowed_and_just_outside_is_rejected():
    low, _ = attachment_bounds_mm(reference_subject())
    on_edge = [low[0], -30.0, -50.0]
    assert apply_plan(move(to_mm=on_edge)).muscle("rsm").insertion_mm == tuple(on_edge)
    with pytest.raises(EditError) as err:
        apply_plan(move(to_mm=[low[0] - 0.1, -30.0, -50.0]))
    assert err.value.field == "edits[0].to_mm"
    assert "outside the skull bounds" in str(err.value) and "x = " in str(err.value)


def test_offsets_cannot_walk_an_attachment_out_of_the_bounds():
    # rpt's origin is the rightmost landmark, so 25 mm further right leaves the 20 mm margin
    with pytest.raises(EditError) as err:
        apply_plan(move("rpt", "origin", offset_mm=[-15, 0, 0]), move("rpt", "origin", offset_mm=[-10, 0, 0]))
    assert err.value.field == "edits[1].offset_mm"


def test_an_edit_that_makes_the_subject_invalid_names_the_edit():
    # insertion onto the origin: a muscle shorter than Subject.validate()'s 2 mm minimum
    with pytest.raises(EditError) as err:
        apply_plan(scale("rmt"), move(to_mm=list(RSM_ORIGIN_MM)))
    assert err.value.field == "edits[1].to_mm"
    assert "muscles.rsm" in str(err.value) and "2–250 mm" in str(err.value)


# -- descriptions ------------------------------------------------------------------------------------------

DESCRIPTIONS = {
    "anterior offset": (
        move(offset_mm=[0, -5, 0]),
        "move right superficial masseter insertion 5.0 mm anterior",
    ),
    "mixed offset": (
        move("lmp", "origin", offset_mm=[3, 0, 4]),
        "move left medial pterygoid origin 3.0 mm left, 4.0 mm superior (5.0 mm in all)",
    ),
    "other directions": (
        move(offset_mm=[-1, 2, -3]),
        "move right superficial masseter insertion 1.0 mm right, 2.0 mm posterior, 3.0 mm inferior (3.7 mm in all)",
    ),
    "target": (
        move(to_mm=[-40, -30.04, -55]),
        "move right superficial masseter insertion to (-40.0, -30.0, -55.0) mm",
    ),
    "remove two": (
        remove("rsp", "lsp"),
        "remove right superior lateral pterygoid and left superior lateral pterygoid",
    ),
    "weaken": (scale("rmt", 0.5), "weaken right middle temporalis to 50% of its strength"),
    "strengthen": (scale("rmt", 1.5), "strengthen right middle temporalis to 150% of its strength"),
    "silence": (
        scale("rmt", 0),
        "silence right middle temporalis (0% strength; the muscle stays in the model)",
    ),
}


@pytest.mark.parametrize("edit, text", DESCRIPTIONS.values(), ids=DESCRIPTIONS.keys())
def test_describe_edit_gives_one_line_a_surgeon_reads(edit, text):
    assert describe_edit(parse_edit(edit)) == text
