"""awac reproduce: the paper's data, its statistics, the comparison and the CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats

from awac import stages
from awac.cli import main
from awac.reproduce import compare, paper_data, paper_numbers, stats
from awac.reproduce.paper_numbers import PaperNumber
from mocas_tools.artifacts import verify
from mocas_tools.errors import InputError

PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "awac-paper.tex"


@pytest.fixture(scope="module")
def results():
    return compare.compute()


@pytest.fixture(scope="module")
def entries(results):
    return compare.compare(results)


def hand_rm_anova(scores: np.ndarray) -> dict:
    """Sums of squares by their textbook definitions, independent of stats.py."""
    n, k = scores.shape
    grand = scores.mean()
    ss_total = ((scores - grand) ** 2).sum()
    ss_conditions = n * ((scores.mean(axis=0) - grand) ** 2).sum()
    ss_subjects = k * ((scores.mean(axis=1) - grand) ** 2).sum()
    residual = scores - scores.mean(axis=1, keepdims=True) - scores.mean(axis=0, keepdims=True) + grand
    ss_error = (residual ** 2).sum()
    df1, df2 = k - 1, (n - 1) * (k - 1)
    F = (ss_conditions / df1) / (ss_error / df2)
    return {"ss_effect": ss_conditions, "ss_error": ss_error, "ss_subjects": ss_subjects,
            "df_effect": df1, "df_error": df2, "F": F, "p": scipy_stats.f.sf(F, df1, df2),
            "ng2": ss_conditions / (ss_conditions + ss_subjects + ss_error),
            "np2": ss_conditions / (ss_conditions + ss_error),
            "ss_within_groups": ss_total - ss_conditions, "df_within_groups": n * k - k}


# --- the transcribed data ---------------------------------------------------------------

@pytest.mark.parametrize("table", ["table_s1", "table_s3"])
def test_each_column_matches_the_tables_printed_mean_and_sd(table):
    wide = paper_data.load_table(table)
    printed = paper_data.printed_summary()[table]
    assert list(wide.index) == list(range(1, 17))
    assert list(wide.columns) == list(printed["mean"])
    for task in wide.columns:
        for row, ours in (("mean", wide[task].mean()), ("sd", wide[task].std(ddof=1))):
            number = PaperNumber(f"{table}.{row}.{task}", printed[row][task], "test")
            assert compare.matches_printed(ours, number), (table, row, task, ours, number.printed)


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's .tex is not beside this checkout")
def test_transcription_is_the_tex_tables_cell_for_cell():
    rows = re.findall(r"\\textbf\{T(\d+)\}\s*&([^\\]+)\\\\", PAPER_TEX.read_text())
    tex = [(int(team), [float(cell) for cell in cells.split("&")]) for team, cells in rows]
    assert len(tex) == 32
    for offset, table in ((0, "table_s1"), (16, "table_s3")):
        wide = paper_data.load_table(table)
        for team, cells in tex[offset:offset + 16]:
            assert wide.loc[team].tolist() == cells, (table, team)


def test_task_table_draws_from_both_tables_and_refuses_unknown_tasks():
    assert list(paper_data.task_table("AB").columns) == ["A", "B"]
    with pytest.raises(InputError, match="no task Z"):
        paper_data.task_table("AZ")


# --- stats.py ---------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [None, 3])
def test_rm_anova_matches_a_hand_computation(seed):
    if seed is None:
        wide = paper_data.load_table("table_s1")
    else:
        rng = np.random.default_rng(seed)
        wide = pd.DataFrame(rng.normal(1.0, 0.2, size=(7, 3)) + np.array([0.0, 0.1, 0.25]),
                            columns=["X", "Y", "Z"])
    ours = stats.rm_anova(wide)
    hand = hand_rm_anova(wide.to_numpy())
    for name, value in hand.items():
        assert getattr(ours, name) == pytest.approx(value, rel=1e-10, abs=1e-12), name
    assert ours.ms_error == pytest.approx(hand["ss_error"] / hand["df_error"], rel=1e-10)
    closed_form = stats.rm_anova_sums(wide.to_numpy())
    for name in ("ss_effect", "ss_error", "F", "p", "ng2", "np2", "ms_within_groups"):
        assert closed_form[name] == pytest.approx(getattr(ours, name), rel=1e-10), name


@pytest.mark.slow
def test_pairwise_tests_are_paired_t_of_earlier_minus_later_with_bonferroni():
    wide = paper_data.load_table("table_s3")
    pairs = stats.pairwise_paired_tests(wide)
    assert [(row.a, row.b) for row in pairs.itertuples()] == [
        ("B", "C"), ("B", "E"), ("B", "G"), ("C", "E"), ("C", "G"), ("E", "G")]
    for row in pairs.itertuples():
        expected = scipy_stats.ttest_rel(wide[row.a], wide[row.b])
        assert row.t == pytest.approx(expected.statistic, rel=1e-9)
        assert row.p == pytest.approx(expected.pvalue, rel=1e-9)
        assert row.p_bonferroni == pytest.approx(min(1.0, 6 * expected.pvalue), rel=1e-9)
        assert row.df == 15


@pytest.mark.slow
def test_p_value_trend_takes_the_first_n_subjects():
    wide = paper_data.load_table("table_s1")
    trend = stats.p_value_trend(wide)
    assert trend.n_subjects.tolist() == [4, 8, 12, 16]
    assert trend.p.iloc[-1] == pytest.approx(stats.rm_anova(wide).p)
    assert trend.p.iloc[1] == pytest.approx(hand_rm_anova(wide.to_numpy()[:8])["p"])
    with pytest.raises(InputError, match="first 17 subjects"):
        stats.p_value_trend(wide, [17])


def test_between_groups_anova_is_the_classic_one_way_anova():
    scores = paper_data.load_table("table_s1")["A"]
    in_group = scores.index.isin(paper_data.FRIEND_TEAMS)
    result = stats.between_groups_anova(scores, in_group)
    F, p = scipy_stats.f_oneway(scores[in_group], scores[~in_group])
    assert (result.F, result.p) == (pytest.approx(F), pytest.approx(p))
    assert (result.df_effect, result.df_error, result.n_in_group) == (1, 14, 5)
    assert result.t_student ** 2 == pytest.approx(result.F)
    assert result.eta ** 2 == pytest.approx(result.eta_squared)


def test_rounding_range_brackets_the_statistic_and_is_reached_by_rounding_tables():
    wide = paper_data.load_table("table_s3")
    F = stats.rm_anova(wide).F
    low, high = stats.rounding_range(wide, lambda scores: stats.rm_anova_sums(scores)["F"])
    assert low < F < high
    # A random table that rounds to the same printed one stays inside the range.
    rng = np.random.default_rng(0)
    jittered = wide + rng.uniform(-0.5e-4, 0.5e-4, size=wide.shape)
    assert low <= stats.rm_anova_sums(jittered.to_numpy())["F"] <= high


@pytest.mark.parametrize("bad, message", [
    (pd.DataFrame({"A": [1.0, np.nan, 2.0], "B": [1.0, 2.0, 3.0]}), "non-finite scores in column"),
    (pd.DataFrame({"A": [1.0, 2.0]}), "need at least 2"),
    (pd.DataFrame({"A": ["x", "y"], "B": [1.0, 2.0]}), "non-numeric"),
])
def test_bad_tables_are_input_errors_naming_the_table(bad, message):
    with pytest.raises(InputError, match=message) as caught:
        stats.rm_anova(bad, name="sim.csv")
    assert "sim.csv" in str(caught.value)


# --- the comparison with the paper --------------------------------------------------------

@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's .tex is not beside this checkout")
def test_each_printed_number_of_the_data_file_stands_in_the_paper():
    import csv
    from importlib import resources

    with resources.files(paper_data.DATA_PACKAGE).joinpath(paper_numbers.NUMBERS_FILE).open() as handle:
        rows = list(csv.DictReader(handle))
    assert len({row["key"] for row in rows}) == len(rows) > 60   # no row shadows another
    assert all(row["key"] in paper_numbers.PAPER_NUMBERS for row in rows)
    numbers_in_paper = set(re.findall(r"(?<![\d.])-?\d*\.?\d+(?!\d|\.\d)", PAPER_TEX.read_text()))
    missing = [(row["key"], row["printed"]) for row in rows if row["printed"] not in numbers_in_paper]
    assert missing == []


def test_matching_is_at_the_printed_rounding():
    assert compare.matches_printed(1.02745, PaperNumber("k", "1.0275", ""))
    assert compare.matches_printed(0.0995447, PaperNumber("k", ".0995", ""))
    assert not compare.matches_printed(0.015457, PaperNumber("k", "0.016", ""))
    assert not compare.matches_printed(44, PaperNumber("k", "45", ""))
    assert compare.round_half_up(0.01545, 4) == compare.round_half_up(0.0155, 4)


@pytest.mark.slow
def test_every_printed_s2_s4_posthoc_statistic_matches_or_is_explained(entries):
    printed = [key for key in paper_numbers.PAPER_NUMBERS
               if key.split(".")[0] in ("table_s2", "table_s4", "posthoc", "a_vs_b", "friendship")]
    assert len(printed) > 60
    for key in printed:
        entry = entries[key]
        assert entry.match is not None, key
        assert entry.match or entry.note, f"{key}: paper {entry.printed}, ours {entry.ours}, no explanation"
    unexplained = [key for key, entry in entries.items() if entry.match is False and not entry.note]
    assert unexplained == []


@pytest.mark.slow
def test_the_identified_computations_are_the_ones_the_paper_ran(entries):
    # Post-hoc: the paper prints the uncorrected p, not the Bonferroni one.
    for pair in ("A_F", "D_H", "A_D", "D_F", "F_H"):
        assert entries[f"posthoc.{pair}.p"].match and entries[f"posthoc.{pair}.t"].match
        assert not compare.matches_printed(entries[f"posthoc.{pair}.p_bonferroni"].ours,
                                           paper_numbers.PAPER_NUMBERS[f"posthoc.{pair}.p"]) or \
            entries[f"posthoc.{pair}.p_bonferroni"].ours == 1.0
    # "eta_p^2" is generalised eta squared; the friendship's is eta.
    assert entries["table_s2.ng2"].match and not entries["table_s2.np2"].match
    assert entries["table_s4.ng2"].match and entries["a_vs_b.ng2"].match
    assert entries["friendship.eta"].match and not entries["friendship.np2"].match
    # The friendship test pools variances (Welch's would not match).
    assert entries["friendship.F"].match and entries["friendship.p"].match
    assert not compare.matches_printed(entries["friendship.welch_F"].ours,
                                       paper_numbers.PAPER_NUMBERS["friendship.F"])


@pytest.mark.slow
def test_a_wrong_paper_number_is_left_unexplained(results, monkeypatch):
    wrong = dict(paper_numbers.PAPER_NUMBERS)
    wrong["table_s2.F"] = PaperNumber("table_s2.F", "2.5", "made up")
    wrong["posthoc.A_F.t"] = PaperNumber("posthoc.A_F.t", "-1.5", "made up")
    monkeypatch.setattr(compare, "PAPER_NUMBERS", wrong)
    entries = compare.compare(results)
    for key in ("table_s2.F", "posthoc.A_F.t"):
        assert entries[key].match is False and entries[key].note == "", key


@pytest.mark.slow
def test_findings_report_the_trend_and_bonferroni(results, entries):
    text = "\n".join(compare.findings(results, entries))
    assert "Bonferroni-corrected, 0" in text
    assert "Tasks A, D, F, H: teams 1-4" in text and "decreasing as teams are added" in text


# --- the CLI ------------------------------------------------------------------------------

HPM = {
    "alpha": 0.5, "beta": 0.5, "slope_rule": "fitted",
    "sources": {
        "objective": {"mu": 1.0, "sigma": 0.8, "A": 1.2, "mu_ci": [0.9, 1.1], "sigma_ci": [0.7, 0.9],
                      "A_ci": [1.0, 1.4], "r2": 0.6, "cwl_range": [0.0, 2.0], "cwl_per_camera": 0.4,
                      "cwl_per_camera_ci": [0.35, 0.45], "n_points": 90},
        "subjective": {"mu": 0.2, "sigma": 1.1, "A": 2.0, "mu_ci": None, "sigma_ci": None, "A_ci": None,
                       "r2": 0.4, "cwl_range": [-2.0, 2.0], "cwl_per_camera": 0.5,
                       "cwl_per_camera_ci": None, "n_points": 90},
    },
    "inputs": {},
}


def transitions_frame() -> pd.DataFrame:
    rows = []
    for operator, offset in (("A", 0.0), ("B", 0.5)):
        for step in range(9):
            rows.append({"operator": operator, "step": step, "set": step // 3 + 1,
                         "isa": int(step % 5) - 2, "team_performance": 0.6 + 0.02 * step,
                         "cameras": 3 + (step % 3) - 1, "predicted_cwl": 1.0 + offset - 0.05 * step})
    return pd.DataFrame(rows)


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions draw, kept instead of written."""
    from awac.reproduce import figures

    kept = []
    monkeypatch.setattr(figures, "_save", lambda figure, path: kept.append(figure) or Path(path))
    return kept


def _legend_texts(figure) -> set[str]:
    return {text.get_text() for legend in [*figure.legends, *(a.get_legend() for a in figure.axes)]
            if legend is not None for text in legend.get_texts()}


def test_box_plots_have_a_key_for_mean_and_median(drawn, tmp_path):
    from awac.reproduce import figures

    wide = pd.DataFrame({"A": [0.9, 1.0, 1.2, 0.8], "B": [1.1, 1.0, 1.3, 0.7]})
    figures.plot_task_boxplots(wide, tmp_path / "box.png", "Tasks A and B")
    figures.plot_group_comparison([0.9, 1.0, 1.2, 0.8], [True, True, False, False], tmp_path / "g.png")
    for figure in drawn:
        assert {"median", "mean", "team"} <= _legend_texts(figure)


def test_fig_8_has_one_panel_per_quantity_integer_steps_and_every_operators_cameras(drawn, tmp_path):
    from awac.reproduce import figures

    frame = transitions_frame()
    figures.plot_allocation_transitions(frame, tmp_path / "fig8.png")
    (figure,) = drawn
    labels = [axes.get_ylabel() for axes in figure.axes]
    assert labels == ["ISA score", "cameras allocated", "predicted CWL", "team performance"]
    ticks = [float(tick) for tick in figure.axes[-1].get_xticks()]
    assert ticks == sorted(frame["step"].unique().astype(float))
    # cameras: one bar per operator and step, side by side (never drawn over each other)
    bars = figure.axes[1].patches
    assert len(bars) == frame.shape[0]
    assert len({round(bar.get_x(), 6) for bar in bars}) == len(bars)
    # the team's line is on its own panel only
    for axes in figure.axes[:3]:
        assert all("team" not in line.get_label() for line in axes.get_lines())
    labelled = [line.get_label() for line in figure.axes[3].get_lines() if not line.get_label().startswith("_")]
    assert labelled == ["team"]


def run_cli(capsys, *argv):
    code = main(["reproduce", "--quiet", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out.strip().splitlines(), captured.err


@pytest.mark.slow
def test_cli_writes_the_artifact_and_prints_its_path(tmp_path, capsys):
    code, out, _ = run_cli(capsys, "--root", tmp_path)
    folder = tmp_path / "reports" / "reproduce"
    assert code == 0 and out[-1] == str(folder)
    manifest = verify(folder, "reproduce")
    assert manifest["info"]["unexplained"] == []
    # each figure says whose data it shows; without --hpm/--transitions all are the paper's
    assert {figure["data"] for figure in manifest["info"]["figures"]} == {"paper", "illustration"}
    for name in ("numbers.json", "report.md", "fig_s1_yerkes_dodson.png", "fig_7a_tasks_adfh.png",
                 "fig_s5_tasks_ab.png", "fig_s6_tasks_bceg.png", "fig_s4_p_value_trend.png"):
        assert (folder / name).is_file(), name
    assert not (folder / "fig_hpm_curves.png").exists()
    numbers = json.loads((folder / "numbers.json").read_text())
    for key in ("table_s2.F", "table_s2.p", "table_s2.ss_effect", "table_s2.ng2", "table_s2.np2",
                "table_s4.F", "posthoc.A_F.t", "posthoc.A_F.p", "posthoc.A_F.p_bonferroni",
                "posthoc.E_G.t", "a_vs_b.F", "a_vs_b.p", "friendship.F", "friendship.p",
                "ptrend.ADFH.teams_1_8.p", "ptrend.BCEG.teams_1_12.p"):
        assert set(numbers[key]) >= {"ours", "paper", "match", "note"}, key
    assert numbers["table_s2.F"]["paper"] == 2.214 and numbers["table_s2.F"]["match"] is True
    report = (folder / "report.md").read_text()
    assert "| `table_s2.F` | 2.214 |" in report and "![" in report

    # Unchanged inputs: reused, the same path printed; the Python stage finds the same artifact.
    code, out_again, _ = run_cli(capsys, "--root", tmp_path)
    assert code == 0 and out_again[-1] == str(folder)
    assert stages.reproduce(root=tmp_path) == folder

    # With an HPM and transitions: two more figures, and the same numbers (determinism).
    hpm_path, transitions_path = tmp_path / "hpm.json", tmp_path / "transitions.csv"
    hpm_path.write_text(json.dumps(HPM))
    transitions_frame().to_csv(transitions_path, index=False)
    out_dir = tmp_path / "with_inputs"
    code, out, _ = run_cli(capsys, "--out", out_dir, "--hpm", hpm_path, "--transitions", transitions_path)
    assert code == 0 and out[-1] == str(out_dir)
    assert (out_dir / "fig_hpm_curves.png").is_file()
    assert (out_dir / "fig_8_allocation_transitions.png").is_file()
    figures = verify(out_dir, "reproduce")["info"]["figures"]
    assert {figure["file"] for figure in figures if figure["data"] == "run"} == {
        "fig_hpm_curves.png", "fig_8_allocation_transitions.png"}
    assert (out_dir / "numbers.json").read_bytes() == (folder / "numbers.json").read_bytes()


def test_cli_bad_inputs_fail_in_one_line_and_write_nothing(tmp_path, capsys):
    bad_transitions = tmp_path / "transitions.csv"
    transitions_frame().drop(columns="cameras").to_csv(bad_transitions, index=False)
    out_dir = tmp_path / "out"
    code, out, err = run_cli(capsys, "--out", out_dir, "--transitions", bad_transitions)
    assert code == 2 and "missing column(s) cameras" in err and len(err.strip().splitlines()) == 1
    assert not out_dir.exists() and not list(tmp_path.glob("*.incomplete"))

    bad_hpm = tmp_path / "hpm.json"
    bad_hpm.write_text(json.dumps({"sources": {"objective": {}}}))
    code, _, err = run_cli(capsys, "--out", out_dir, "--hpm", bad_hpm)
    assert code == 2 and "hpm.json" in err and not out_dir.exists()

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    code, _, err = run_cli(capsys, "--out", foreign)
    assert code == 2 and "refusing to replace" in err
    assert (foreign / "notes.txt").read_text() == "keep me"
