"""The human performance model: the model's arithmetic and contract, fitting,
recovery of known parameters, slopes, bootstrap, bad input and the CLI stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm
from fixtures import TRUE_MU, TRUE_SIGMA, TRUE_SUBJECTIVE_PER_CAMERA, fake_upstream, synthetic_trials

import awac.cli
from hpm_fit import HumanPerformanceModel, SourceModel, fit_hpm
from hpm_fit.degenerate import HEIGHT_FACTOR, degenerate_reasons, refuse_degenerate
from hpm_fit.estimate import fit_hpm_detailed
from hpm_fit.fit import fit_gaussian, gaussian, trapezoid_area
from hpm_fit.points import objective_cwl_per_trial, trial_points
from hpm_fit.slopes import cwl_per_camera
from mocas_tools.artifacts import verify
from mocas_tools.errors import InputError

FIXTURE = Path(__file__).parent / "data" / "hpm_fixture.json"
# The tiny pipeline's trials and per-trial objective CWL (awac simulate --preset
# tiny --seed 1, prepare, fit-apm --folds 3 --max-epochs 2): the pilot whose
# objective fit used to be a 8.6e11 peak in a gap of the data (issue 12).
PILOT = Path(__file__).parent / "data" / "hpm_pilot_trials.csv"


def simple_model(**changes) -> HumanPerformanceModel:
    objective = SourceModel(mu=1.0, sigma=0.7, A=1.2, cwl_range=(0.0, 2.0), cwl_per_camera=0.4)
    subjective = SourceModel(mu=0.3, sigma=1.2, A=2.0, cwl_range=(-2.0, 2.0), cwl_per_camera=0.8)
    return HumanPerformanceModel(objective=objective, subjective=subjective, **changes)


# --- the model ------------------------------------------------------------------------


def test_performance_is_the_weighted_sum_of_scaled_normal_densities():
    model = simple_model(alpha=0.3, beta=0.7)
    objective = np.linspace(0, 2, 7)
    subjective = np.linspace(-2, 2, 7)
    expected = (0.3 * 1.2 * norm.pdf(objective, 1.0, 0.7) + 0.7 * 2.0 * norm.pdf(subjective, 0.3, 1.2))
    np.testing.assert_allclose(model.performance(objective, subjective), expected, rtol=1e-12)
    np.testing.assert_allclose(model.source_performance("subjective", subjective),
                               2.0 * norm.pdf(subjective, 0.3, 1.2), rtol=1e-12)


def test_performance_broadcasts_over_operators_and_candidates():
    model = simple_model()
    rng = np.random.default_rng(0)
    objective = rng.uniform(0, 2, size=(1000, 3))     # candidates x operators
    subjective = rng.uniform(-2, 2, size=(1000, 3))
    performance = model.performance(objective, subjective)
    assert performance.shape == (1000, 3)
    row = model.performance(objective[17], subjective[17])
    np.testing.assert_allclose(performance[17], row)
    team = model.team_performance(objective, subjective)
    assert team.shape == (1000,)
    np.testing.assert_allclose(team[17], row.mean())
    # a scalar subjective CWL broadcasts against an array of objective CWL
    assert model.performance(objective, 0.0).shape == (1000, 3)
    # operators on axis 0
    np.testing.assert_allclose(model.team_performance(objective.T, subjective.T, axis=0), team)


def test_next_state_uses_each_sources_slope():
    model = simple_model()
    objective, subjective = model.next_state(np.array([0.5, 1.0]), np.array([0.0, 1.0]), np.array([2, -1]))
    np.testing.assert_allclose(objective, [0.5 + 0.8, 1.0 - 0.4])
    np.testing.assert_allclose(subjective, [0.0 + 1.6, 1.0 - 0.8])


def test_a_one_source_model_weighs_and_moves_only_its_source(tmp_path):
    full = simple_model()
    objective_only = HumanPerformanceModel(objective=full.objective, subjective=None, alpha=1.0, beta=0.0)
    grid = np.linspace(0, 2, 5)
    np.testing.assert_allclose(objective_only.performance(grid, None), full.objective.performance(grid))
    # the absent source's argument is ignored but still shapes the result
    assert objective_only.performance(1.0, np.zeros((4, 3))).shape == (4, 3)
    objective, subjective = objective_only.next_state(np.array([0.5, 1.0]), np.array([0.3, -1.0]),
                                                      np.array([2, -1]))
    np.testing.assert_allclose(objective, [0.5 + 0.8, 1.0 - 0.4])
    np.testing.assert_allclose(subjective, [0.3, -1.0])
    assert set(objective_only.to_dict()["sources"]) == {"objective"}
    path = tmp_path / "hpm.json"
    objective_only.to_json(path)
    assert HumanPerformanceModel.from_json(path).to_dict() == objective_only.to_dict()
    with pytest.raises(InputError, match="no subjective source"):
        objective_only.source_performance("subjective", 0.0)
    with pytest.raises(InputError, match="no subjective source, so its weight beta must be 0"):
        HumanPerformanceModel(objective=full.objective, subjective=None, alpha=0.5, beta=0.5)
    subjective_only = HumanPerformanceModel(objective=None, subjective=full.subjective, alpha=0.0, beta=1.0)
    np.testing.assert_allclose(subjective_only.team_performance(None, np.array([[0.3, 1.0]])),
                               full.subjective.performance(np.array([0.3, 1.0])).mean())


def test_json_round_trip_and_the_shared_fixture(tmp_path):
    model = HumanPerformanceModel.from_json(FIXTURE)
    assert model.objective.cwl_per_camera == 0.4
    assert model.subjective.cwl_range == (-2.0, 2.0)
    assert model.objective.mu_ci == (0.9, 1.1)
    path = tmp_path / "hpm.json"
    model.to_json(path)
    again = HumanPerformanceModel.from_json(path)
    assert again.to_dict() == model.to_dict()
    grid = np.linspace(-2, 2, 11)
    np.testing.assert_array_equal(again.performance(grid / 2 + 1, grid), model.performance(grid / 2 + 1, grid))
    # a fit-hpm artifact folder is accepted in place of its hpm.json
    assert HumanPerformanceModel.from_json(tmp_path).to_dict() == model.to_dict()


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["sources"].pop("objective"), "missing source objective while alpha = 0.5"),
    (lambda d: d["sources"].clear(), "missing source"),
    (lambda d: d["sources"].update(physiological=d["sources"]["objective"]), "unknown source"),
    (lambda d: d["sources"]["objective"].update(degenerate_reasons="spike"), "degenerate_reasons"),
    (lambda d: d["sources"]["subjective"].update(sigma=0.0), "sigma"),
    (lambda d: d["sources"]["objective"].pop("cwl_range"), "cwl_range"),
    (lambda d: d["sources"]["objective"].update(A=-1.0), "A=-1"),
    (lambda d: d["sources"]["objective"].update(mu="high"), "not a number"),
    (lambda d: d.update(slope_rule="steep"), "slope_rule"),
])
def test_from_json_rejects_a_broken_file(tmp_path, edit, message):
    data = json.loads(FIXTURE.read_text())
    edit(data)
    path = tmp_path / "hpm.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=message):
        HumanPerformanceModel.from_json(path)


# --- fitting one source -----------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_fit_recovers_mu_and_sigma_of_a_noisy_gaussian(seed):
    # Stated tolerance: |mu error| < 0.1 and sigma within 10 % with 90 points and
    # noise sd 0.05 (about 7 % of the peak); the worst of 50 seeds is 0.053 / 4.3 %.
    rng = np.random.default_rng(seed)
    cwl = rng.uniform(-2, 2, 90)
    performance = gaussian(cwl, 0.4, 1.0, 2.0) + rng.normal(0, 0.05, cwl.size)
    fit = fit_gaussian(cwl, performance)
    assert abs(fit.mu - 0.4) < 0.1
    assert abs(fit.sigma / 1.0 - 1) < 0.1
    assert abs(fit.A / 2.0 - 1) < 0.1
    assert 0.8 < fit.r2 < 1.0
    assert fit.peak_in_range
    assert fit.cwl_range == (cwl.min(), cwl.max())


def test_trapezoid_area_is_the_trapezoidal_rule_not_the_papers_formula():
    cwl = np.array([0.0, 1.0, 2.0, 3.0])
    performance = np.array([3.0, 2.0, 2.0, 1.0])
    # (1)(3+2)/2 + (1)(2+2)/2 + (1)(2+1)/2 = 6; the paper's printed sum of
    # (x1-x0)(y1-y0)/2 gives -1 for these points.
    assert trapezoid_area(cwl, performance) == pytest.approx(6.0)
    # a straight line is integrated exactly
    line = np.linspace(-2, 2, 9)
    assert trapezoid_area(line, 2 * line + 5) == pytest.approx(20.0)


def test_trapezoid_area_averages_tied_levels_so_order_does_not_matter():
    cwl = np.array([0, 0, 1, 1, 2, 2], dtype=float)
    performance = np.array([1.0, 3.0, 2.0, 4.0, 0.0, 2.0])
    area = trapezoid_area(cwl, performance)
    assert area == pytest.approx((2 + 3) / 2 + (3 + 1) / 2)
    order = np.random.default_rng(0).permutation(cwl.size)
    assert trapezoid_area(cwl[order], performance[order]) == pytest.approx(area)


def test_trapezoid_area_rule_fixes_A_and_fits_the_rest():
    rng = np.random.default_rng(3)
    cwl = rng.uniform(-2, 2, 80)
    performance = gaussian(cwl, 0.2, 0.9, 1.5) + rng.normal(0, 0.03, cwl.size)
    fit = fit_gaussian(cwl, performance, area_rule="trapezoid")
    assert fit.A == pytest.approx(trapezoid_area(cwl, performance))
    # Most of the mass lies inside [-2, 2], so the fixed area is close and the
    # peak is still found.
    assert abs(fit.mu - 0.2) < 0.15


def test_peak_outside_the_data_range_is_flagged():
    cwl = np.linspace(-2, 0, 30)          # only the rising side of a peak at 1.5
    performance = gaussian(cwl, 1.5, 1.0, 2.0) + np.random.default_rng(0).normal(0, 0.005, 30)
    fit = fit_gaussian(cwl, performance)
    assert not fit.peak_in_range
    assert fit.mu > 0


def test_a_spike_on_integer_levels_stops_at_half_the_level_gap_and_is_flagged():
    cwl = np.tile(np.arange(-2.0, 3.0), 4)
    performance = np.where(cwl == 0, 1.0, 0.0) + np.random.default_rng(1).normal(0, 0.01, cwl.size)
    fit = fit_gaussian(cwl, performance)
    assert fit.sigma == pytest.approx(0.5, rel=1e-3)
    assert fit.sigma_at_bound
    assert abs(fit.mu) < 0.1
    smooth = fit_gaussian(cwl, gaussian(cwl, 0.3, 1.2, 2.0))
    assert not smooth.sigma_at_bound


def pilot_trials() -> tuple[pd.DataFrame, pd.DataFrame]:
    frame = pd.read_csv(PILOT)
    return frame.drop(columns="objective_cwl"), frame[["participant", "trial", "objective_cwl"]]


def test_the_pilots_objective_fit_is_bounded_and_flagged_degenerate(capsys):
    trials, objective = pilot_trials()
    detailed = fit_hpm_detailed(trials, objective, n_bootstrap=0)
    fitted = detailed.model.objective
    performance = detailed.points["performance"].abs().max()
    # Unbounded, this fit was sigma 0.043 with a peak of 8.6e11 in the gap between 0.63 and 1.25.
    assert fitted.peak_performance <= HEIGHT_FACTOR * performance * (1 + 1e-9)
    codes = {reason.split(":")[0] for reason in fitted.degenerate_reasons}
    assert {"sigma_below_spacing", "implausible_height"} <= codes
    assert detailed.info["degenerate"]["objective"] == list(fitted.degenerate_reasons)
    document = detailed.model.to_dict()["sources"]["objective"]
    assert document["degenerate"] is True and document["degenerate_reasons"] == list(fitted.degenerate_reasons)
    warning = " ".join(capsys.readouterr().err.split())
    assert "the objective fit is degenerate: " in warning and "implausible_height: the peak" in warning


def test_degenerate_rules_each_catch_their_case():
    levels = np.repeat(np.arange(-2.0, 3.0), 3)
    # a peak in a gap: no point within one sigma of mu
    assert [reason.split(":")[0] for reason in degenerate_reasons(
        np.array([0.0, 0.1, 0.2, 1.8, 1.9, 2.0]), np.ones(6), mu=1.0, sigma=0.6, peak_height=1.5)] == [
        "peak_in_gap"]
    # a spike: sigma at half the levels' spacing, or resting on one level
    assert degenerate_reasons(levels, np.ones(levels.size), mu=0.0, sigma=0.5, peak_height=1.0)[0].startswith(
        "sigma_below_spacing: sigma=0.5 is at most half")
    missing_level = levels[levels != -1]
    assert "CWL levels under the curve" in degenerate_reasons(
        missing_level, np.ones(missing_level.size), mu=-0.2, sigma=0.57, peak_height=1.0)[0]
    # the count does not depend on where between levels the peak sits
    for mu in (0.0, 0.25, 0.5):
        assert degenerate_reasons(levels, np.ones(levels.size), mu=mu, sigma=0.7, peak_height=1.0) == []
    # a height far above every point
    assert degenerate_reasons(levels, np.ones(levels.size), mu=0.0, sigma=1.0, peak_height=2.5)[0].startswith(
        "implausible_height")
    # a peak outside the range is judged by its height only
    assert degenerate_reasons(levels, np.ones(levels.size), mu=5.0, sigma=0.1, peak_height=1.0) == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_sound_fit_is_not_flagged(seed):
    trials, objective = synthetic_trials(seed)
    for source in fit_hpm_detailed(trials, objective, n_bootstrap=0).model.sources.values():
        assert not source.degenerate, source.degenerate_reasons


def test_refuse_degenerate_is_one_line_unless_allowed():
    trials, objective = pilot_trials()
    model = fit_hpm_detailed(trials, objective, n_bootstrap=0).model
    with pytest.raises(InputError, match=r"^--hpm x: the HPM is degenerate \(objective: .*implausible_height"
                                         r".*--allow-degenerate") as raised:
        refuse_degenerate(model, "--hpm x")
    assert "\n" not in str(raised.value)
    assert set(refuse_degenerate(model, "--hpm x", allow=True)) >= {"objective"}
    assert refuse_degenerate(simple_model(), "--hpm x") == {}


@pytest.mark.slow
def test_the_bootstrap_leaves_degenerate_resamples_out_of_the_intervals():
    trials, objective = pilot_trials()
    detailed = fit_hpm_detailed(trials, objective, n_bootstrap=40, seed=0)
    degenerate = detailed.info["bootstrap_degenerate"]
    for source in ("objective", "subjective"):
        sound = len(detailed.bootstrap.draws[source])
        assert sound + degenerate[source] + detailed.info["bootstrap_failed"][source] == 40
        # most of the pilot's resamples are spikes: no intervals rather than the minority's
        assert sound < 20 and detailed.model.sources[source].mu_ci is None


@pytest.mark.parametrize("cwl, performance, message", [
    (np.arange(5.0), np.arange(5.0), "need at least"),
    (np.full(10, 1.0), np.arange(10.0), "constant"),
    (np.array([0, 1] * 5, dtype=float), np.arange(10.0), "distinct CWL"),
    (np.arange(10.0), np.full(10, 0.7), "performances are equal"),
    (np.r_[np.arange(9.0), np.nan], np.arange(10.0), "non-finite CWL"),
    (np.arange(10.0), np.r_[np.arange(9.0), np.inf], "non-finite performance"),
])
def test_fit_rejects_unfittable_points(cwl, performance, message):
    with pytest.raises(InputError, match=message):
        fit_gaussian(cwl, performance, source="subjective CWL")


# --- points and slopes ---------------------------------------------------------------------


def test_performance_is_score_over_the_participants_mean_score():
    trials = pd.DataFrame({"participant": ["P01"] * 3 + ["P02"] * 3, "trial": [1, 2, 3] * 2,
                           "cameras": [1, 3, 5] * 2, "isa": [-1, 0, 1] * 2,
                           "score": [2.0, 4.0, 6.0, 10.0, 10.0, 40.0]})
    objective = pd.DataFrame({"participant": ["P01", "P02"], "trial": [1, 3], "objective_cwl": [0.2, 1.8]})
    points, info = trial_points(trials, objective)
    np.testing.assert_allclose(points["performance"], [0.5, 1.0, 1.5, 0.5, 0.5, 2.0])
    assert points["objective_cwl"].isna().sum() == 4
    assert info["trials_without_objective_cwl"] == 4


def test_a_participant_with_mean_score_at_most_zero_is_dropped():
    trials = pd.DataFrame({"participant": ["P01"] * 2 + ["P02"] * 2, "trial": [1, 2] * 2,
                           "cameras": [1, 5] * 2, "isa": [0, 1] * 2, "score": [1.0, 3.0, -2.0, 1.0]})
    objective = pd.DataFrame({"participant": ["P01"], "trial": [1], "objective_cwl": [0.5]})
    points, info = trial_points(trials, objective)
    assert info["dropped_participants"] == ["P02"]
    assert set(points["participant"]) == {"P01"}
    trials["score"] = [0.0, 0.0, -2.0, 1.0]
    with pytest.raises(InputError, match="mean score <= 0"):
        trial_points(trials, objective)


def test_objective_cwl_is_the_mean_of_a_trials_windows():
    oof = pd.DataFrame({"participant": ["P01"] * 4 + ["P02"], "trial": [1, 1, 2, 2, 1],
                        "window": [0, 1, 0, 1, 0], "expected_cwl": [0.0, 1.0, 2.0, 1.5, 0.3]})
    per_trial = objective_cwl_per_trial(oof)
    assert per_trial["objective_cwl"].tolist() == [0.5, 1.75, 0.3]
    assert per_trial["n_windows"].tolist() == [2, 2, 1]
    oof.loc[2, "expected_cwl"] = np.nan
    with pytest.raises(InputError, match="non-finite value.*expected_cwl"):
        objective_cwl_per_trial(oof)


@pytest.mark.parametrize("column", ["participant", "trial", "cameras", "isa", "score"])
def test_a_missing_trials_column_is_named(column):
    trials, objective = synthetic_trials(0, participants=3)
    with pytest.raises(InputError, match=f"missing column.*{column}"):
        trial_points(trials.drop(columns=column), objective)


@pytest.mark.parametrize("column, message", [
    ("score", "missing column(s) score (fit-hpm needs score for the performance"),
    ("cameras", "missing column(s) cameras (fit-hpm needs cameras for the CWL-per-camera slopes"),
])
def test_objective_only_needs_no_isa_but_names_what_it_needs(column, message):
    trials, objective = synthetic_trials(0, participants=4)
    without_isa = trials.drop(columns="isa")
    hpm = fit_hpm(without_isa, objective, alpha=1.0, beta=0.0, n_bootstrap=0)
    assert set(hpm["sources"]) == {"objective"} and hpm["beta"] == 0.0
    # as fitted with both sources, since the sources are fitted independently
    assert hpm["sources"]["objective"] == fit_hpm(trials, objective, n_bootstrap=0)["sources"]["objective"]
    with pytest.raises(InputError) as raised:
        fit_hpm(without_isa.drop(columns=column), objective, alpha=1.0, beta=0.0)
    assert message in str(raised.value)
    with pytest.raises(InputError, match=r"missing column\(s\) isa .*--beta 0 fits the objective source"):
        fit_hpm(without_isa, objective, n_bootstrap=0)
    # the case: an isa column of NaN, which --beta 0 does not read
    with_nan = trials.assign(isa=np.nan)
    with pytest.raises(InputError, match="non-finite value.*column isa.*--beta 0"):
        fit_hpm(with_nan, objective, n_bootstrap=0)
    assert set(fit_hpm(with_nan, objective, alpha=1.0, beta=0.0, n_bootstrap=0)["sources"]) == {"objective"}


def test_subjective_only_needs_no_objective_cwl():
    trials, objective = synthetic_trials(0, participants=4)
    hpm = fit_hpm(trials, None, alpha=0.0, beta=1.0, n_bootstrap=20)
    assert set(hpm["sources"]) == {"subjective"} and hpm["alpha"] == 0.0
    assert hpm["sources"]["subjective"]["mu_ci"] is not None
    with pytest.raises(InputError, match="needed for the objective source"):
        fit_hpm(trials, None, n_bootstrap=0)


def test_objective_cwl_for_unknown_trials_is_rejected():
    trials, objective = synthetic_trials(0, participants=3)
    objective.loc[0, "participant"] = "P99"
    with pytest.raises(InputError, match="not in"):
        trial_points(trials, objective)


def test_slope_with_participant_intercepts_matches_dummy_regression():
    rng = np.random.default_rng(5)
    participant = np.repeat(np.arange(6), 9)
    cameras = rng.integers(1, 6, participant.size).astype(float)
    # Offsets that correlate with who saw more cameras bias a pooled slope.
    offsets = np.array([3.0, -2.0, 1.0, 0.0, -1.0, 2.0])
    cameras += (offsets[participant] > 0)
    cwl = offsets[participant] + 0.45 * cameras + rng.normal(0, 0.1, participant.size)
    slope = cwl_per_camera(cameras, cwl, participant)
    design = np.column_stack([cameras, np.eye(6)[participant]])
    expected = np.linalg.lstsq(design, cwl, rcond=None)[0][0]
    assert slope == pytest.approx(expected, rel=1e-10)
    assert abs(slope - 0.45) < 0.05
    pooled = np.polyfit(cameras, cwl, 1)[0]
    assert abs(pooled - 0.45) > 0.2   # the intercepts are what makes the estimate right


def test_slope_needs_camera_variation_within_a_participant():
    with pytest.raises(InputError, match="never varies"):
        cwl_per_camera([1, 1, 3, 3], [0.0, 0.1, 1.0, 1.2], ["P01", "P01", "P02", "P02"])


# --- the whole fit ----------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_hpm_recovers_the_known_model_within_its_intervals(seed):
    trials, objective = synthetic_trials(seed)
    hpm = fit_hpm(trials, objective, n_bootstrap=60, seed=seed)
    subjective, objective_source = hpm["sources"]["subjective"], hpm["sources"]["objective"]
    assert subjective["mu_ci"][0] <= TRUE_MU <= subjective["mu_ci"][1]
    assert objective_source["mu_ci"][0] <= (TRUE_MU + 2) / 2 <= objective_source["mu_ci"][1]
    assert abs(subjective["mu"] - TRUE_MU) < 0.15
    assert abs(subjective["sigma"] / TRUE_SIGMA - 1) < 0.15
    assert abs(objective_source["sigma"] / (TRUE_SIGMA / 2) - 1) < 0.15
    # The slope's interval is narrow (the trial noise is small), so its check
    # is a tolerance rather than coverage, which fails 5 % of draws by design.
    assert abs(subjective["cwl_per_camera"] - TRUE_SUBJECTIVE_PER_CAMERA) < 0.05
    assert objective_source["cwl_per_camera"] == pytest.approx(subjective["cwl_per_camera"] / 2)
    for source in (subjective, objective_source):
        assert source["n_points"] == len(trials)
        for key in ("mu", "sigma", "cwl_per_camera"):
            low, high = source[f"{key}_ci"]
            assert low <= source[key] <= high
        assert 0 < source["A_ci"][0] < source["A_ci"][1]
    json.dumps(hpm, allow_nan=False)   # hpm.json must be strict JSON


@pytest.mark.slow
def test_fit_hpm_is_deterministic_for_a_seed():
    trials, objective = synthetic_trials(7, participants=6)
    first = fit_hpm(trials, objective, n_bootstrap=20, seed=3)
    assert fit_hpm(trials, objective, n_bootstrap=20, seed=3) == first
    other = fit_hpm(trials, objective, n_bootstrap=20, seed=4)
    assert other["sources"]["subjective"]["mu"] == first["sources"]["subjective"]["mu"]
    assert other["sources"]["subjective"]["mu_ci"] != first["sources"]["subjective"]["mu_ci"]


def test_unit_slope_rule_keeps_the_papers_one_cwl_per_camera():
    trials, objective = synthetic_trials(1, participants=5)
    detailed = fit_hpm_detailed(trials, objective, slope_rule="unit", n_bootstrap=0)
    for source in detailed.model.sources.values():
        assert source.cwl_per_camera == 1.0
        assert source.mu_ci is None
    assert detailed.info["fitted_cwl_per_camera"]["subjective"] == pytest.approx(
        TRUE_SUBJECTIVE_PER_CAMERA, abs=0.1)


def test_fit_hpm_objective_cwl_as_a_series():
    trials, objective = synthetic_trials(2, participants=4)
    series = objective.set_index(["participant", "trial"])["objective_cwl"]
    assert fit_hpm(trials, series, n_bootstrap=0) == fit_hpm(trials, objective, n_bootstrap=0)


@pytest.mark.parametrize("options, message", [
    ({"alpha": 0.0, "beta": 0.0}, "both 0"),
    ({"alpha": -1.0}, "alpha"),
    ({"slope_rule": "steep"}, "slope_rule"),
    ({"n_bootstrap": 3}, "bootstrap"),
])
def test_fit_hpm_rejects_bad_options(options, message):
    trials, objective = synthetic_trials(0, participants=3)
    with pytest.raises(InputError, match=message):
        fit_hpm(trials, objective, **options)


def test_fit_hpm_rejects_all_equal_performance_and_constant_cwl():
    trials, objective = synthetic_trials(0, participants=4)
    flat = trials.assign(score=5.0)
    with pytest.raises(InputError, match="performances are equal"):
        fit_hpm(flat, objective, n_bootstrap=0)
    with pytest.raises(InputError, match="objective CWL.*constant"):
        fit_hpm(trials, objective.assign(objective_cwl=1.0), n_bootstrap=0)
    with pytest.raises(InputError, match="non-finite value.*isa"):
        fit_hpm(trials.assign(isa=np.where(trials.index == 3, np.nan, trials["isa"])), objective)


# --- the CLI stage ----------------------------------------------------------------------------


@pytest.fixture
def cli(monkeypatch):
    # Only this stage's command, so the test does not depend on other stages'
    # modules being importable.
    monkeypatch.setattr(awac.cli, "COMMAND_MODULES", ("fit-hpm",))
    return awac.cli.main


@pytest.mark.slow
def test_cli_writes_hpm_json_and_figure_and_reuses_them(tmp_path, cli, capsys):
    trials, objective = synthetic_trials(4, participants=6)
    dataset, apm = fake_upstream(tmp_path, trials, objective)
    argv = ["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(tmp_path),
            "--bootstrap", "20", "--quiet"]
    assert cli(argv) == 0
    path = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert path.parent == tmp_path / "checkpoints" / "hpm" and path.name.startswith("hpm-")
    manifest = verify(path, "fit-hpm")
    assert manifest["inputs"] == {"dataset": verify(dataset)["fingerprint"], "apm": verify(apm)["fingerprint"]}
    hpm = json.loads((path / "hpm.json").read_text())
    assert set(hpm) >= {"alpha", "beta", "slope_rule", "sources", "inputs"}
    assert hpm["inputs"] == manifest["inputs"]
    expected_keys = {"mu", "sigma", "A", "mu_ci", "sigma_ci", "A_ci", "r2", "cwl_range",
                     "cwl_per_camera", "cwl_per_camera_ci", "n_points"}
    for source in ("objective", "subjective"):
        assert expected_keys <= set(hpm["sources"][source])
    # the stage's fit is the pure function's fit on the same per-trial points
    direct = fit_hpm(trials, objective, n_bootstrap=20, seed=0)
    assert hpm["sources"]["subjective"] == direct["sources"]["subjective"]
    assert hpm["sources"]["objective"]["mu"] == pytest.approx(direct["sources"]["objective"]["mu"])
    assert (path / "hpm.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model = HumanPerformanceModel.from_json(path / "hpm.json")
    assert model.performance(np.array([1.0]), np.array([0.0])).shape == (1,)
    # unchanged inputs and options: the same folder, reused
    assert cli(argv) == 0
    assert Path(capsys.readouterr().out.strip().splitlines()[-1]) == path


@pytest.mark.slow
def test_cli_summary_shows_each_sources_fit_and_flags_from_the_artifact(tmp_path, cli, capsys):
    trials, objective = synthetic_trials(4, participants=6)
    dataset, apm = fake_upstream(tmp_path, trials, objective)
    argv = ["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(tmp_path),
            "--bootstrap", "20"]
    assert cli(argv) == 0
    first = capsys.readouterr()
    path = Path(first.out.strip().splitlines()[-1])
    hpm = json.loads((path / "hpm.json").read_text())
    summary = [line for line in first.err.splitlines() if line.startswith(("fit-hpm: 54 trials", "  "))]
    assert summary[0].startswith("fit-hpm: 54 trials of 6 participants, alpha 0.5, beta 0.5")
    for line, source in zip(summary[1:3], ("objective", "subjective")):
        fitted = hpm["sources"][source]
        assert line.split()[:2] == [source, "mu"] and f"sigma {fitted['sigma']:.3g} [" in line
        assert f"R² {fitted['r2']:.3f}" in line
    assert summary[3] == "  flags: none"
    # a reused artifact is summarised alike, from its files
    assert cli(argv) == 0
    again = capsys.readouterr().err.splitlines()
    assert [line for line in again if line in summary] == summary


@pytest.mark.parametrize("option, message", [(["--alpha", "nan"], "--alpha nan"),
                                             (["--bootstrap", "-1"], "--bootstrap -1")])
def test_cli_rejects_bad_options_before_reading_anything(tmp_path, cli, capsys, option, message):
    code = cli(["fit-hpm", "--dataset", str(tmp_path / "none"), "--apm", str(tmp_path / "none"),
                "--root", str(tmp_path), "--quiet", *option])
    assert code == awac.cli.EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("problem", ["nan_window", "constant_isa", "wrong_stage", "missing_score",
                                     "too_few", "equal_scores"])
def test_cli_bad_input_is_one_line_and_leaves_no_artifact(tmp_path, cli, capsys, problem):
    trials, objective = synthetic_trials(4, participants=4)
    if problem == "constant_isa":
        trials["isa"] = 1.0
    if problem == "missing_score":
        trials = trials.drop(columns="score")
    if problem == "too_few":
        trials, objective = trials.iloc[:4], objective.iloc[:4]
    if problem == "equal_scores":
        trials["score"] = 12.0
    dataset, apm = fake_upstream(tmp_path, trials, objective, expected_cwl_nan=problem == "nan_window")
    if problem == "wrong_stage":
        apm = dataset
    code = cli(["fit-hpm", "--dataset", str(dataset), "--apm", str(apm), "--root", str(tmp_path),
                "--bootstrap", "0", "--quiet"])
    assert code == awac.cli.EXIT_BAD_INPUT
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and error.startswith("awac fit-hpm: error:")
    assert {"nan_window": "non-finite", "constant_isa": "constant", "wrong_stage": "expected 'fit-apm'",
            "missing_score": "score", "too_few": "need at least",
            "equal_scores": "performances are equal"}[problem] in error
    hpm_dir = tmp_path / "checkpoints" / "hpm"
    assert not hpm_dir.exists() or list(hpm_dir.iterdir()) == []


# --- the synthetic cohort ---------------------------------------------------------------------


@pytest.mark.slow
def test_subjective_peak_on_the_tiny_cohort_is_near_its_optimum_and_flagged(tmp_path):
    from fixtures import make_tiny_cohort
    from mocas_tools.synthetic.model import objective_level
    from mocas_tools.synthetic.params import preset_params

    folder = make_tiny_cohort(tmp_path / "tiny", seed=1)
    truth = json.loads((folder / "truth.json").read_text())
    trials = pd.read_csv(folder / "trials.csv")
    # The subjective source needs no APM; the objective CWL fit_hpm also wants
    # is an ideal APM's level of each trial's true mean latent CWL.
    params = preset_params(truth["preset"])
    objective = pd.DataFrame([{"participant": trial["participant"], "trial": trial["trial"],
                               "objective_cwl": objective_level(params, trial["trial_mean_latent"])}
                              for trial in truth["trials"]])
    hpm = fit_hpm(trials, objective, n_bootstrap=200, seed=0)
    subjective = hpm["sources"]["subjective"]
    true_mu = truth["subjective"]["mu"]           # the latent optimum on the ISA scale
    assert abs(subjective["mu"] - true_mu) < 0.5  # of the ISA's 4 units
    # Nine trials of three participants (two have mean score <= 0) on the ISA
    # levels -2, 0, 1, 2: the curve rests on level 0 alone, so the fit is flagged,
    # and most resamples are spikes too, so no intervals are given.
    assert subjective["degenerate"] and subjective["degenerate_reasons"][0].startswith("sigma_below_spacing")
    assert subjective["mu_ci"] is None


def test_unit_slope_rule_in_a_file_overrides_its_slopes_for_every_user(tmp_path):
    """A hand-written hpm.json may say slope_rule "unit" yet carry fitted slopes:
    the model applies the rule once, so the HPM and the allocator agree."""
    from allocator.team import load_team_model

    document = json.loads(FIXTURE.read_text())
    document["slope_rule"] = "unit"
    assert document["sources"]["objective"]["cwl_per_camera"] != 1.0
    path = tmp_path / "hpm.json"
    path.write_text(json.dumps(document))
    model = HumanPerformanceModel.from_json(path)
    assert model.next_state(0.5, -1.0, 2) == (2.5, 1.0)
    team = load_team_model(path)
    assert team.objective_per_camera == team.subjective_per_camera == 1.0
    objective, subjective = team.next_cwl(np.array([0.5]), np.array([-1.0]), np.array([3]), np.array([5]))
    assert (objective[0], subjective[0]) == (2.5, 1.0)


# --- one-source and degenerate HPMs, from fit-hpm to train-allocator and study -------------


@pytest.fixture
def pipeline(monkeypatch):
    monkeypatch.setattr(awac.cli, "COMMAND_MODULES", ("fit-hpm", "train-allocator", "study"))
    return awac.cli.main


# The smallest runs that still go through each stage's whole path.
TRAIN = ["--timesteps", "256", "--n-envs", "1", "--eval-states", "40", "--quiet"]
STUDY = ["--teams", "8", "--no-power", "--no-sensitivity", "--quiet"]


def _fit_hpm_cli(main, capsys, root: Path, dataset, apm, *options) -> tuple[int, Path | None, str]:
    argv = ["fit-hpm", "--dataset", str(dataset), "--root", str(root), "--bootstrap", "20", *options]
    if apm is not None:
        argv += ["--apm", str(apm)]
    code = main(argv)
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    return code, (Path(lines[-1]) if code == 0 else None), captured.err


@pytest.mark.slow
def test_objective_only_hpm_without_isa_fits_trains_and_runs_the_study(tmp_path, pipeline, capsys):
    trials, objective = synthetic_trials(4, participants=6)
    dataset, apm = fake_upstream(tmp_path, trials.drop(columns="isa"), objective)
    code, hpm_path, err = _fit_hpm_cli(pipeline, capsys, tmp_path, dataset, apm, "--alpha", "1", "--beta", "0")
    assert code == 0, err
    document = json.loads((hpm_path / "hpm.json").read_text())
    assert set(document["sources"]) == {"objective"} and (document["alpha"], document["beta"]) == (1.0, 0.0)
    summary = " ".join(err.split())
    assert "objective mu " in summary and "R² " in summary and "flags: none" in summary
    assert "subjective mu" not in summary

    assert pipeline(["train-allocator", "--hpm", str(hpm_path), "--root", str(tmp_path), *TRAIN]) == 0
    allocator = Path(capsys.readouterr().out.strip().splitlines()[-1])
    assert (allocator / "policy.json").is_file()
    # The policy sees the absent source as a constant; it allocates from the objective CWL.
    from allocator import load_policy

    policy = load_policy(allocator)
    allocation = policy.allocate(np.array([0.2, 1.8]), np.zeros(2), np.array([3, 3]))
    assert allocation.sum() == 6
    # --beta 0: no subjective CWL is needed at inference, for one team or a batch.
    assert policy.ignores("subjective") and not policy.ignores("objective")
    np.testing.assert_array_equal(policy.allocate([0.2, 1.8], None, [3, 3]), allocation)
    batch = policy.allocate([[0.2, 1.8], [1.8, 0.2]], None, [[3, 3], [3, 3]])
    np.testing.assert_array_equal(batch, policy.allocate([[0.2, 1.8], [1.8, 0.2]], np.zeros((2, 2)),
                                                         [[3, 3], [3, 3]]))
    with pytest.raises(InputError, match=r"objective: None, but this policy's HPM has that source"):
        policy.allocate(None, [0.0, 0.0], [3, 3])

    out = tmp_path / "study"
    assert pipeline(["study", "--hpm", str(hpm_path), "--out", str(out), *STUDY]) == 0
    assert "fitted from the objective source only" in (out / "report.md").read_text()


@pytest.mark.slow
def test_subjective_only_hpm_needs_no_apm(tmp_path, pipeline, capsys):
    trials, objective = synthetic_trials(4, participants=6)
    dataset, _ = fake_upstream(tmp_path, trials, objective)
    code, _, err = _fit_hpm_cli(pipeline, capsys, tmp_path, dataset, None)
    assert code == 2 and "--apm: needed for the objective source" in err and len(err.strip().splitlines()) == 1
    assert "from the subjective source alone (ISA rating)" in err
    code, _, err = _fit_hpm_cli(pipeline, capsys, tmp_path, dataset, None, "--subjective", "nasa-tlx")
    assert code == 2 and "from the subjective source alone (raw NASA-TLX" in err
    code, hpm_path, err = _fit_hpm_cli(pipeline, capsys, tmp_path, dataset, None, "--alpha", "0")
    assert code == 0, err
    manifest = verify(hpm_path, "fit-hpm")
    assert set(manifest["inputs"]) == {"dataset"}
    assert set(json.loads((hpm_path / "hpm.json").read_text())["sources"]) == {"subjective"}


def test_one_source_study_controller_keeps_the_allocation_when_only_the_absent_source_reports():
    from allocator.allocations import AllocationBounds
    from allocator.team import TeamModel
    from awac.study.controllers import OracleController

    full = simple_model()
    team = TeamModel(hpm=HumanPerformanceModel(objective=None, subjective=full.subjective, alpha=0.0,
                                               beta=1.0), hpm_path="x", hpm_fingerprint="x")
    controller = OracleController(team, AllocationBounds(2, 6, 1, 5))
    current = np.array([[3, 3], [1, 5]])
    np.testing.assert_array_equal(controller.propose(np.ones((2, 2)), None, current), current)
    # with the source it has, it plans (here: both operators at the subjective optimum or above)
    proposed = controller.propose(None, np.array([[2.0, -2.0], [2.0, -2.0]]), current)
    assert (proposed.sum(axis=1) == 6).all() and (proposed[:, 1] > proposed[:, 0]).all()


@pytest.mark.slow
def test_a_degenerate_pilot_hpm_is_flagged_and_refused_unless_allowed(tmp_path, pipeline, capsys):
    trials, objective = pilot_trials()
    dataset, apm = fake_upstream(tmp_path, trials, objective)
    code, hpm_path, err = _fit_hpm_cli(pipeline, capsys, tmp_path, dataset, apm)
    assert code == 0, err
    text = " ".join(err.split())
    assert "the objective fit is degenerate: " in text and "objective flags: DEGENERATE (" in text
    assert json.loads((hpm_path / "hpm.json").read_text())["sources"]["objective"]["degenerate"] is True

    argv = ["train-allocator", "--hpm", str(hpm_path), "--root", str(tmp_path), *TRAIN]
    assert pipeline(argv) == awac.cli.EXIT_BAD_INPUT
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "the HPM is degenerate (objective: " in error
    assert "--allow-degenerate" in error and not (tmp_path / "checkpoints" / "allocator").exists()
    assert pipeline([*argv, "--allow-degenerate"]) == 0

    out = tmp_path / "study"
    study = ["study", "--hpm", str(hpm_path), "--out", str(out), *STUDY]
    assert pipeline(study) == awac.cli.EXIT_BAD_INPUT
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "degenerate" in error and not out.exists()
    assert pipeline([*study, "--allow-degenerate"]) == 0
    assert "flagged degenerate" in (out / "report.md").read_text()
