"""`awac inspect PATH...`: what recordings hold (as `ros2 bag info` / `mcap info`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from awac.cli import add_command, add_settings_options, option_errors, settings_from_args

DESCRIPTION = """\
Report, per recording (a ROS2 bag file or folder, an E4 connect export, an
EmotivPRO CSV, a CSV recording, an XDF, EDF/BDF, BIDS physio or OpenBCI GUI
file, or every recording a recordings folder's trials.csv names), the format,
storage, compression, files, start and end (UTC), duration and per topic its
name as recorded, type, message count and mean rate ((count - 1) / (last -
first)). For a recordings folder also which
trials.csv rows point where, which of the spec's topics each lacks, and what
prepare would refuse in the table (columns, times, labels, a trial outside its
recording): any such problem exits non-zero. A folder of recordings without
trials.csv is searched one level deep.

A command, not a stage: it writes no artifact; stdout is the report (JSON
with --json). --trials-template FILE writes a trials.csv to fill in, one row
per recording found, with its start and end; with --markers STREAM, one row
per interval that marker stream marks (--start-marker X --end-marker Y, or
each marker's onset and duration). --fields TOPIC lists instead every value
one recording's TOPIC flattens to: the field path a spec's `fields` names it
by, its `elements` index, type and first value. See docs/prepare.md."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "inspect",
                         "what recordings hold: topics, types, counts, rates, times", run,
                         DESCRIPTION, artifact=False, seed=False)
    parser.add_argument("paths", type=Path, nargs="+", metavar="PATH",
                        help="a recording, a recordings folder (with trials.csv), or a folder "
                             "of recordings")
    parser.add_argument("--json", action="store_true",
                        help='print {"recordings": [...], "folders": [...]} as JSON')
    parser.add_argument("--trials-template", type=Path, default=None, metavar="FILE",
                        help="write a trials.csv to fill in, one row per recording found")
    parser.add_argument("--fields", default=None, metavar="TOPIC",
                        help="list every value of one recording's TOPIC: field path, index, "
                             "type, first value")
    parser.add_argument("--markers", default=None, metavar="STREAM",
                        help="with --trials-template: one row per interval this marker stream "
                             "marks (XDF marker stream, 'EDF Annotations', BIDS 'events'): "
                             "each marker's onset .. onset + duration, or --start-marker .. "
                             "--end-marker")
    parser.add_argument("--start-marker", default=None, metavar="LABEL",
                        help="with --markers: the label that opens a trial")
    parser.add_argument("--end-marker", default=None, metavar="LABEL",
                        help="with --markers: the label that closes it")
    parser.add_argument("--trials", type=Path, default=None, metavar="FILE",
                        help="check this trials table against the one recordings folder given "
                             "(its recording paths relative to the folder), not its trials.csv")
    add_trials_table_options(parser)


def add_trials_table_options(parser: argparse.ArgumentParser) -> None:
    """prepare's options that say how a trials table is read (its spec, label
    rule and classes, the zone of its naive times), declared once by the
    prepare stage's settings: inspect checks a table as prepare reads it."""
    import dataclasses

    from mocas_tools.prepare import TRIALS_TABLE_SETTINGS, PrepareOptions
    from mocas_tools.prepare_stage import PrepareInputs

    for part, kept in ((PrepareInputs, ("spec",)), (PrepareOptions, TRIALS_TABLE_SETTINGS)):
        others = [field.name for field in dataclasses.fields(part) if field.name not in kept]
        add_settings_options(parser, part, exclude=others)


def run(args: argparse.Namespace) -> None:
    from mocas_tools.errors import InputError
    from mocas_tools.inspect import inspect_paths, render, render_json, write_trials_template
    from mocas_tools.prepare import PrepareOptions
    from mocas_tools.prepare_stage import PrepareInputs
    from mocas_tools.progress import status
    from mocas_tools.sources.markers import MarkerChoice
    from mocas_tools.spec import Spec, load_spec

    if args.markers is None and (args.start_marker or args.end_marker):
        raise InputError("--start-marker and --end-marker go with --markers STREAM")
    if args.markers is not None and args.trials_template is None:
        raise InputError("--markers goes with --trials-template FILE")
    if (args.start_marker is None) != (args.end_marker is None):
        raise InputError("--start-marker and --end-marker go together")
    markers = (None if args.markers is None else
               MarkerChoice(args.markers, args.start_marker, args.end_marker))
    spec_name = getattr(args, "spec", PrepareInputs.spec)   # absent unless given
    spec = load_spec(spec_name)
    if not isinstance(spec, Spec):
        raise InputError(f"--spec {spec_name}: a windowed-CSV spec names no topics to check")
    if args.fields is not None:
        _fields(args, spec)
        return
    table_options = settings_from_args(PrepareOptions, args)   # as prepare reads the table
    with option_errors(PrepareOptions):
        rule = table_options.labelling()
    report = inspect_paths(args.paths, spec, args.trials, rule, table_options.timezone)
    sys.stdout.write(render_json(report) if args.json else render(report))
    sys.stdout.flush()
    if args.trials_template is not None:
        status(f"inspect: trials template written to "
               f"{write_trials_template(report, args.trials_template, markers)}")
    errors = report.errors()
    if errors:
        raise InputError(f"{len(errors)} problem(s) (recordings that could not be read, trials "
                         f"table rows prepare would refuse); first: {errors[0]}")


def _fields(args: argparse.Namespace, spec) -> None:
    from mocas_tools.errors import InputError
    from mocas_tools.inspect_fields import render_fields, render_fields_json, topic_fields
    from mocas_tools.spec import read_options

    if len(args.paths) != 1 or args.trials_template is not None:
        raise InputError("--fields TOPIC lists one recording's topic: give one PATH "
                         "(and no --trials-template)")
    listing = topic_fields(args.paths[0], args.fields, read_options(spec.to_json()))
    sys.stdout.write(render_fields_json(listing) if args.json else render_fields(listing))
    sys.stdout.flush()
