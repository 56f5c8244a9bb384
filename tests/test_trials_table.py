"""trials.csv asks only for what prepare uses: participant, trial, recording,
start_ns, end_ns and the label rule's column(s). The other known columns are
optional: carried into trials.parquet and the window rows when present, absent
from both when absent; and a dataset without them still trains an APM."""

from __future__ import annotations

import re

import pandas as pd
import pytest
from bag_fixtures import TEST_RATE, write_folder, write_spec

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.spec import load_spec
from mocas_tools.trials import OPTIONAL_COLUMNS, TLX_COLUMNS, required_columns
from mocas_tools.windows import read_trials, read_windows

OPTIONAL_IN_WINDOWS = ["cameras", "robot_speed", "isa", *TLX_COLUMNS, "sam_valence",
                       "sam_arousal", "score"]


def keep_columns(folder, columns):
    table = pd.read_csv(folder / "trials.csv")
    table[columns].to_csv(folder / "trials.csv", index=False)
    return table


def run(folder, root, **options):
    return prepare(folder, load_spec(write_spec(folder)),
                   PrepareOptions(rate_hz=TEST_RATE, **options), root)


def test_required_columns_follow_the_label_rule():
    base = ["participant", "trial", "recording", "start_ns", "end_ns"]
    assert required_columns("workload") == [*base, "workload"]
    assert required_columns("isa-tertiles") == [*base, "isa"]
    assert required_columns("tlx-tertiles") == [*base, *TLX_COLUMNS]
    assert set(OPTIONAL_IN_WINDOWS) < set(OPTIONAL_COLUMNS)


def test_only_the_required_columns_prepare_and_nothing_is_invented(tmp_path):
    folder = write_folder(tmp_path / "rec")
    full = keep_columns(folder, required_columns("workload"))
    path = run(folder, tmp_path / "root")
    windows = read_windows(path)
    assert len(windows) == 16
    for column in OPTIONAL_IN_WINDOWS:
        assert column not in windows.meta.columns
    assert sorted(windows.meta.columns) == sorted(["participant", "trial", "window", "t_start_ns",
                                                   "label"])
    trials = read_trials(path)
    assert list(trials.columns) == required_columns("workload")
    assert windows.meta.groupby("trial")["label"].first().tolist() == [
        ("low", "medium", "high").index(w) for w in full.groupby("trial")["workload"].first()]


def test_present_optional_columns_are_carried_with_their_types(tmp_path):
    # The bags hold one operator's topics under a namespace, which the column picks.
    folder = write_folder(tmp_path / "rec", topics_hook=lambda participant, trial, topics: {
        f"/operator_a/{name}": entry for name, entry in topics.items()})
    keep_columns(folder, [*required_columns("workload"), "cameras", "isa"])
    table = pd.read_csv(folder / "trials.csv")
    table["namespace"] = "operator_a"
    table["notes"] = "kept in trials.parquet only"
    table.to_csv(folder / "trials.csv", index=False)
    path = run(folder, tmp_path / "root")
    meta = read_windows(path).meta
    assert {"cameras", "isa", "namespace"} <= set(meta.columns)
    assert "robot_speed" not in meta.columns and "notes" not in meta.columns
    assert str(meta["cameras"].dtype) == "int32" and str(meta["isa"].dtype) == "float32"
    assert set(meta["namespace"]) == {"operator_a"}
    trials = read_trials(path)
    assert trials["notes"].tolist() == ["kept in trials.parquet only"] * 4


def test_isa_tertiles_needs_isa_not_workload(tmp_path):
    folder = write_folder(tmp_path / "rec")
    keep_columns(folder, required_columns("isa-tertiles"))
    path = run(folder, tmp_path / "root", label_rule="isa-tertiles")
    assert "workload" not in read_trials(path).columns
    assert read_windows(path).meta["isa"].notna().all()
    folder = write_folder(tmp_path / "rec2")
    keep_columns(folder, required_columns("workload"))
    with pytest.raises(InputError, match=r"trials\.csv: missing required column\(s\) isa "
                                         r"\(label rule isa-tertiles needs"):
        run(folder, tmp_path / "root2", label_rule="isa-tertiles")


def test_a_repeated_trial_of_a_long_participant_name_is_shown_cut(tmp_path):
    from mocas_tools.trials import read_trials_table

    folder = write_folder(tmp_path / "rec")
    table = pd.read_csv(folder / "trials.csv")
    table["participant"] = "P" * 100_000
    table["trial"] = 1
    table.to_csv(folder / "trials.csv", index=False)
    with pytest.raises(InputError, match=r"row 3: participant 'PPP.*\.\.\. trial 1 appears "
                                         "twice") as caught:
        read_trials_table(folder)
    assert len(str(caught.value)) < 300


def test_blank_workload_is_allowed_only_when_another_rule_labels(tmp_path):
    folder = write_folder(tmp_path / "rec")
    table = pd.read_csv(folder / "trials.csv")
    table.loc[1, "workload"] = None
    table.to_csv(folder / "trials.csv", index=False)
    read_windows(run(folder, tmp_path / "r1", label_rule="isa-tertiles"))
    with pytest.raises(InputError, match=r"trials\.csv: row 3: workload must be one of"):
        run(folder, tmp_path / "r2")


@pytest.mark.parametrize("start_ns, end_ns, bad, shown", [
    ("1e30", "2e30", "start_ns", "1e+30"),                    # past int64: it would wrap
    ("99999999999999999999", "199999999999999999999", "start_ns", "99999999999999999999"),
    ("5", "inf", "end_ns", "inf"),                            # astype(int64) raised
    ("1.5", "3", "start_ns", "1.5"),
])
def test_times_that_are_not_int64_are_named(tmp_path, start_ns, end_ns, bad, shown):
    from mocas_tools.trials import read_trials_table

    (tmp_path / "trials.csv").write_text("participant,trial,recording,start_ns,end_ns,workload\n"
                                         f"P01,1,x.mcap,{start_ns},{end_ns},low\n")
    with pytest.raises(InputError, match=rf"trials\.csv: row 2: column {bad} must be an integer, "
                                         rf"got {re.escape(shown)}$"):
        read_trials_table(tmp_path)


def test_a_time_column_read_as_floats_is_refused_not_rounded(tmp_path):
    """One cell in exponent notation (1e18) makes pandas read the column as
    floats, which would round the other rows' ns times (here by 1 ns): refused."""
    from mocas_tools.trials import read_trials_table

    (tmp_path / "trials.csv").write_text(
        "participant,trial,recording,start_ns,end_ns,workload\n"
        "P01,1,x.mcap,1560279826000000001,1560279836000000001,low\n"
        "P01,2,x.mcap,1e18,1560279846000000003,low\n")
    with pytest.raises(InputError, match=r"trials\.csv: column start_ns was read as "
                                         r"floating-point numbers .* write every start_ns as a "
                                         r"whole number$"):
        read_trials_table(tmp_path)
    # Whole numbers throughout are read exactly.
    (tmp_path / "trials.csv").write_text(
        "participant,trial,recording,start_ns,end_ns,workload\n"
        "P01,1,x.mcap,1560279826000000001,1560279836000000001,low\n")
    assert read_trials_table(tmp_path)["start_ns"].tolist() == [1560279826000000001]


@pytest.mark.slow
def test_fit_apm_trains_on_a_dataset_without_the_optional_columns(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec", participants=("P01", "P02", "P03", "P04"),
                          trials=(1, 2, 3))
    keep_columns(folder, required_columns("workload"))
    dataset = run(folder, tmp_path / "root")
    capsys.readouterr()
    assert main(["fit-apm", str(dataset), "--root", str(tmp_path / "root"), "--folds", "3",
                 "--max-epochs", "1", "--batch-size", "8", "--husformer.width", "10", "--husformer.layers", "1",
                 "--jobs", "1", "--quiet"]) == 0
    assert "apm-" in capsys.readouterr().out.strip().splitlines()[-1]
