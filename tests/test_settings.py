"""Typed settings (mocas_tools.settings) and the command line derived from them
(awac.cli.add_settings_options): one declaration gives the option, its
default, its help and its checks, for the CLI and for library callers alike."""

import argparse
from dataclasses import dataclass
from pathlib import Path

import pytest

from awac.cli import HelpFormatter, add_settings_options, settings_from_args, settings_values
from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError, check_settings, check_values, setting


@dataclass
class Run:
    folds: int = setting(5, "number of folds", minimum=2)
    lr: float = setting(1e-3, "learning rate", above=0)
    dropout: float = setting(0.1, "a probability", minimum=0, below=1)
    split: str = setting("participant", "how", choices=("participant", "window"))
    shuffle: bool = setting(True, "shuffle windows")
    limit: int | None = setting(None, "at most this many", minimum=1, nullable=True)
    seed: int = setting(0, "set elsewhere", cli=False)
    extra: dict = setting({}, cli=False)

    def __post_init__(self):
        check_settings(self)


def _parser(**options):
    parser = argparse.ArgumentParser(prog="x", formatter_class=HelpFormatter)
    dests = add_settings_options(parser, Run, **options)
    return parser, dests


def test_a_field_is_an_option_with_its_type_default_help_and_choices():
    parser, dests = _parser()
    assert dests == ["folds", "lr", "dropout", "split", "shuffle", "limit"]  # not seed, extra
    text = parser.format_help()
    assert "number of folds (default: 5)" in text and "(default: none)" in text
    assert "{participant,window}" in text and "--no-shuffle" in text
    assert "(default: None)" not in text and text.count("(default: 5)") == 1
    args = parser.parse_args(["--folds", "3", "--no-shuffle", "--split", "window"])
    # Only what was given is in the namespace: a caller can tell it from a default.
    assert settings_values(Run, args) == {"folds": 3, "shuffle": False, "split": "window"}
    run = settings_from_args(Run, args, seed=7)
    assert (run.folds, run.shuffle, run.seed, run.lr) == (3, False, 7, 1e-3)
    with pytest.raises(SystemExit):
        parser.parse_args(["--split", "pixel"])


def test_prefixed_options_and_defaults_of_another_owner():
    parser, dests = _parser(prefix="lstm.", defaults={"folds": 9}, exclude=("lr",))
    assert "lstm.lr" not in dests and "lstm.folds" in dests
    assert "(default: 9)" in parser.format_help()
    args = parser.parse_args(["--lstm.dropout", "0.5"])
    assert settings_values(Run, args, prefix="lstm.") == {"dropout": 0.5}


@pytest.mark.parametrize("values, message", [
    (["--folds", "1"], "--folds 1: must be >= 2"),
    (["--lr", "0"], "--lr 0.0: must be > 0"),
    (["--dropout", "1"], r"--dropout 1.0: must be in \[0, 1\)"),
    (["--limit", "0"], "--limit 0: must be >= 1"),
    (["--lr", "nan"], "--lr nan: must be a finite number"),
])
def test_a_bad_value_names_the_option_as_typed(values, message):
    parser, _ = _parser()
    with pytest.raises(InputError, match=message):
        settings_from_args(Run, parser.parse_args(values))


def test_library_callers_get_the_same_checks():
    with pytest.raises(SettingError, match="folds 1: must be >= 2") as caught:
        Run(folds=1)
    assert caught.value.name == "folds" and isinstance(caught.value, InputError)
    with pytest.raises(SettingError, match="split 'pixel': expected one of participant, window"):
        Run(split="pixel")
    with pytest.raises(SettingError, match="folds '3': must be int"):
        Run(folds="3")
    assert Run(lr=1).lr == 1.0 and isinstance(Run(lr=1).lr, float)  # an int for a float is fine
    assert Run(limit=None).limit is None
    assert Run().extra == {} and Run().extra is not Run().extra  # a fresh dict each time
    check_values(Run, {"folds": 4})
    with pytest.raises(SettingError, match=r"width 3: no such setting \(known: folds"):
        check_values(Run, {"width": 3})


@pytest.mark.parametrize("bounds, value, message", [
    ({"above": 0, "below": 1}, 1.0, r"x 1.0: must be in \(0, 1\)"),
    ({"above": 0, "below": 1}, 0.0, r"x 0.0: must be in \(0, 1\)"),
    ({"minimum": 0, "maximum": 5}, -1.0, r"x -1.0: must be in \[0, 5\]"),
    ({"maximum": 5}, 6.0, "x 6.0: must be <= 5"),
    ({"below": 0.5}, 0.5, "x 0.5: must be < 0.5"),
])
def test_each_kind_of_bound_reads_as_its_interval(bounds, value, message):
    @dataclass
    class One:
        x: float = setting(0.25, "a bounded number", **bounds)

        def __post_init__(self):
            check_settings(self)

    assert One().x == 0.25
    with pytest.raises(SettingError, match=message):
        One(x=value)


@dataclass(kw_only=True)
class Inputs:
    source: Path = setting(help="a folder", positional=True)
    labels: tuple[str, ...] | None = setting(None, "class names", nullable=True)
    folds: tuple[int, ...] | None = setting(None, "fold numbers", minimum=0, nullable=True)

    def __post_init__(self):
        check_settings(self)


def test_paths_and_sequences_take_the_declared_types_and_refuse_the_rest():
    inputs = Inputs(source="data", labels=["rest", "stress"], folds=[0, 2])
    assert inputs.source == Path("data") and inputs.labels == ("rest", "stress")
    assert inputs.folds == (0, 2)
    with pytest.raises(SettingError, match="labels 'rest,stress': must be a sequence of str"):
        Inputs(source="data", labels="rest,stress")   # not its letters
    with pytest.raises(SettingError, match="folds -1: must be >= 0"):
        Inputs(source="data", folds=(1, -1))
    with pytest.raises(SettingError, match="folds 'x': must be int"):
        Inputs(source="data", folds=(1, "x"))
    with pytest.raises(SettingError, match="source 3: must be a path"):
        Inputs(source=3)
