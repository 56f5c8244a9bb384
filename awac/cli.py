"""The `awac` command line: a thin layer that parses options, runs one stage,
prints the artifact path as the last stdout line and turns bad input into a
one-line reason on stderr (a traceback only with --debug)."""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mocas_tools.errors import InputError
from mocas_tools.progress import set_quiet, status

# Pipeline order; each is a module in awac.commands.
COMMAND_MODULES = (
    "simulate",
    "inspect",
    "prepare",
    "fit-apm",
    "fit-hpm",
    "train-allocator",
    "evaluate",
    "reproduce",
    "study",
    "demo",
    "zoo",
    "datasets",
)

EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 1


# A help text that already says its default: "(default: ROOT/...)", "default: the spec's".
_SAYS_DEFAULT = re.compile(r"\(default\b|\bdefault:", re.IGNORECASE)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps descriptions' line breaks and shows each option's default once:
    not for a flag, a required option or one without a default (None, empty),
    and not where the help already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (action.required or default is None or default is argparse.SUPPRESS
                or isinstance(default, bool) or default in ("", [], ())
                or _SAYS_DEFAULT.search(text)):
            return text
        # A sequence is shown as it is typed (comma-separated counts, say).
        shown = (",".join(map(str, default)) if isinstance(default, (list, tuple))
                 else "%(default)s")
        return f"{text} (default: {shown})"


COMMON_GROUP = "common options"


def common_options() -> argparse.ArgumentParser:
    """Options every command takes; `add_command` adds the stage options
    (--root, --force, --seed) to the same group where a command uses them."""
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group(COMMON_GROUP)
    group.add_argument("--debug", action="store_true", help="show tracebacks")
    group.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    return common


def _stage_options(artifact: bool, seed: bool) -> argparse.ArgumentParser:
    options = argparse.ArgumentParser(add_help=False)
    group = options.add_argument_group(COMMON_GROUP)
    if artifact:
        group.add_argument("--root", type=Path, default=Path("."),
                           help="artifacts go under ROOT/datasets, ROOT/checkpoints, ROOT/reports")
    if seed:
        group.add_argument("--seed", type=int, default=0, help="random seed")
    if artifact:
        group.add_argument("--force", action="store_true",
                           help="redo the stage even if its artifact exists")
    return options


def add_command(subparsers, common: argparse.ArgumentParser, name: str, help: str,
                run: Callable[[argparse.Namespace], object], description: str | None = None,
                summarize: Callable[[Path], list[str]] | None = None, *,
                artifact: bool = True, seed: bool = True) -> argparse.ArgumentParser:
    """Register one stage command with the shared options and formatter.

    ``summarize(artifact_path)`` gives the few lines of what the stage found
    (counts, fitted values, ratios) that are shown before the path. It reads
    them from the artifact, so a reused artifact is summarised as a new one.
    A command that writes no artifact (``artifact=False``) has no --root and
    --force; one that draws no random numbers (``seed=False``) no --seed, so
    that no option is accepted and then ignored.
    """
    parser = subparsers.add_parser(name, parents=[_stage_options(artifact, seed), common],
                                   help=help, description=description or help,
                                   formatter_class=HelpFormatter)
    parser.set_defaults(run=run, summarize=summarize)
    return parser


def print_summary(args: argparse.Namespace, result: object) -> None:
    """The stage's summary lines on stderr (silent under --quiet), so that
    stdout keeps only the artifact path."""
    summarize = getattr(args, "summarize", None)
    if summarize is None or result is None:
        return
    for line in summarize(Path(result)):
        status(line)


def option_name(field_name: str, prefix: str = "", flag: str | None = None) -> str:
    """``max_epochs`` -> ``--max-epochs``; with a prefix, ``--lflstm.hidden-size``."""
    return f"--{prefix}{flag or field_name.replace('_', '-')}"


def shown_default(value: Any) -> str:
    """A default as `--help` shows it: ``none``, ``true``/``false``, a
    sequence comma-separated (as it is typed), a path as it is written."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value))
    return str(value)


def add_settings_options(parser, settings_class: type, prefix: str = "",
                         exclude: Iterable[str] = (), defaults: Mapping[str, Any] | None = None,
                         choices: Mapping[str, Iterable[Any]] | None = None) -> list[str]:
    """One option (or, for a ``positional`` field, one argument) per
    `mocas_tools.settings.setting` field of a dataclass: its type, choices
    and help from the field, its default shown from the field (or
    ``defaults``), ``choices`` for fields whose allowed values are only
    known at run time (registered names). A field without a default is a
    required argument or option. Nothing is re-declared here: checks stay in
    the dataclass (`settings_from_args` reports them in the option's
    spelling).

    Options are absent from the namespace unless given, so a caller can tell
    a given value from a default. Returns the options' dests.
    """
    import dataclasses

    from mocas_tools.settings import default_of, option_fields

    defaults, choices = dict(defaults or {}), dict(choices or {})
    dests = []
    for field, info, kind in option_fields(settings_class):
        if field.name in exclude:
            continue
        default = defaults.get(field.name, default_of(field))
        required = default is dataclasses.MISSING
        options = _argument_options(field.name, info, kind, default, required,
                                    choices.get(field.name, info["choices"]))
        dest = f"{prefix}{field.name}"
        if info["positional"]:
            if not required:
                options["nargs"] = "*" if kind.many else "?"
            parser.add_argument(dest, **options)
        else:
            options["dest"] = dest
            if kind.many:   # repeatable: --x A --x B is --x A B
                options["action"] = "extend"
            if required:
                options["required"] = True
            parser.add_argument(option_name(field.name, prefix, info["flag"]), **options)
        dests.append(dest)
    return dests


def _argument_options(name: str, info: Mapping[str, Any], kind, default: Any, required: bool,
                      allowed: Iterable[Any] | None) -> dict[str, Any]:
    """argparse's keywords for one setting: its help with the default said
    once, its type (or a --x/--no-x flag) and its choices or metavar."""
    help_text = info["help"]
    if not required and not _SAYS_DEFAULT.search(help_text):
        help_text = f"{help_text} (default: {shown_default(default)})"
    options: dict[str, Any] = {"default": argparse.SUPPRESS, "help": help_text}
    if kind.kind is bool:
        options["action"] = argparse.BooleanOptionalAction
        return options
    options["type"] = kind.kind
    if allowed:
        options["choices"] = tuple(allowed)
    else:
        options["metavar"] = info["metavar"] or name.upper()
    if kind.many:
        options["nargs"] = "+"
    return options


def settings_values(settings_class: type, args: argparse.Namespace, prefix: str = ""
                    ) -> dict[str, Any]:
    """The options of ``settings_class`` given on the command line, by field name."""
    from mocas_tools.settings import option_fields

    return {field.name: getattr(args, f"{prefix}{field.name}")
            for field, _, _ in option_fields(settings_class)
            if hasattr(args, f"{prefix}{field.name}")}


def settings_from_args(settings_class: type, args: argparse.Namespace, prefix: str = "",
                       **fixed: Any):
    """An instance of ``settings_class`` from the given options (defaults
    for the rest) and ``fixed`` values; a bad value is an InputError naming
    the option as typed (``--folds 1: must be >= 2``)."""
    values = {**settings_values(settings_class, args, prefix), **fixed}
    with option_errors(settings_class, prefix):
        return settings_class(**values)


@contextmanager
def option_errors(settings_class: type | Iterable[type], prefix: str = "") -> Iterator[None]:
    """A SettingError about a field of ``settings_class`` (or of any of
    several classes) raised inside becomes an InputError that names the
    field's command-line option."""
    import dataclasses

    from mocas_tools.settings import SettingError, setting_info

    classes = (settings_class,) if isinstance(settings_class, type) else tuple(settings_class)
    try:
        yield
    except SettingError as error:
        infos = {f.name: setting_info(f) or {} for cls in classes for f in dataclasses.fields(cls)}
        if error.name not in infos:
            raise
        info = infos[error.name]
        name = ((info.get("metavar") or error.name.upper()) if info.get("positional")
                else option_name(error.name, prefix, info.get("flag")))
        given = "" if error.value is None else f" {error.value}"   # None: no value was given
        raise InputError(f"{name}{given}: {error.reason}") from error


def add_stage(subparsers, common: argparse.ArgumentParser, stage, *,
              choices: Mapping[str, Iterable[Any]] | None = None,
              extra_values: Callable[[argparse.Namespace], Mapping[str, Any]] | None = None,
              titles: Mapping[type, str] | None = None) -> argparse.ArgumentParser:
    """The command of a `mocas_tools.stage.Stage`: one argument or option per
    field of its parts (`add_settings_options`; `Output` and `Seed` among
    the common options), and a run that calls the stage with the options
    given, so that the command writes what ``awac.stages.<name>`` would.
    ``extra_values(args)`` adds values from options the command adds itself
    (an architecture's own settings, say); ``titles`` puts a part's options
    under a heading of their own in --help."""
    from mocas_tools.stage import Output, Seed

    parser = subparsers.add_parser(stage.name, parents=[common], help=stage.help,
                                   description=stage.description or stage.help,
                                   formatter_class=HelpFormatter)
    common_group = next(group for group in parser._action_groups if group.title == COMMON_GROUP)
    titles = dict(titles or {})
    for part in stage.parts:
        group = (common_group if part in (Output, Seed)
                 else parser.add_argument_group(titles[part]) if part in titles else parser)
        add_settings_options(group, part, choices=choices)

    def run(args: argparse.Namespace):
        values: dict[str, Any] = {}
        for part in stage.parts:
            values.update(settings_values(part, args))
        if extra_values is not None:
            values.update(extra_values(args))
        with option_errors(stage.parts):
            return stage(**values)

    parser.set_defaults(run=run, summarize=stage.summarize)
    return parser


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or with ``only`` of that one command alone:
    registering a command imports its module, and some import their stage's
    libraries (gymnasium, torch) to derive options from a typed config, which
    a run of another command should not pay for at start."""
    parser = argparse.ArgumentParser(
        prog="awac", formatter_class=HelpFormatter,
        description="Affective workload allocation for multi-human multi-robot teams: "
                    "recordings -> windows -> APM -> HPM -> allocator.")
    from awac import __version__
    parser.add_argument("--version", action="version", version=f"awac {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = common_options()
    for module_name in COMMAND_MODULES if only is None else (only,):
        importlib.import_module(f"awac.commands.{module_name.replace('-', '_')}").register(
            subparsers, common)
    return parser


def _named_command(argv: list[str]) -> str | None:
    """The command an argument list names, when it names a known one first."""
    return argv[0] if argv and argv[0] in COMMAND_MODULES else None


def _one_line(message: object) -> str:
    return " ".join(str(message).split())


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:
        # The reader of stdout went away (``awac zoo list | head``): stop
        # quietly, as other command-line tools do, and keep the interpreter's
        # final flush from writing to the closed pipe.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_INTERNAL


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(only=_named_command(argv))
    except InputError as err:   # a plugin whose options the parser derives fails to load
        if "--debug" in argv:
            raise
        print(f"awac: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    args = parser.parse_args(argv)
    set_quiet(args.quiet)
    try:
        result = args.run(args)
        print_summary(args, result)
    except InputError as err:
        if args.debug:
            raise
        print(f"awac {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"awac {args.command}: interrupted", file=sys.stderr)
        return 130
    except MemoryError as err:  # an option or input too large for this machine
        if args.debug:
            raise
        print(f"awac {args.command}: error: out of memory ({_one_line(err) or 'MemoryError'}); "
              "an option or input asks for more memory than this machine has", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:   # not the stage's failure: main stops quietly
        raise
    except Exception as err:  # a bug, not bad input: still one line unless --debug
        if args.debug:
            raise
        print(f"awac {args.command}: internal error: {type(err).__name__}: {_one_line(err)} "
              "(re-run with --debug for a traceback)", file=sys.stderr)
        return EXIT_INTERNAL
    if result is not None:
        print(result)
    return 0
