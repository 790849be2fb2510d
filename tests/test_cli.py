"""The `posselt` command through its real entry points (a subprocess where it matters)."""

import json
import subprocess
import sys

import mujoco
import pytest

from app.cli import main
from app.sim.anatomy import MUSCLE_NAMES
from app.sim.envelope import ENDPOINTS
from app.sim.reference import reference_subject


def posselt(*args):
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300)


def test_envelope_json_has_the_documented_shape():
    out = posselt("envelope", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert set(doc["endpoints_mm"]) == set(ENDPOINTS)
    assert all(len(v) == 3 for v in doc["endpoints_mm"].values())
    assert doc["hull_volume_mm3"] > 0
    assert set(doc["excitations"]) == set(ENDPOINTS)
    assert all(len(v) == 24 for v in doc["excitations"].values())
    assert doc["model_hash"] == reference_subject().model_hash()


def test_envelope_of_a_plan_reflects_its_edits(tmp_path, capsys):
    plan = tmp_path / "plan.json"
    from tests.sim.test_envelope import SUPRAHYOIDS_REMOVED

    plan.write_text(json.dumps(SUPRAHYOIDS_REMOVED))
    assert main(["envelope", "--plan", str(plan), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model_hash"] != reference_subject().model_hash()
    assert doc["edits"] == SUPRAHYOIDS_REMOVED["edits"]
    assert doc["displacements_mm"]["MO"][2] > -20  # no suprahyoids: far less opening than the healthy ~33 mm


def test_a_bad_plan_is_refused_with_the_field_named(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"edits": [{"type": "scale_strength", "muscle": "xyz", "factor": 0.5}]}))
    out = posselt("envelope", "--plan", str(plan))
    assert out.returncode == 2
    assert "edits[0].muscle" in out.stderr and "Traceback" not in out.stderr


def test_export_mjcf_writes_a_model_mujoco_loads(tmp_path):
    out = posselt("export-mjcf", "-o", str(tmp_path / "jaw"))
    assert out.returncode == 0, out.stderr
    model = mujoco.MjModel.from_xml_path(out.stdout.strip())
    assert [model.actuator(i).name for i in range(model.nu)] == list(MUSCLE_NAMES)
    assert {model.site(n).name for n in ("incisor", "condyle_left", "condyle_right")}
    assert model.nmesh in (0, 3)


@pytest.mark.parametrize("args", [["envelope", "--subject", "nobody"], ["export-mjcf"]])
def test_usage_errors_exit_nonzero(args):
    assert posselt(*args).returncode == 2


# The smallest budgets the shipped recipe accepts (5,000 steps fill the replay buffer, then a few updates): the
# point is the plumbing (policy file, card, protocol, JSON), not the learning.
def test_train_then_evaluate_round_trip(tmp_path):
    out = tmp_path / "brain.pt"
    trained = posselt("train", "--steps", "5100", "--evaluate-every", "5100", "--out", str(out))
    assert trained.returncode == 0, trained.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["model_hash"] == reference_subject().model_hash()
    assert card["training"]["steps"] >= 5100 and card["updates"] > 0 and card["no_update"] is False
    evaluated = posselt("evaluate", "--policy", str(out), "--json")
    assert evaluated.returncode == 0, evaluated.stderr
    metrics = json.loads(evaluated.stdout)
    for key in (
        "median_error_mm",
        "accuracy_per_mm",
        "metabolic_efficiency_per_n",
        "agility_per_s",
        "rom_percent",
        "symmetry",
        "per_target",
    ):
        assert key in metrics
    assert metrics["median_error_mm"] == pytest.approx(card["metrics"]["median_error_mm"])  # deterministic


def test_evaluate_on_custom_targets_reports_each_one(tmp_path):
    out = tmp_path / "brain.pt"
    trained = posselt("train", "--steps", "5200", "--evaluate-every", "5050", "--select", "mean", "--out", str(out))
    assert trained.returncode == 0, trained.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["selected_by"] == "mean_error_mm"
    after_day0 = card["curve"][1:]
    assert len(after_day0) == 2 and all(p["updates"] > 0 for p in after_day0)
    kept = min(p["mean_error_mm"] for p in after_day0)
    assert card["metrics"]["mean_error_mm"] == pytest.approx(kept, abs=1e-3)  # the best by mean was kept
    icp = reference_subject().incisor_mm
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([[icp[0], icp[1], icp[2] - 5], [icp[0], icp[1], icp[2] - 10]]))
    evaluated = posselt("evaluate", "--policy", str(out), "--targets", str(targets), "--json")
    assert evaluated.returncode == 0, evaluated.stderr
    assert len(json.loads(evaluated.stdout)["per_target"]) == 2


def test_train_refuses_a_missing_warm_start_file(tmp_path):
    out = posselt("train", "--steps", "100", "--init-from", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "x.pt"))
    assert out.returncode == 2 and "nope.pt" in out.stderr


def test_train_offers_every_recipe_the_planner_knows():
    from app.cli import build_parser
    from app.planner.training import DEPRECATED_RECIPES, RECIPES

    train_parser = build_parser()._subparsers._group_actions[0].choices["train"]
    recipe = next(a for a in train_parser._actions if a.dest == "recipe")
    assert set(recipe.choices) == set(RECIPES) | set(DEPRECATED_RECIPES)
    assert all(name not in recipe.help for name in DEPRECATED_RECIPES)  # accepted, not offered


def test_train_refuses_a_budget_too_small_to_update_the_brain_and_says_the_minimum(tmp_path):
    out = posselt("train", "--steps", "600", "--init-from", "baseline", "--out", str(tmp_path / "x.pt"))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "steps: 600 env steps would not update the brain" in out.stderr and "at least 5,020" in out.stderr
    assert not (tmp_path / "x.pt").exists()


def test_train_refuses_a_day0_brain_that_is_not_there_before_training(tmp_path):
    missing = tmp_path / "nowhere.pt"
    out = posselt("train", "--steps", "6000", "--day0-from", str(missing), "--out", str(tmp_path / "x.pt"))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"day0_from: no policy file at {missing}" in out.stderr
    assert not (tmp_path / "x.pt").exists()


def test_train_json_gives_day0_adapted_and_the_recovery_curve(tmp_path):
    """The scripting contract: one JSON object on stdout, day0 and adapted each exactly what `posselt evaluate
    --json` prints for that brain, progress on stderr."""
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"edits": [{"type": "remove_muscle", "muscles": ["rsm"]}]}))
    out = tmp_path / "brain.pt"
    trained = posselt(
        "train", "--plan", str(plan), "--init-from", "baseline", "--minutes", "0.5", "--seed", "0",
        "--out", str(out), "--json",
    )  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    doc = json.loads(trained.stdout)  # the whole of stdout is the one object
    assert {"day0", "adapted", "curve", "updates"} <= doc.keys()
    assert doc["updates"] > 0 and doc["no_update"] is False
    for point in doc["curve"]:
        assert {"env_steps", "updates", "seconds", "median_error_mm", "mean_error_mm"} <= point.keys()
    assert doc["curve"][0]["env_steps"] == 0 and doc["curve"][0]["updates"] == 0  # day 0 starts the curve
    assert doc["curve"][0]["mean_error_mm"] == doc["day0"]["mean_error_mm"]
    assert doc["curve"][-1]["updates"] == doc["updates"]

    def evaluate(*policy):
        done = posselt("evaluate", "--plan", str(plan), *policy, "--json")
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    provenance = {"wall_seconds", "code_version"}  # how long it took; the commit, if one lands in between
    for name, printed in (("day0", evaluate()), ("adapted", evaluate("--policy", str(out)))):
        assert doc[name].keys() == printed.keys(), name
        assert {k: v for k, v in doc[name].items() if k not in provenance} == {
            k: v for k, v in printed.items() if k not in provenance
        }, name
    assert doc["day0"]["edits"] == [{"type": "remove_muscle", "muscles": ["rsm"]}]


def test_the_installed_command_and_python_m_app_cli_are_one_command_with_every_group():
    """`posselt` (pyproject's entry point) is app.cli:main; `python -m app.cli`, what a server starts its workers
    with, runs the same parser: every command group, in the order `--help` lists them."""
    import tomllib
    from pathlib import Path

    from app.cli import build_parser
    from app.cli.server import worker_command

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["posselt"] == "app.cli:main"
    commands = list(build_parser()._subparsers._group_actions[0].choices)
    assert commands == ["envelope", "bite-force", "export-mjcf", "train", "evaluate", "run", "db", "serve",
                        "worker", "user", "token", "job", "subject"]  # fmt: skip
    out = posselt("--help")
    assert out.returncode == 0 and all(name in out.stdout for name in commands), out.stderr
    assert worker_command()[1:] == ["-m", "app.cli", "worker"]
    refused = posselt("worker", "--max-jobs", "many")
    assert refused.returncode == 2 and "--max-jobs" in refused.stderr
