"""`awac demo --preset tiny` end to end: every stage runs, the summary carries
the documented keys, and a re-run reuses every stage."""

import json
import re

import pytest

from awac.cli import main

SUMMARY_KEYS = (
    "apm.participant.macro_f1_mean", "apm.participant.macro_f1_sd", "apm.window.macro_f1_mean",
    "apm.baselines.logreg.macro_f1_mean", "apm.baselines.majority.macro_f1_mean",
    "hpm.subjective.mu", "hpm.subjective.mu_ci", "truth.subjective.mu",
    "allocator.ppo_ratio_to_oracle", "allocator.p_ppo_vs_random", "artifacts",
    "apm.lflstm.participant.macro_f1_mean", "apm.lflstm.participant.accuracy_sd",
)
STAGES = ("simulate", "prepare", "fit-apm (participant)", "fit-apm (window)",
          "fit-apm lflstm (participant)", "fit-hpm",
          "train-allocator", "evaluate", "reproduce")


@pytest.mark.slow
def test_tiny_demo_end_to_end_then_reused(tmp_path, capsys):
    assert main(["demo", "--preset", "tiny", "--root", str(tmp_path), "--seed", "1", "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    folder = tmp_path / "reports" / "demo"
    assert out[-1] == str(folder)
    summary = json.loads((folder / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in summary, key
    assert set(summary["artifacts"]) == set(STAGES)
    assert all((tmp_path / path).is_dir() for path in summary["artifacts"].values())
    # The page holds nothing of this run but its results: no root, no seconds
    # (those are the run record's), so two clean runs write the same bytes.
    from mocas_tools.artifacts import run_record
    assert set(run_record(folder)["info"]["timings_s"]) == {*STAGES, "total"}
    for name in ("summary.json", "report.md", "manifest.json"):
        assert str(tmp_path) not in (folder / name).read_text(), name
    # Both APMs and the baselines were scored on the same participant folds.
    assert summary["apm.model"] == "husformer" and summary["apm.lflstm.same_folds"] is True
    # Majority-class macro-F1 on 3 classes is at most 1/3 by construction.
    assert summary["apm.baselines.majority.macro_f1_mean"] <= 1 / 3 + 1e-9
    # Nine usable trials: the subjective curve rests on one ISA level, so it is
    # flagged degenerate and has no intervals (docs/hpm.md); the tiny run trains
    # on it anyway and says so.
    assert summary["hpm.subjective.degenerate_reasons"] and summary["hpm.subjective.mu_ci"] is None
    assert -2.0 <= summary["hpm.subjective.mu"] <= 2.0
    assert 0.0 < summary["allocator.ppo_ratio_to_oracle"] <= 1.0 + 1e-12

    report = (folder / "report.md").read_text()
    assert "synthetic" in report.lower()
    assert "**The subjective fit is flagged degenerate**" in report
    # Every figure drawn from the paper's own tables is captioned as such, after this run's.
    this_run, paper = report.split("## The paper's own data (not results of this run)")
    for figure in ("Fig. 7a", "Fig. S4", "Fig. S5", "Fig. S6", "Fig. S8"):
        assert f"### The paper's data, not this run: {figure}" in paper and figure not in this_run
    assert "Fig. 8" in this_run
    rows = [line for line in report.splitlines() if line.startswith("| ")]
    assert any(row.startswith("| LF-LSTM") and "| participant |" in row for row in rows)
    assert any(row.startswith("| Husformer | participant |") for row in rows)
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(images) >= 8
    for image in images:
        assert (folder / image).is_file(), image

    # A re-run finds every stage's artifact and reuses it.
    assert main(["demo", "--preset", "tiny", "--root", str(tmp_path), "--seed", "1", "--quiet"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    stage_lines = [line for line in lines if line.split("  ")[0].strip() in STAGES]
    assert len(stage_lines) == len(STAGES)
    assert all("(reused)" in line for line in stage_lines)


def test_an_unknown_preset_is_refused_by_name_before_any_stage_runs(tmp_path):
    from awac import stages
    from mocas_tools.settings import SettingError

    with pytest.raises(SettingError) as error:
        stages.demo(preset="huge", root=tmp_path)
    assert error.value.name == "preset" and not list(tmp_path.iterdir())
