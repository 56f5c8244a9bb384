"""Every command is a stage declared once: the defaults `awac CMD --help`
prints are those of `inspect.signature(awac.stages.CMD)`, the options are
the function's parameters, and the command writes what the function writes."""

from __future__ import annotations

import argparse
import inspect
import re

import pytest

from awac import stages
from awac.cli import COMMAND_MODULES, build_parser, shown_default

# Options of the command line itself, not of a stage.
CLI_ONLY = {"help", "debug", "quiet"}
_DEFAULT = re.compile(r"\(default: (.*?)\)\s*$")


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser(only=name)
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def _printed(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """One option's entry of `--help`, whitespace folded."""
    formatter = parser._get_formatter()
    formatter.add_argument(action)
    return " ".join(formatter.format_help().split())


def _architecture_default(dest: str):
    from husformer import architectures
    from mocas_tools.settings import default_of

    name, field_name = dest.split(".", 1)
    entry = architectures.get(name)
    field = next(f for f in __import__("dataclasses").fields(entry.config_class)
                 if f.name == field_name)
    return entry.fit_defaults.get(field_name, default_of(field))


def test_every_command_is_a_stage():
    assert set(stages.STAGES) == set(COMMAND_MODULES) - set(stages.TOOLS)
    assert list(stages.STAGES) == [c for c in COMMAND_MODULES if c in stages.STAGES]


@pytest.mark.parametrize("command", list(stages.STAGES))
def test_help_defaults_are_the_functions(command):
    parser = _subparser(command)
    function = getattr(stages, command.replace("-", "_"))
    parameters = inspect.signature(function).parameters
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in parameters.values())
    seen = set()
    for action in parser._actions:
        if action.dest in CLI_ONLY:
            continue
        printed = _printed(parser, action)
        match = _DEFAULT.search(printed)
        if "." in action.dest:   # an architecture's own setting: model_options
            assert "model_options" in parameters, printed
            assert match and match.group(1) == shown_default(_architecture_default(action.dest))
            continue
        assert action.dest in parameters, f"{command}: {printed} is not a parameter of the function"
        seen.add(action.dest)
        parameter = parameters[action.dest]
        if parameter.default is inspect.Parameter.empty:
            assert match is None and (action.required or not action.option_strings), printed
            continue
        assert match, f"{command}: {printed} shows no default"
        # A default said in words ("by team size") is one the function resolves from None.
        assert match.group(1) == shown_default(parameter.default) or parameter.default is None, \
            f"{command}: --help says {match.group(1)!r}, the function {parameter.default!r}"
    # Every parameter is an option, but those that the command line fills itself.
    assert set(parameters) - seen <= {"model_options"}, set(parameters) - seen


@pytest.mark.parametrize("command", list(stages.STAGES))
def test_function_is_documented(command):
    function = getattr(stages, command.replace("-", "_"))
    assert function.__name__ == command.replace("-", "_")
    assert f"awac {command}" in function.__doc__
    assert command.replace("-", "_") in dir(stages)
