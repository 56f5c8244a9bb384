"""`awac inspect FOLDER` checks the whole trials table against the recordings,
as prepare would: its columns, times and labels, and each trial against its
recording's span; any problem exits non-zero, the text listing a bounded
number of rows and the count, the JSON all of them. `--trials FILE` checks
another table against the folder."""

from __future__ import annotations

import json

import pandas as pd
from bag_fixtures import NS, write_folder, write_spec
from fixtures import local_log

from awac.cli import main
from mocas_tools.inspect import SHOWN_PROBLEMS


def inspect(capsys, *arguments):
    capsys.readouterr()
    code = main(["inspect", *map(str, arguments)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def folder_report(capsys, folder, *options):
    code, out, err = inspect(capsys, folder, "--json", "--spec", folder / "spec.toml", *options)
    (entry,) = json.loads(out)["folders"]
    return code, entry, err


def test_a_clean_folder_passes_and_says_nothing_more(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    write_spec(folder)
    code, entry, _ = folder_report(capsys, folder)
    assert code == 0 and entry["problems"] == []
    code, out, _ = inspect(capsys, folder, "--spec", folder / "spec.toml")
    assert code == 0 and "problem(s)" not in out


def test_local_times_read_in_the_wrong_zone_are_listed_with_the_likely_cause(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    write_spec(folder)
    trials = local_log(folder, "Europe/Berlin")
    code, entry, err = folder_report(capsys, folder, "--timezone", "UTC")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert [problem["row"] for problem in entry["problems"]] == list(range(2, len(trials) + 2))
    first = entry["problems"][0]["problem"]
    assert first.startswith(f"trial {trials['participant'][0]}/{trials['trial'][0]}: ")
    assert "after the recording ends" in first and "local time read as UTC" in first
    assert "row 2: trial P01/1:" in err
    code, entry, _ = folder_report(capsys, folder, "--timezone", "Europe/Berlin")
    assert code == 0 and entry["problems"] == []
    code, _, err = inspect(capsys, folder, "--spec", folder / "spec.toml")
    assert code == 2 and "has no UTC offset" in err and "--timezone" in err


def test_the_text_lists_a_bounded_number_of_rows_and_the_count(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec", participants=("P01",), trials=(1,))
    write_spec(folder)
    row = pd.read_csv(folder / "trials.csv").iloc[0]
    count = SHOWN_PROBLEMS + 3
    pd.DataFrame([{**row, "trial": trial, "start_ns": row["start_ns"] - 2 * 3600 * NS,
                   "end_ns": row["end_ns"] - 2 * 3600 * NS} for trial in range(1, count + 1)]
                 ).to_csv(folder / "trials.csv", index=False)
    code, out, _ = inspect(capsys, folder, "--spec", folder / "spec.toml")
    assert code == 2
    assert f"  {count} problem(s) prepare would refuse:" in out
    listed = [line for line in out.splitlines() if line.startswith("    row ")]
    assert len(listed) == SHOWN_PROBLEMS and all("2 h later it would lie inside" in line
                                                 for line in listed)
    assert f"    ... and {count - SHOWN_PROBLEMS} more (--json lists them all)" in out
    code, entry, _ = folder_report(capsys, folder)
    assert len(entry["problems"]) == count


def test_another_table_is_checked_against_the_folder(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    write_spec(folder)
    other = tmp_path / "other.csv"
    table = pd.read_csv(folder / "trials.csv")
    table.loc[2, "workload"] = "extreme"
    table.to_csv(other, index=False)
    code, entry, err = folder_report(capsys, folder, "--trials", other)
    (problem,) = entry["problems"]
    assert code == 2 and problem["row"] is None and entry["trials"] == str(other)
    assert problem["problem"] == f"{other}: row 4: workload must be one of low, medium, high, got 'extreme'"
    table.drop(columns=[c for c in ("isa", "workload") if c in table.columns]).to_csv(other, index=False)
    code, entry, _ = folder_report(capsys, folder, "--trials", other, "--label-rule", "isa-tertiles")
    assert code == 2 and "missing required column(s) isa" in entry["problems"][0]["problem"]
    code, _, err = inspect(capsys, folder, folder, "--trials", other)
    assert code == 2 and "give one recordings folder" in err


def test_a_table_labelled_by_thresholds_is_checked_as_prepare_would(tmp_path, capsys):
    folder = write_folder(tmp_path / "rec")
    write_spec(folder)
    table = pd.read_csv(folder / "trials.csv").drop(columns=["workload"])
    table["stress"] = [float(i) for i in range(len(table))]
    table.to_csv(folder / "trials.csv", index=False)
    options = ("--labels", "calm,tense", "--label-from", "stress", "--thresholds", "1")
    code, entry, _ = folder_report(capsys, folder, *options)
    assert code == 0 and entry["problems"] == []
    table.loc[1, "stress"] = float("nan")
    table.to_csv(folder / "trials.csv", index=False)
    code, entry, _ = folder_report(capsys, folder, *options)
    assert code == 2 and "needs a number in column stress" in entry["problems"][0]["problem"]
