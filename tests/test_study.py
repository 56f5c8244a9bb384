"""awac study: simulated operators, the Task A-H protocols, the statistics and
the power analysis, and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from awac.cli import main
from awac.study.controllers import OracleController, load_team, truth_hpm
from awac.study.operators import ISA_MODES, Operators, StudyParams, draw_operators
from awac.study.power import POWER_TESTS, power_analysis
from awac.study.run import simulate_study, study_entries
from awac.study.tasks import TASK_NAMES, TASKS, bounds_of, consensus_split, run_task, stream
from mocas_tools.errors import InputError
from mocas_tools.synthetic.model import make_participants, truth_summary

TEAMS = 8


def oracle(params: StudyParams, max_moves=None) -> OracleController:
    return OracleController(load_team(None, params.cohort, None, None), bounds_of(params), max_moves)


@pytest.fixture(scope="module")
def study():
    params = StudyParams()
    return simulate_study(params, oracle(params), TEAMS, seed=3)


class Spy:
    """Wraps a controller and records which sessions each call was given."""

    name = "spy"

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def propose(self, objective, subjective, current):
        self.calls.append((objective is not None, subjective is not None))
        return self.inner.propose(objective, subjective, current)


# --- the protocols -------------------------------------------------------------------

def test_table_one_is_the_papers():
    marks = {name: (t.fixed, t.isa_session, t.prediction_session, t.approval_session)
             for name, t in TASKS.items()}
    assert marks == {"A": (True, False, False, False), "B": (True, False, False, True),
                     "C": (False, True, False, True), "D": (False, True, False, False),
                     "E": (False, False, True, True), "F": (False, False, True, False),
                     "G": (False, True, True, True), "H": (False, True, True, False)}
    assert TASKS["B"].consensus and not TASKS["A"].consensus


def test_cameras_always_sum_to_six_within_bounds(study):
    for run in study.runs.values():
        assert np.all(run.cameras.sum(axis=-1) == 6)
        assert run.cameras.min() >= 1 and run.cameras.max() <= 5
        assert np.all(run.proposed.sum(axis=-1) == 6)


def test_fixed_tasks_never_change_cameras_and_a_is_the_equal_split(study):
    for task in ("A", "B"):
        cameras = study.runs[task].cameras
        assert np.all(cameras == cameras[:, :1, :])
    assert np.all(study.runs["A"].cameras == 3)


def test_awac_tasks_do_reallocate(study):
    changed = {task: bool(np.any(run.cameras != run.cameras[:, :1, :])) for task, run in study.runs.items()}
    assert all(changed[task] for task in "CDEFGH")


def test_without_as_every_proposal_is_applied(study):
    for task in "DFH":
        run = study.runs[task]
        assert run.approved.all()
        assert np.array_equal(run.cameras[:, 1:], run.proposed)


def test_as_tasks_apply_a_change_only_when_approved():
    params = StudyParams(approval=1e-9, approval_sensitivity=0.0)  # nobody ever accepts
    result = simulate_study(params, oracle(params), TEAMS, seed=5)
    for task in "CEG":
        run = result.runs[task]
        proposed_change = np.any(run.proposed != run.cameras[:, :-1], axis=-1)
        assert proposed_change.any(), "the AWAC proposed nothing, so the test proves nothing"
        assert not run.approved[proposed_change].any()
        assert np.all(run.cameras == run.cameras[:, :1, :])
    for task in "DFH":  # the same refusals do not reach tasks without AS
        assert np.any(result.runs[task].cameras != result.runs[task].cameras[:, :1, :])


def test_as_applied_changes_equal_the_proposal_and_rejections_keep_the_cameras(study):
    for task in "CEG":
        run = study.runs[task]
        before, after = run.cameras[:, :-1], run.cameras[:, 1:]
        assert np.array_equal(after[run.approved], run.proposed[run.approved])
        assert np.array_equal(after[~run.approved], before[~run.approved])


def test_each_task_passes_only_its_sessions_to_the_controller():
    params = StudyParams()
    operators = draw_operators(params, TEAMS, stream(1, 1))
    for name, protocol in TASKS.items():
        spy = Spy(oracle(params))
        run = run_task(protocol, operators, spy, np.zeros(TEAMS), seed=1, task_key=0)
        expected = [] if protocol.fixed else [(protocol.prediction_session, protocol.isa_session)] * 2
        assert spy.calls == expected, name
        assert np.isnan(run.objective).all() != protocol.prediction_session
        assert np.isnan(run.isa).all() != protocol.isa_session


def test_is_only_tasks_are_untouched_by_the_apms_confusion_matrix():
    good = StudyParams()
    bad = StudyParams(confusion=((0, 0, 1), (1, 0, 0), (0, 1, 0)))  # always wrong
    first = simulate_study(good, oracle(good), TEAMS, seed=7)
    second = simulate_study(bad, oracle(bad), TEAMS, seed=7)
    for task in "ABCD":  # no PS
        assert np.array_equal(first.runs[task].cameras, second.runs[task].cameras)
        assert np.array_equal(first.runs[task].scores, second.runs[task].scores)
    assert any(not np.array_equal(first.runs[task].cameras, second.runs[task].cameras) for task in "EFGH")


def test_consensus_gives_more_cameras_to_the_more_capable_operator():
    params = StudyParams(consensus_sd=0.0)
    # Operator 2's optimum is 1.25 latent units (2.5 cameras) above operator 1's.
    operators = Operators(offset=np.zeros((1, 2)), optimum=np.array([[2.75, 4.0]]), width=np.ones((1, 2)),
                          isa_bias=np.zeros((1, 2)), isa_mode=np.zeros((1, 2), dtype=int), params=params)
    split = consensus_split(operators, bounds_of(params), np.random.default_rng(0))
    capacity = operators.capacity_cameras()[0]  # 1.0 and 3.5 cameras: 1.75 and 4.25 once 6 are shared
    assert capacity.tolist() == pytest.approx([1.0, 3.5])
    assert split.tolist() == [[2, 4]]


# --- the operators -------------------------------------------------------------------

def test_isa_answers_follow_each_operators_mode():
    params = StudyParams()
    operators = draw_operators(params, 400, np.random.default_rng(0))
    latent = np.full(operators.shape, params.cohort.isa_center + 1.0)
    answers = operators.isa_answer(latent, np.random.default_rng(1))
    honest = operators.isa_mode == ISA_MODES.index("honest")
    assert np.all(answers[operators.isa_mode == ISA_MODES.index("zero")] == 0)
    assert np.all(answers[operators.isa_mode == ISA_MODES.index("inverted")] <= 0)
    assert answers[honest].mean() > 0.5 and set(np.unique(answers)) <= {-2, -1, 0, 1, 2}
    share_false = 1 - honest.mean()
    assert abs(share_false - params.false_isa_share) < 0.05


def test_apm_predictions_follow_the_confusion_matrix_and_sensor_failures():
    perfect = StudyParams(confusion=((1, 0, 0), (0, 1, 0), (0, 0, 1)), sensor_failure=0.0)
    operators = draw_operators(perfect, 200, np.random.default_rng(0))
    latent = np.linspace(1.0, 6.0, 400).reshape(operators.shape)
    objective, failed = operators.apm_prediction(latent, np.random.default_rng(1))
    assert not failed.any()
    assert np.array_equal(objective, operators.true_class(latent).astype(float))
    broken = Operators(**{**operators.__dict__, "params": perfect.replace(sensor_failure=1.0)})
    objective, failed = broken.apm_prediction(latent, np.random.default_rng(1))
    assert failed.all() and abs(objective.mean() - 1.0) < 0.05  # uniform classes: mean level 1


def test_approval_is_likelier_for_a_change_that_brings_the_load_towards_the_optimum():
    params = StudyParams(approval=0.5, approval_sensitivity=3.0)
    operators = draw_operators(params, 2000, np.random.default_rng(0))
    overloaded = operators.optimum + 1.0
    rng = np.random.default_rng(1)
    relief = operators.approves(overloaded, np.full(operators.shape, -1), rng).mean()
    more = operators.approves(overloaded, np.full(operators.shape, +1), rng).mean()
    assert relief > 0.8 and more < 0.3


def test_scores_peak_near_the_operators_optimum():
    params = StudyParams(practice_per_task=0.0)
    operators = draw_operators(params, 500, np.random.default_rng(0))
    done = np.zeros((500, 1))
    at_optimum = operators.hit_probability(operators.optimum, done)
    overloaded = operators.hit_probability(operators.optimum + 2 * operators.width, done)
    assert np.allclose(at_optimum, params.cohort.detect_probability_max) and np.all(overloaded < at_optimum)


def test_the_object_rate_is_calibrated_to_the_papers_task_a_score():
    params = StudyParams(state_sd=0.0, practice_per_task=0.0)
    result = simulate_study(params, oracle(params), 400, seed=2)
    # Heterogeneous people score below the average person the rate is solved for.
    assert 0.85 * params.paper_task_a_score < result.raw["A"].mean() < 1.05 * params.paper_task_a_score


# --- study, statistics, power --------------------------------------------------------------

def test_team_performance_is_normalised_by_the_teams_mean(study):
    assert np.allclose(study.normalised.mean(axis=1), 1.0)
    assert list(study.normalised.columns) == list(TASK_NAMES)
    expected = study.raw.div(study.raw.mean(axis=1), axis=0)
    assert np.allclose(study.normalised.to_numpy(), expected.to_numpy())


def test_each_team_runs_all_tasks_in_its_own_order(study):
    orders = study.order.to_numpy()
    assert all(sorted(row) == sorted(TASK_NAMES) for row in orders)
    assert len({tuple(row) for row in orders}) > 1


@pytest.mark.slow
def test_numbers_use_reproduces_keys_and_values(study):
    from awac.reproduce import stats

    entries = study_entries(study)
    for key in ("table_s2.F", "table_s2.p", "table_s4.F", "posthoc.A_F.t", "posthoc.A_F.p_bonferroni",
                "a_vs_b.p", "ptrend.ADFH.teams_1_8.p", "table_s1.mean.A", "set2.p"):
        assert entries[key].ours is not None, key
    assert entries["table_s2.F"].paper == pytest.approx(2.214)
    anova = stats.rm_anova(study.table("table_s1"))
    assert entries["table_s2.F"].ours == pytest.approx(anova.F)
    assert entries["table_s1.mean.F"].ours == pytest.approx(study.normalised["F"].mean())


@pytest.mark.slow
def test_power_grows_with_teams_for_a_real_effect():
    params = StudyParams()
    result = power_analysis(params, oracle(params), seed=1, team_counts=(8, 64), replicates=40)
    curve = result.curves[result.curves.test == "table_s2"].set_index("teams")["power_0.05"]
    assert curve[64] > curve[8] + 0.3
    assert set(result.curves.test) == set(POWER_TESTS)
    needed = result.teams_needed["table_s2"]
    assert needed is None or curve[needed] >= result.target
    contrasts = result.curves.dropna(subset=["power_0.05_paper_direction"])
    assert len(contrasts) == 2 * 4
    assert (contrasts["power_0.05_paper_direction"] <= contrasts["power_0.05"]).all()
    assert sum(result.task_means.values()) == pytest.approx(len(TASK_NAMES))  # each team's row averages 1


def test_truth_hpm_is_the_synthetic_truth():
    params = StudyParams()
    hpm = truth_hpm(params.cohort)
    truth = truth_summary(params.cohort, make_participants(params.cohort, 0))
    for source in ("objective", "subjective"):
        model = getattr(hpm, source)
        assert model.mu == pytest.approx(truth[source]["mu"])
        assert model.cwl_per_camera == pytest.approx(truth[source]["cwl_per_camera"])
        assert float(model.performance(model.mu)) == pytest.approx(1.0)


def test_one_source_planning_ignores_the_other_source():
    params = StudyParams()
    controller = oracle(params)
    current = np.array([[3, 3], [3, 3]])
    subjective = np.array([[2.0, -1.0], [2.0, -1.0]])
    only_isa = controller.propose(None, subjective, current)
    assert np.array_equal(only_isa[0], only_isa[1])
    assert only_isa[0, 0] < only_isa[0, 1]  # the one reporting overload gets fewer cameras


def test_bad_parameters_are_input_errors():
    with pytest.raises(InputError, match="approval"):
        StudyParams(approval=1.0)
    with pytest.raises(InputError, match="3x3"):
        StudyParams(confusion=((1, 0), (0, 1)))
    with pytest.raises(InputError, match="teams"):
        simulate_study(StudyParams(), oracle(StudyParams()), 3, seed=0)


# --- the CLI ---------------------------------------------------------------------------------

QUICK = ["--teams", "8", "--power-teams", "8,16", "--power-replicates", "10", "--no-sensitivity", "--quiet"]


@pytest.mark.slow
def test_same_seed_same_numbers_and_another_seed_differs(tmp_path, capsys):
    folders = {}
    for name, seed in (("first", 11), ("again", 11), ("other", 12)):
        out = tmp_path / name
        assert main(["study", *QUICK, "--seed", str(seed), "--out", str(out)]) == 0
        folders[name] = out
    numbers = {name: (folder / "numbers.json").read_text() for name, folder in folders.items()}
    assert numbers["first"] == numbers["again"]
    assert numbers["first"] != numbers["other"]
    assert (folders["first"] / "power.json").read_text() == (folders["again"] / "power.json").read_text()
    document = json.loads(numbers["first"])
    assert set(document["table_s2.F"]) >= {"ours", "paper", "match", "note"}
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(folders["other"])
    report = (folders["first"] / "report.md").read_text()
    assert "Closing note" in report and "Power analysis" in report
    assert (folders["first"] / "figures" / "tasks_adfh.png").stat().st_size > 1000


@pytest.mark.slow
def test_confusion_matrix_from_metrics_json_reaches_the_study(tmp_path):
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"confusion_matrix": [[9, 1, 0], [1, 8, 1], [0, 1, 9]]}))
    out = tmp_path / "study"
    assert main(["study", *QUICK, "--no-power", "--confusion", str(metrics), "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["params"]["study"]["confusion"] == [[9.0, 1.0, 0.0], [1.0, 8.0, 1.0], [0.0, 1.0, 9.0]]


@pytest.mark.parametrize("argv, message", [
    (["--teams", "3"], "--teams 3"),
    (["--approval", "1.5"], "approval"),
    (["--power-teams", "4,8"], "--power-teams"),
    (["--confusion", "MISSING"], "no such metrics.json"),
    (["--hpm", "MISSING"], "no such"),
])
def test_bad_input_is_one_line_and_leaves_no_artifact(tmp_path, capsys, argv, message):
    out = tmp_path / "study"
    argv = [str(tmp_path / "missing.json") if part == "MISSING" else part for part in argv]
    assert main(["study", *QUICK, *argv, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert message in error and len(error.splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob("study*"))


@pytest.mark.parametrize("values, name", [
    ({"teams": 3}, "teams"),
    ({"approval": 1.5}, "approval"),
    ({"practice_per_task": 0.2}, "practice_per_task"),
    ({"power_teams": [4, 8]}, "power_teams"),
    ({"planner": "no-such-method"}, "planner"),
    ({"alpha": -1}, "alpha"),
])
def test_the_python_stage_names_a_bad_setting_by_field_and_writes_nothing(tmp_path, values, name):
    from awac import stages
    from mocas_tools.settings import SettingError

    with pytest.raises(SettingError) as error:
        stages.study(**values, root=tmp_path)
    assert error.value.name == name
    assert not (tmp_path / "reports").exists()


def test_the_python_stage_writes_the_artifact_the_command_writes(tmp_path, capsys):
    from awac import stages

    argv = ["study", "--teams", "8", "--no-power", "--no-sensitivity", "--seed", "2", "--quiet",
            "--practice", "0.02", "--root", str(tmp_path)]
    assert main(argv) == 0
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    folder = stages.study(teams=8, power=False, sensitivity=False, seed=2, practice_per_task=0.02,
                          root=tmp_path)
    assert str(folder) == printed and len(list((tmp_path / "reports").glob("study-*"))) == 1
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["params"]["study"]["practice_per_task"] == 0.02


def test_refuses_to_replace_a_folder_that_is_not_a_study(tmp_path, capsys):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["study", *QUICK, "--out", str(out)]) == 2
    assert (out / "notes.txt").read_text() == "keep me"


@pytest.mark.slow
def test_default_study_end_to_end(tmp_path):
    assert main(["study", "--quiet", "--seed", "1", "--root", str(tmp_path)]) == 0
    (folder,) = (tmp_path / "reports").glob("study-*")
    power = json.loads((folder / "power.json").read_text())
    assert set(power["teams_needed_at_05"]) == set(POWER_TESTS)
    import pandas as pd

    table = pd.read_csv(folder / "table_s1.csv", index_col="team")
    numbers = json.loads((folder / "numbers.json").read_text())
    assert len(table) == 16
    assert math.isclose(numbers["table_s1.mean.A"]["ours"], table["A"].mean(), rel_tol=1e-5)
    assert (folder / "sensitivity.csv").is_file()


def write_untrained_policy(folder, team, cameras=6):
    """A policy artifact as train-allocator writes it, with seeded random weights
    (no PPO run): enough to prove the study drives a loaded policy."""
    import torch

    from allocator.policy import POLICY_CONFIG, POLICY_FORMAT, POLICY_FORMAT_VERSION, POLICY_WEIGHTS, build_network
    from allocator.train import TrainConfig, policy_config
    from mocas_tools import artifacts

    config = TrainConfig(cameras=cameras, codec="index", actor="mlp")
    document = {"format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION,
                **policy_config(team, config)}
    torch.manual_seed(0)
    network = build_network(document["observation_size"], document["hidden_sizes"],
                            document["output_size"], document["activation"])

    def fill(writer):
        torch.save(network.state_dict(), writer.folder / POLICY_WEIGHTS)
        (writer.folder / POLICY_CONFIG).write_text(json.dumps(document))

    artifact = artifacts.Artifact(folder, "train-allocator", 1, {"cameras": cameras, "untrained": True})
    return artifacts.build(artifact, fill)


@pytest.mark.slow
def test_a_trained_policy_decides_when_given(tmp_path):
    from allocator import load_policy
    from awac.study.controllers import PolicyController

    params = StudyParams()
    team = load_team(None, params.cohort, None, None)
    policy = load_policy(write_untrained_policy(tmp_path / "policy", team))
    spy = Spy(PolicyController(policy, team))
    result = simulate_study(params, spy, TEAMS, seed=4)
    assert len(spy.calls) == 6 * 2  # Tasks C-H, two decisions each
    run = result.runs["H"]
    expected = policy.allocate(run.objective[:, 0], run.isa[:, 0], run.cameras[:, 0])
    assert np.array_equal(run.proposed[:, 0], expected)


def test_cli_refuses_a_policy_trained_for_other_bounds(tmp_path, capsys):
    params = StudyParams()
    folder = write_untrained_policy(tmp_path / "policy", load_team(None, params.cohort, None, None), cameras=8)
    assert main(["study", *QUICK, "--allocator", str(folder), "--out", str(tmp_path / "out")]) == 2
    assert "trained for 2 operators, 8 cameras" in capsys.readouterr().err


def test_simulated_mocas_session_fits_an_hpm_the_pipelines_way():
    from awac.study.calibration import simulated_mocas_hpm, simulated_mocas_trials

    params = StudyParams()
    trials, objective = simulated_mocas_trials(params, seed=1)
    assert len(trials) == 22 * 9 and set(trials.cameras) == {1, 3, 5}
    # More cameras, more load: both sources rise with cameras, as the fitted slopes must.
    by_cameras = trials.assign(objective=objective.objective_cwl).groupby("cameras")[["isa", "objective"]].mean()
    assert by_cameras.isa.is_monotonic_increasing and by_cameras.objective.is_monotonic_increasing
    hpm = simulated_mocas_hpm(params, seed=1)
    assert hpm.subjective.cwl_per_camera > 0 and hpm.objective.cwl_per_camera > 0
    assert -2.0 <= hpm.subjective.mu <= 2.0 and 0.0 <= hpm.objective.mu <= 2.0
