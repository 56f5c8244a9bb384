"""fit-hpm on a study as real labs run it: no camera count (the slope is then
the paper's assumed unit, only with --slope-rule unit), performance measured on
some trials only (the rest are left out, never scored), and a performance
column of the study's own, higher or lower is better."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fixtures import fake_upstream, synthetic_trials

import awac.cli
from hpm_fit import HumanPerformanceModel
from hpm_fit.estimate import fit_hpm, fit_hpm_detailed
from hpm_fit.points import Performance, trial_points
from mocas_tools.errors import InputError

GAUSSIAN = ("mu", "sigma", "A", "mu_ci", "sigma_ci", "A_ci", "r2", "cwl_range", "n_points")


@pytest.fixture
def cli(monkeypatch):
    monkeypatch.setattr(awac.cli, "COMMAND_MODULES", ("fit-hpm",))
    return awac.cli.main


@pytest.mark.slow
def test_without_cameras_the_unit_rule_fits_the_same_gaussians_and_records_the_slope_as_assumed():
    trials, objective = synthetic_trials(5, participants=8)
    with_cameras = fit_hpm_detailed(trials, objective, slope_rule="unit", n_bootstrap=30, seed=2)
    without = fit_hpm_detailed(trials.drop(columns="cameras"), objective, slope_rule="unit",
                               n_bootstrap=30, seed=2)
    for source in ("objective", "subjective"):
        fitted, assumed = (fit.to_dict()["sources"][source] for fit in (with_cameras, without))
        # The camera count never enters the Gaussian fit nor its bootstrap draws.
        assert {key: assumed[key] for key in GAUSSIAN} == {key: fitted[key] for key in GAUSSIAN}
        assert assumed["cwl_per_camera"] == 1.0 and assumed["cwl_per_camera_ci"] == [1.0, 1.0]
        assert without.info["fitted_cwl_per_camera"][source] is None
        assert with_cameras.info["fitted_cwl_per_camera"][source] != 1.0
    assert without.to_dict()["cameras_in_data"] is False
    assert "cameras_in_data" not in with_cameras.to_dict()   # a camera study's hpm.json as before
    assert "assumed, not fitted" in without.info["cwl_per_camera_assumed"]
    assert "cwl_per_camera_assumed" not in with_cameras.info
    again = HumanPerformanceModel.from_dict(json.loads(json.dumps(without.to_dict())))
    assert again.cameras_in_data is False and again.to_dict() == without.to_dict()


def test_without_cameras_a_fitted_slope_is_refused_naming_the_unit_rule():
    trials, objective = synthetic_trials(5, participants=4)
    with pytest.raises(InputError, match=r"missing column\(s\) cameras .*--slope-rule unit"):
        fit_hpm(trials.drop(columns="cameras"), objective, n_bootstrap=0)
    model = fit_hpm_detailed(trials.drop(columns="cameras"), objective, slope_rule="unit",
                             n_bootstrap=0).to_dict()
    model["slope_rule"] = "fitted"   # a hand-edited file cannot claim a slope it never had
    with pytest.raises(InputError, match="fitted without cameras"):
        HumanPerformanceModel.from_dict(model)


def with_baseline_trials(trials: pd.DataFrame, objective: pd.DataFrame):
    """Each participant's trials plus as many unscored ones (score NaN), with objective CWL."""
    extra = trials.assign(trial=trials["trial"] + 100, score=np.nan)
    extra_objective = objective.assign(trial=objective["trial"] + 100, objective_cwl=0.1)
    return (pd.concat([trials, extra], ignore_index=True),
            pd.concat([objective, extra_objective], ignore_index=True))


def test_trials_without_a_performance_are_left_out_not_scored():
    trials, objective = synthetic_trials(6, participants=6)
    scored = fit_hpm_detailed(trials, objective, n_bootstrap=0)
    mixed_trials, mixed_objective = with_baseline_trials(trials, objective)
    mixed = fit_hpm_detailed(mixed_trials, mixed_objective, n_bootstrap=0)
    assert mixed.to_dict() == scored.to_dict()
    assert mixed.info["trials_without_performance"] == len(trials)
    assert "trials_without_performance" not in scored.info
    assert len(mixed.points) == len(trials) and mixed.points["performance"].notna().all()


def test_a_participant_with_one_scored_trial_is_at_performance_one_and_counted():
    trials = pd.DataFrame({"participant": ["P1", "P1", "P2", "P2"], "trial": [1, 2, 1, 2],
                           "score": [30.0, np.nan, 0.6, 0.9]})
    objective = pd.DataFrame({"participant": ["P1", "P1", "P2", "P2"], "trial": [1, 2, 1, 2],
                              "objective_cwl": [0.5, 1.0, 1.5, 2.0]})
    points, info = trial_points(trials, objective, sources=("objective",), cameras_needed=False)
    assert points["performance"].tolist() == pytest.approx([1.0, 0.6 / 0.75, 0.9 / 0.75])
    assert info["participants_with_one_performance"] == 1 and info["trials_without_performance"] == 1
    trials["score"] = np.nan
    with pytest.raises(InputError, match="no trial has a score"):
        trial_points(trials, objective, sources=("objective",), cameras_needed=False)


def test_a_lower_is_better_column_is_the_participants_mean_over_the_value():
    trials = pd.DataFrame({"participant": ["P1", "P1", "P2"], "trial": [1, 2, 1],
                           "rt_ms": [400.0, 600.0, 700.0]})
    objective = pd.DataFrame({"participant": ["P1", "P1", "P2"], "trial": [1, 2, 1],
                              "objective_cwl": [0.5, 1.0, 1.5]})
    faster = Performance("rt_ms", lower_is_better=True)
    points, _ = trial_points(trials, objective, sources=("objective",), performance=faster,
                             cameras_needed=False)
    assert points["performance"].tolist() == pytest.approx([500 / 400, 500 / 600, 1.0])
    trials.loc[1, "rt_ms"] = 0.0
    with pytest.raises(InputError, match=r"value\(s\) <= 0 in column rt_ms .*participant P1, trial 2"):
        trial_points(trials, objective, sources=("objective",), performance=faster, cameras_needed=False)
    with pytest.raises(InputError, match=r"missing column\(s\) accuracy .*--performance-column"):
        trial_points(trials, objective, sources=("objective",), performance=Performance("accuracy"),
                     cameras_needed=False)


def test_a_higher_is_better_column_of_another_name_fits_as_score_would():
    trials, objective = synthetic_trials(7, participants=6)
    renamed = trials.rename(columns={"score": "accuracy"})
    by_score = fit_hpm_detailed(trials, objective, n_bootstrap=0)
    by_accuracy = fit_hpm_detailed(renamed, objective, n_bootstrap=0,
                                   performance=Performance("accuracy"))
    assert by_accuracy.to_dict() == by_score.to_dict()
    assert by_accuracy.info["performance"] == {"column": "accuracy", "lower_is_better": False}


def _run(cli, capsys, argv) -> tuple[int, Path | None, str]:
    code = cli(argv)
    captured = capsys.readouterr()
    return code, Path(captured.out.strip().splitlines()[-1]) if code == 0 else None, captured.err


@pytest.mark.slow
def test_cli_on_a_study_without_cameras_with_a_response_time(tmp_path, cli, capsys):
    trials, objective = synthetic_trials(8, participants=6)
    trials = trials.drop(columns=["cameras", "isa"]).assign(rt_ms=1000.0 / trials["score"])
    trials, objective = with_baseline_trials(trials, objective)
    trials.loc[trials["score"].isna(), "rt_ms"] = np.nan
    dataset, apm = fake_upstream(tmp_path, trials, objective)
    base = ["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(tmp_path),
            "--alpha", "1", "--beta", "0", "--bootstrap", "20"]

    code, _, err = _run(cli, capsys, [*base, "--quiet"])
    assert code == awac.cli.EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and "--slope-rule unit" in err
    hpm_dir = tmp_path / "checkpoints" / "hpm"
    assert not hpm_dir.exists() or list(hpm_dir.iterdir()) == []

    code, by_score, err = _run(cli, capsys, [*base, "--slope-rule", "unit"])
    assert code == 0
    assert json.loads((by_score / "hpm.json").read_text())["cameras_in_data"] is False
    info = json.loads((by_score / "manifest.json").read_text())["info"]
    assert info["trials_without_performance"] == 54 and "cwl_per_camera_assumed" in info
    assert "  CWL per camera: 1, assumed (no cameras column), not fitted" in err.splitlines()
    code, explicit, _ = _run(cli, capsys, [*base, "--slope-rule", "unit", "--performance-column", "score"])
    assert explicit == by_score   # the default's fingerprint is unchanged by naming it

    code, by_rt, _ = _run(cli, capsys, [*base, "--slope-rule", "unit",
                                        "--performance-column", "rt_ms", "--lower-is-better"])
    assert code == 0 and by_rt != by_score
    # rt = 1000 / score, so mean(rt) / rt is a performance ordered as the score's.
    rt = json.loads((by_rt / "manifest.json").read_text())["info"]
    assert rt["performance"] == {"column": "rt_ms", "lower_is_better": True}
    assert rt["n_trials"] == info["n_trials"] == 54
