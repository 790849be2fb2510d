"""Specification of the five metrics on hand-built recordings whose values are worked out by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.planner import metrics as m
from app.planner.protocol import ProtocolTrajectories, Run, protocol_metrics
from app.sim.anatomy import MUSCLE_NAMES

# Hand-computed values go through a handful of float operations: 1e-12 is exact up to rounding.
TOL = 1e-12


def segments(*points_per_target) -> np.ndarray:
    """Per-step incisor positions from one list of points per target."""
    return np.array([p for seg in points_per_target for p in seg], dtype=float)


# -- accuracy ------------------------------------------------------------------------------------------------
def test_final_error_is_the_distance_at_the_last_step_of_each_target():
    targets = [(0, 0, 0), (10, 0, 0), (0, 0, -5)]
    incisor = segments(
        [(9, 9, 9), (1, 0, 0), (3, 4, 0)],  # ends 5 mm away
        [(0, 0, 0), (10, 0, 1), (10, 2, 0)],  # ends 2 mm away
        [(7, 7, 7), (0, 0, -4), (0, 0, -5)],  # ends on the target
    )
    errors = m.final_errors_mm(incisor, targets, steps_per_target=3)
    np.testing.assert_allclose(errors, [5.0, 2.0, 0.0], atol=TOL)


def test_accuracy_is_the_inverse_of_the_mean_final_error_with_the_median_beside_it():
    ac = m.accuracy([5.0, 2.0, 0.0])
    assert ac.mean_error_mm == pytest.approx(7 / 3, abs=TOL)
    assert ac.median_error_mm == pytest.approx(2.0, abs=TOL)
    assert ac.accuracy_per_mm == pytest.approx(3 / 7, abs=TOL)


def test_accuracy_of_a_perfect_reach_is_capped_not_infinite():
    assert m.accuracy([0.0, 0.0]).accuracy_per_mm == pytest.approx(1 / m.ERROR_FLOOR_MM)


def test_recordings_that_are_not_whole_targets_are_refused():
    with pytest.raises(ValueError, match="per-step"):
        m.final_errors_mm(np.zeros((5, 3)), [(0, 0, 0), (1, 1, 1)], steps_per_target=3)
    with pytest.raises(ValueError, match="2 targets for 1"):
        m.final_errors_mm(np.zeros((3, 3)), [(0, 0, 0), (1, 1, 1)], steps_per_target=3)


# -- metabolic efficiency ------------------------------------------------------------------------------------
def test_metabolic_efficiency_is_the_inverse_of_the_mean_tension_over_steps_and_muscles():
    forces = np.zeros((2, 24))
    forces[0, :] = 1.0  # step 1: every muscle 1 N, mean 1 N
    forces[1, :12] = 6.0  # step 2: closers 6 N, the rest silent or removed (0 N), mean 3 N
    me = m.metabolic_efficiency(forces)
    assert me.mean_tension_n == pytest.approx(2.0, abs=TOL)
    assert me.metabolic_efficiency_per_n == pytest.approx(0.5, abs=TOL)


def test_metabolic_efficiency_of_no_tension_is_capped():
    assert m.metabolic_efficiency(np.zeros((3, 24))).metabolic_efficiency_per_n == pytest.approx(1000.0)


# -- agility -------------------------------------------------------------------------------------------------
def test_reach_time_counts_steps_to_first_sample_within_1_mm_and_charges_unreached_targets_the_segment():
    targets = [(0, 0, 0), (10, 0, 0), (0, 0, -30)]
    incisor = segments(
        [(3, 0, 0), (0.5, 0, 0), (0.2, 0, 0), (0, 0, 0)],  # within 1 mm on sample 1 → 2 steps → 0.02 s
        [(0, 0, 0), (5, 0, 0), (9, 0, 0), (11, 0, 0)],  # exactly 1 mm is not within: never reached
        [(0, 0, -29.5), (0, 0, -20), (0, 0, -30), (0, 0, -30)],  # within on the first sample → 0.01 s
    )
    times, reached = m.reach_times_s(incisor, targets, steps_per_target=4, step_s=0.01)
    np.testing.assert_allclose(times, [0.02, 0.04, 0.01], atol=TOL)
    assert reached.tolist() == [True, False, True]
    ag = m.agility(times, reached)
    assert ag.mean_reach_time_s == pytest.approx(0.07 / 3, abs=TOL)
    assert ag.agility_per_s == pytest.approx(3 / 0.07, rel=1e-12)
    assert ag.reached.tolist() == [True, False, True]


def test_a_target_never_reached_in_the_protocol_counts_one_full_second():
    incisor = np.full((100, 3), 50.0)
    times, reached = m.reach_times_s(incisor, [(0, 0, 0)], steps_per_target=100, step_s=0.01)
    assert times.tolist() == [pytest.approx(1.0, abs=TOL)]
    assert reached.tolist() == [False]


# -- range of motion -----------------------------------------------------------------------------------------
def test_rom_of_a_cube_of_reached_points_is_its_volume_over_the_reference_hull():
    corners = np.array([(x, y, z) for x in (0, 10) for y in (0, 10) for z in (0, 10)], dtype=float)
    inside = np.array([(5, 5, 5), (1, 2, 3)])  # points inside the hull do not add volume
    rom = m.range_of_motion(np.vstack([corners, inside]), reference_volume_mm3=2000.0)
    assert rom.rom_volume_mm3 == pytest.approx(1000.0, rel=1e-9)
    assert rom.rom_percent == pytest.approx(50.0, rel=1e-9)


def test_rom_of_a_tetrahedron_is_a_sixth_of_its_edge_box():
    tetra = np.array([(0, 0, 0), (6, 0, 0), (0, 6, 0), (0, 0, 6)], dtype=float)  # 6³ / 6 = 36 mm³
    rom = m.range_of_motion(tetra, reference_volume_mm3=360.0)
    assert rom.rom_volume_mm3 == pytest.approx(36.0, rel=1e-9)
    assert rom.rom_percent == pytest.approx(10.0, rel=1e-9)


def test_rom_of_a_flat_or_tiny_set_of_points_is_zero():
    flat = np.array([(0, 0, 0), (10, 0, 0), (0, 10, 0), (10, 10, 0), (3, 3, 0)], dtype=float)
    assert m.range_of_motion(flat, 100.0).rom_volume_mm3 == 0.0
    assert m.range_of_motion(np.zeros((3, 3)), 100.0).rom_percent == 0.0


def test_rom_needs_a_real_reference_volume():
    with pytest.raises(ValueError, match="hull volume"):
        m.range_of_motion(np.eye(3), 0.0)


# -- symmetry ------------------------------------------------------------------------------------------------
def test_symmetry_is_the_inverse_of_the_mean_l1_gap_between_left_and_right_excitations():
    e = np.zeros((2, 24))
    e[0, MUSCLE_NAMES.index("rat")] = 0.5  # step 1: one pair apart by 0.5
    e[1, MUSCLE_NAMES.index("rsm")] = 0.1  # step 2: masseters apart by 0.2 …
    e[1, MUSCLE_NAMES.index("lsm")] = 0.3
    e[1, MUSCLE_NAMES.index("rad")] = e[1, MUSCLE_NAMES.index("lad")] = 0.7  # … digastrics equal (no gap)
    sym = m.symmetry(e)
    assert sym.mean_asymmetry == pytest.approx(0.35, abs=TOL)
    assert sym.symmetry == pytest.approx(1 / 0.35, rel=1e-12)


def test_a_perfectly_symmetric_policy_scores_the_cap_of_1000():
    e = np.tile(np.repeat(np.linspace(0, 1, 12), 2), (5, 1))  # each right/left pair equal
    sym = m.symmetry(e)
    assert sym.mean_asymmetry == 0.0
    assert sym.symmetry == 1000.0


def test_capped_inverse_refuses_meaningless_raw_values():
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            m.capped_inverse(bad, 1e-3)


# -- the metric JSON from recordings -------------------------------------------------------------------------
def test_protocol_metrics_assembles_the_hand_computed_figures_into_json():
    names = ("A", "B")
    acc = Run(
        names=names,
        targets_mm=np.array([(0, 0, 0), (10, 0, 0)], dtype=float),
        incisor_mm=segments([(1, 1, 1), (3, 4, 0)], [(10, 0, 0), (10, 0, 1)]),  # errors 5 and 1
        excitations=np.zeros((4, 24)),
        forces_n=np.full((4, 24), 4.0),
        steps_per_target=2,
    )
    ag = Run(
        names=("A", "B"),
        targets_mm=acc.targets_mm,
        incisor_mm=segments([(0.5, 0, 0), (0, 0, 0)], [(0, 0, 0), (5, 0, 0)]),  # 0.01 s; unreached → 0.02 s
        excitations=np.zeros((4, 24)),
        forces_n=np.zeros((4, 24)),
        steps_per_target=2,
    )
    cube = np.array([(x, y, z) for x in (0, 2) for y in (0, 2) for z in (0, 2)], dtype=float)
    traj = ProtocolTrajectories(acc, ag, tuple(f"p{i}" for i in range(8)), cube, cube, 16.0)
    out = protocol_metrics(traj)
    assert out["mean_error_mm"] == pytest.approx(3.0) and out["median_error_mm"] == pytest.approx(3.0)
    assert out["accuracy_per_mm"] == pytest.approx(1 / 3)
    assert out["mean_tension_n"] == pytest.approx(4.0) and out["metabolic_efficiency_per_n"] == pytest.approx(0.25)
    assert out["mean_reach_time_s"] == pytest.approx(0.015) and out["agility_per_s"] == pytest.approx(1 / 0.015)
    assert out["unreached_targets"] == [{"index": 1, "name": "B"}]
    assert out["rom_volume_mm3"] == pytest.approx(8.0) and out["rom_percent"] == pytest.approx(50.0)
    assert out["symmetry"] == 1000.0 and out["mean_asymmetry"] == 0.0
    assert out["per_target"][0] == {
        "name": "A",
        "target_mm": [0.0, 0.0, 0.0],
        "final_mm": [3.0, 4.0, 0.0],
        "error_mm": pytest.approx(5.0),
    }
    json.dumps(out, allow_nan=False)  # plain JSON: no numpy types, no NaN or infinity
