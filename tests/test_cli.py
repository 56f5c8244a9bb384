"""The CLI's shared behaviour: every command has --help with each default shown
once and only the options it uses; bad input is one line on stderr with a non-zero exit."""

import argparse
import ast
import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

from awac.cli import COMMAND_MODULES, HelpFormatter, build_parser, main


def _subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_every_command_module_is_registered():
    names = _subcommands()
    for module in COMMAND_MODULES:
        assert module.replace("_", "-") in names or module in names


def _command_parser(command: str) -> argparse.ArgumentParser:
    action = next(a for a in build_parser()._actions if a.dest == "command")
    return action.choices[command]


def _uses(command: str, name: str) -> bool:
    """Whether the command takes ``name``: for a stage, a parameter of its
    function (tests/test_stages.py checks that the options are exactly
    those); for a tool command, an attribute ``args.<name>`` loaded in its
    module, as Python parses the module, so a comment or a string naming it
    does not count."""
    from awac import stages

    if command in stages.STAGES:
        return name in inspect.signature(getattr(stages, command.replace("-", "_"))).parameters
    module = importlib.import_module(f"awac.commands.{command.replace('-', '_')}")
    tree = ast.parse(Path(module.__file__).read_text())
    return any(isinstance(node, ast.Attribute) and node.attr == name
               and isinstance(node.ctx, ast.Load)
               and isinstance(node.value, ast.Name) and node.value.id == "args"
               for node in ast.walk(tree))


def test_uses_sees_code_not_text(tmp_path, monkeypatch):
    (tmp_path / "awac_cli_probe.py").write_text('"""args.force in a docstring"""\n'
                                                "# args.root in a comment\n"
                                                "def run(args):\n    return args.seed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(sys.modules, "awac.commands.probe",
                        importlib.import_module("awac_cli_probe"))
    assert _uses("probe", "seed") and not _uses("probe", "root") and not _uses("probe", "force")


@pytest.mark.parametrize("command", _subcommands())
def test_help_shows_each_default_once_and_only_options_the_command_uses(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for empty in ("(default: None)", "(default: False)", "(default: [])", "(default: )",
                  "(default: ())"):
        assert empty not in text
    parser = _command_parser(command)
    options = {option for action in parser._actions for option in action.option_strings}
    assert {"--debug", "--quiet"} <= options
    for name in ("root", "seed", "force"):
        assert (f"--{name}" in options) == _uses(command, name), \
            f"awac {command} {'offers' if f'--{name}' in options else 'lacks'} --{name}"
    formatter = parser.formatter_class(prog=f"awac {command}")
    for action in parser._actions:
        if action.help in (None, argparse.SUPPRESS):
            continue
        shown = formatter._expand_help(action)
        where = f"awac {command} {'/'.join(action.option_strings) or action.dest}: {shown!r}"
        assert shown.lower().count("default:") <= 1, where
        if action.required:
            assert "(default:" not in shown, where
        elif (action.default not in (None, argparse.SUPPRESS, "", [], ())
              and not isinstance(action.default, bool)):
            assert "default:" in shown.lower(), where


def test_help_formatter_shows_a_default_once():
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter)
    parser.add_argument("--given", default=3, help="a count")
    parser.add_argument("--said", default=Path("x"), help="a path (default: ROOT/x)")
    parser.add_argument("--needed", required=True, default=None, help="what is needed")
    parser.add_argument("--flag", action="store_true", help="a flag")
    parser.add_argument("--teams", default=(8, 16), help="counts (comma-separated)")
    parser.add_argument("--preset", default="default", help="tiny, default or large")
    text = " ".join(parser.format_help().split())
    assert "a count (default: 3)" in text
    assert "a path (default: ROOT/x) --needed" in text
    assert "what is needed --flag" in text and "a flag --teams" in text
    assert "counts (comma-separated) (default: 8,16)" in text
    assert "tiny, default or large (default: default)" in text


@pytest.mark.slow
def test_python_dash_m_runs_the_cli():
    result = subprocess.run([sys.executable, "-m", "awac", "--version"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0
    assert result.stdout.startswith("awac ")


def test_unknown_command_exits_non_zero(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["no-such-stage"])
    assert exit_info.value.code != 0


def test_input_error_is_a_value_error_and_is_not_wrapped_twice(tmp_path):
    """Library callers catch bad values as ValueError; re-raising sites keep the message."""
    from mocas_tools.errors import ArtifactError, InputError
    from mocas_tools.sources.mcap_source import read_mcap

    assert issubclass(InputError, ValueError) and issubclass(ArtifactError, ValueError)
    bag = tmp_path / "x.mcap"
    bag.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    with pytest.raises(ValueError) as caught:
        read_mcap(bag)
    assert isinstance(caught.value, InputError)
    assert str(caught.value).count(str(bag)) == 1


def test_stage_summary_goes_to_stderr_and_reads_the_artifact(tmp_path, capsys):
    import argparse

    from awac.cli import print_summary
    from mocas_tools.progress import set_quiet

    set_quiet(False)  # an earlier test's main([... "--quiet"]) leaves the flag set
    (tmp_path / "count.txt").write_text("7")
    args = argparse.Namespace(summarize=lambda path: [f"found {(path / 'count.txt').read_text()}"])
    print_summary(args, tmp_path)
    captured = capsys.readouterr()
    assert captured.out == "" and "found 7" in captured.err
    print_summary(argparse.Namespace(summarize=None), tmp_path)
    assert capsys.readouterr().err == ""


def test_a_reader_that_stops_early_is_no_internal_error(tmp_path):
    """`awac zoo list | head -c 5`: the pipe closes under the command, which
    stops quietly (no 'internal error', no traceback) instead of failing.
    The reading end is closed before the command has started, so its first
    write meets the closed pipe."""
    import subprocess
    import sys

    for command in (["zoo", "list"], ["datasets", "list"]):
        child = subprocess.Popen([sys.executable, "-m", "awac", *command], cwd=Path(__file__).parents[1],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
        child.stdout.close()  # the reader goes away before the command writes
        stderr = child.stderr.read().decode()
        child.wait(timeout=120)
        assert "internal error" not in stderr and "Traceback" not in stderr, (command, stderr)
