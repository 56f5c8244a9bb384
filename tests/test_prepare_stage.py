"""The simulate and prepare stages' settings: checked by field name, spelt as
options on the command line, and what a worker rebuilds from a job."""

from __future__ import annotations

from pathlib import Path

import pytest

from awac import stages
from awac.cli import build_parser, main
from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions
from mocas_tools.settings import SettingError
from mocas_tools.synthetic.stage import SimulateSettings


@pytest.mark.parametrize("values, name", [
    ({"window_s": 0.0}, "window_s"), ({"hop_s": -1.0}, "hop_s"), ({"rate_hz": float("nan")},
                                                                 "rate_hz"),
    ({"gap_tolerance_s": -0.1}, "gap_tolerance_s"), ({"quantiles": "week"}, "quantiles"),
])
def test_prepare_options_are_checked_by_field_name(values, name):
    with pytest.raises(SettingError) as caught:
        PrepareOptions(**values)
    assert caught.value.name == name


def test_a_bad_option_is_one_line_in_its_spelling_and_writes_nothing(tmp_path, capsys):
    assert main(["prepare", str(tmp_path), "--rate", "0", "--root", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["awac prepare: error: --rate 0.0: must be > 0"]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", ["prepare", "inspect"])
def test_a_label_rule_error_names_the_option_as_typed(tmp_path, capsys, command):
    (tmp_path / "trials.csv").write_text("participant,trial,recording,start_ns,end_ns\n")
    root = ["--root", str(tmp_path / "r")] if command == "prepare" else []   # inspect writes none
    assert main([command, str(tmp_path), "--labels", "rest", *root]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"awac {command}: error: --labels rest: name two or more classes, least workload first "
        "(e.g. --labels rest,stress)"]


def test_a_windowed_csv_refuses_label_options(tmp_path, capsys):
    assert main(["prepare", str(tmp_path), "--spec", "husformer_csv", "--labels", "a,b",
                 "--root", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "awac prepare: error: --labels a,b: spec husformer_csv reads windowed CSVs, whose rows "
        "carry their own label (low, medium, high)"]


def test_the_function_refuses_what_the_command_refuses(tmp_path):
    with pytest.raises(SettingError, match="window_s"):
        stages.prepare(source=tmp_path, window_s=0, root=tmp_path)
    with pytest.raises(SettingError, match="participant_column"):
        stages.prepare(source=tmp_path, participant_column="who", root=tmp_path)
    with pytest.raises(SettingError, match="bag_format"):
        stages.simulate(preset="tiny", bag_format="bag", root=tmp_path)
    assert not (tmp_path / "datasets").exists()


def test_a_worker_rebuilds_the_options_of_every_label_rule():
    # A recording's job carries options.to_json(); the worker makes PrepareOptions from it.
    for options in (PrepareOptions(), PrepareOptions(label_rule="isa-tertiles", timezone="UTC"),
                    PrepareOptions(labels=("rest", "stress")),
                    PrepareOptions(labels=("a", "b", "c"), label_from="s", thresholds=(3, 6)),
                    PrepareOptions(labels=("a", "b"), label_from="s", quantiles="participant")):
        assert PrepareOptions(**options.to_json()).to_json() == options.to_json()


def test_allow_outside_is_repeatable():
    parser = build_parser(only="prepare")
    args = parser.parse_args(["prepare", "src", "--allow-outside", "a", "--allow-outside", "b",
                              "c"])
    assert args.allow_outside == [Path("a"), Path("b"), Path("c")] and args.source == Path("src")


def test_simulate_settings_refuse_a_bad_cohort_before_generating():
    with pytest.raises(InputError, match="participants=0"):
        SimulateSettings(preset="tiny", participants=0)
    with pytest.raises(InputError, match="preset 'huge'"):
        SimulateSettings(preset="huge")
