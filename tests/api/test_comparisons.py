"""Comparisons as statistics over independent seeds: Welch's t-test with the difference of means, its 95 %
interval and p; "spread unknown" (never significant) without three distinct seeds a side and a spread; the
clinical direction of each metric, and the note where less effort comes with a worse reach. And the catalog
the pages read their muscles, metrics and limits from."""

from __future__ import annotations

import csv
import io

import pytest
from scipy import stats

from app.planner.recovery import DEFAULT_RETRAIN_STEPS
from app.services.comparisons import CSV_COLUMNS
from app.sim.anatomy import MUSCLE_NAMES
from tests.api.helpers import finish_next_training_job


def results_for(client, caller, engine, plan_id: int, seeds, metrics_per_seed) -> None:
    """One training job per seed, each finished with its metrics (seeds may repeat: a rerun of a seed)."""
    for seed, metrics in zip(seeds, metrics_per_seed, strict=True):
        r = client.post(f"/api/v1/plans/{plan_id}/jobs", json={"seeds": [seed], "total_steps": 100},
                        headers=caller.headers)  # fmt: skip
        assert r.status_code == 202, r.text
        finish_next_training_job(engine, metrics)


def row_of(table: dict, metric: str, k: int = 0) -> dict:
    return next(m for m in table["metrics"] if m["metric"] == metric)["plans"][k]


def test_evaluations_of_one_seed_count_once_and_give_spread_unknown_never_significant(client, users, plan_of, engine):
    alice = users["alice"]
    baseline, plan = plan_of(alice, "unedited", edits=()), plan_of(alice, "edited")
    # three reruns of seed 0 each side: whatever their figures, they are one seed, not three
    results_for(client, alice, engine, baseline["id"], [0, 0, 0], [{"mean_error_mm": v} for v in (1.0, 1.1, 1.2)])
    results_for(client, alice, engine, plan["id"], [0, 0, 0], [{"mean_error_mm": v} for v in (3.0, 3.1, 3.2)])
    table = client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=alice.headers).json()
    assert table["baseline"]["seeds"] == [0] and table["plans"][0]["seeds"] == [0]
    row = row_of(table, "mean_error_mm")
    assert row["n"] == 1 and row["statistics"]["verdict"] == "spread unknown"
    assert row["statistics"]["p_value"] is None and row["statistics"]["ci95_low"] is None
    assert row["exceeds_seed_spread"] is None and row["delta"] == pytest.approx(3.2 - 1.2)


def test_three_seeds_with_identical_figures_have_no_spread_and_give_spread_unknown(client, users, plan_of, engine):
    alice = users["alice"]
    baseline, plan = plan_of(alice, "unedited", edits=()), plan_of(alice, "edited")
    results_for(client, alice, engine, baseline["id"], [0, 1, 2], [{"symmetry": 0.9}] * 3)
    results_for(client, alice, engine, plan["id"], [0, 1, 2], [{"symmetry": 0.9004}] * 3)
    row = row_of(client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=alice.headers).json(), "symmetry")
    assert row["n"] == 3 and row["sd"] == 0 and row["statistics"]["verdict"] == "spread unknown"
    assert row["exceeds_seed_spread"] is None


def test_three_seeds_a_side_with_a_real_shift_give_welchs_interval_and_p_as_scipy_does(client, users, plan_of, engine):
    alice = users["alice"]
    baseline, plan = plan_of(alice, "unedited", edits=()), plan_of(alice, "edited")
    base_values, plan_values = [1.00, 1.10, 1.25], [1.60, 1.85, 1.70]
    results_for(client, alice, engine, baseline["id"], [0, 1, 2], [{"mean_error_mm": v} for v in base_values])
    results_for(client, alice, engine, plan["id"], [0, 1, 2], [{"mean_error_mm": v} for v in plan_values])
    table = client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=alice.headers).json()
    row = row_of(table, "mean_error_mm")
    expected = stats.ttest_ind(plan_values, base_values, equal_var=False)
    interval = expected.confidence_interval(0.95)
    t = row["statistics"]
    assert t["verdict"] == "significant" and t["p_value"] < 0.05 and table["level"] == 0.05
    assert t["p_value"] == pytest.approx(expected.pvalue, rel=1e-9)
    assert (t["ci95_low"], t["ci95_high"]) == pytest.approx((interval.low, interval.high), rel=1e-9)
    assert t["ci95_low"] > 0 and t["difference"] == pytest.approx(sum(plan_values) / 3 - sum(base_values) / 3)
    assert row["exceeds_seed_spread"] is True and row["direction"] == "worse"  # a larger error is clinically worse

    csv_text = client.get(f"/api/v1/comparisons?plans={plan['id']}&format=csv", headers=alice.headers).text
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert {"ci95_low", "ci95_high", "p_value", "verdict", "worse_reaching", "direction"} <= set(rows[0])
    error_row = next(r for r in rows if r["metric"] == "mean_error_mm")
    assert float(error_row["p_value"]) == pytest.approx(expected.pvalue, rel=1e-5)
    assert float(error_row["ci95_low"]) == pytest.approx(interval.low, rel=1e-5)
    assert error_row["verdict"] == "significant" and error_row["direction"] == "worse"


def test_less_tension_with_a_worse_reach_is_flagged_next_to_the_figure(client, users, plan_of, engine):
    alice = users["alice"]
    baseline, plan = plan_of(alice, "unedited", edits=()), plan_of(alice, "edited")
    base = [{"mean_tension_n": t, "mean_error_mm": e} for t, e in ((30.0, 1.0), (31.0, 1.1), (32.0, 1.2))]
    lazy = [{"mean_tension_n": t, "mean_error_mm": e} for t, e in ((20.0, 2.0), (21.0, 2.2), (22.0, 2.1))]
    results_for(client, alice, engine, baseline["id"], [0, 1, 2], base)
    results_for(client, alice, engine, plan["id"], [0, 1, 2], lazy)
    table = client.get(f"/api/v1/comparisons?plans={plan['id']}", headers=alice.headers).json()
    tension = row_of(table, "mean_tension_n")
    assert tension["direction"] == "better" and tension["worse_reaching"] is True
    assert "reaching error is worse" in tension["note"]
    assert row_of(table, "mean_error_mm")["worse_reaching"] is None  # only the effort metrics carry the flag


def test_the_catalog_serves_muscles_metrics_and_limits_from_their_sources(client):
    r = client.get("/api/v1/catalog")  # no sign-in: it holds no patient data
    assert r.status_code == 200 and r.headers["etag"]
    catalog = r.json()
    assert [m["name"] for m in catalog["muscles"]] == list(MUSCLE_NAMES)
    rsm = next(m for m in catalog["muscles"] if m["name"] == "rsm")
    assert (rsm["side"], rsm["group"], rsm["index"]) == ("right", "superficial masseter", 6)
    metrics = {m["key"]: m for m in catalog["metrics"]}
    assert [m["key"] for m in catalog["metrics"] if m["primary"]] == [
        "accuracy_per_mm", "metabolic_efficiency_per_n", "agility_per_s", "rom_percent", "symmetry"]  # fmt: skip
    assert metrics["mean_error_mm"]["higher_is_better"] is False and metrics["mean_error_mm"]["unit"] == "mm"
    assert metrics["mean_tension_n"]["only_with"] == "mean_error_mm"
    limits = catalog["training_limits"]
    assert limits["max_seeds"] == 20 and limits["max_total_steps"] == 50_000_000
    assert limits["suggested_total_steps"] == DEFAULT_RETRAIN_STEPS  # the plan page's default budget
    schema = client.get("/api/v1/openapi.json").json()["components"]["schemas"]["TrainingRequest"]["properties"]
    assert schema["seeds"]["maxItems"] == limits["max_seeds"]  # the request body and the catalog: one limit
    assert client.get("/api/v1/catalog", headers={"If-None-Match": r.headers["etag"]}).status_code == 304


def test_a_comparison_asked_again_reuses_its_statistics_and_a_new_result_changes_them(client, users, plan_of, engine):
    """The statistics are kept by the figures compared (their content): asking again computes none of them, and
    a new seed's result is new content, so the answer follows it at once."""
    from app.services import comparisons

    alice = users["alice"]
    baseline, plan = plan_of(alice, "unedited", edits=()), plan_of(alice, "edited")
    results_for(client, alice, engine, baseline["id"], [0, 1, 2], [{"mean_error_mm": v} for v in (1.0, 1.1, 1.25)])
    results_for(client, alice, engine, plan["id"], [0, 1], [{"mean_error_mm": v} for v in (1.6, 1.85)])
    url = f"/api/v1/comparisons?plans={plan['id']}"
    first = client.get(url, headers=alice.headers).json()
    computed = comparisons._welch_of.cache_info().misses
    again = client.get(url, headers=alice.headers).json()
    assert comparisons._welch_of.cache_info().misses == computed  # nothing recomputed
    assert again["metrics"] == first["metrics"]
    assert row_of(again, "mean_error_mm")["statistics"]["verdict"] == "spread unknown"  # two seeds

    results_for(client, alice, engine, plan["id"], [2], [{"mean_error_mm": 1.7}])
    third = row_of(client.get(url, headers=alice.headers).json(), "mean_error_mm")
    expected = stats.ttest_ind([1.6, 1.85, 1.7], [1.0, 1.1, 1.25], equal_var=False)
    assert third["n"] == 3 and third["statistics"]["p_value"] == pytest.approx(expected.pvalue, rel=1e-9)
