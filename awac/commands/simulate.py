"""`awac simulate`: a synthetic MOCAS-style cohort written as real ROS2 bags."""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command

DESCRIPTION = """\
Generate a synthetic MOCAS-style cohort: per trial one ROS2 bag with every
biosensor topic (E4, Emotiv Insight, webcam features), trials.csv with the
answers, score and workload class, and truth.json with every generating
parameter. The same seed gives byte-identical bags and tables.

Presets: tiny (5 participants x 3 trials x 20 s, clean: for tests),
default (11 x 9 x 100 s with dropouts and artefacts: the demo),
mocas (21 x 9 x 100 s: the MOCAS scale)."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from mocas_tools.synthetic.params import BAG_FORMATS, PRESETS

    parser = add_command(subparsers, common, "simulate", help="generate a synthetic MOCAS-style cohort",
                         run=run, description=DESCRIPTION)
    # Checked in run(), not by argparse choices, so a bad value is a one-line error.
    parser.add_argument("--preset", default="default", help=f"cohort size and realism: {', '.join(PRESETS)}")
    parser.add_argument("--out", type=Path, default=None,
                        help="write the cohort exactly here (default: ROOT/datasets/cohort-<preset>-<fingerprint>)")
    parser.add_argument("--format", dest="bag_format", default="mcap",
                        help=f"bag storage ({', '.join(BAG_FORMATS)}): ROS2 MCAP, or ROS2 Foxy "
                             "sqlite3 (a folder with metadata.yaml and a .db3)")
    parser.add_argument("--participants", type=int, default=None,
                        help="override the preset's number of participants")
    parser.add_argument("--false-isa-share", type=float, default=None,
                        help="override the preset's share of participants answering ISA falsely (0..1)")


def run(args: argparse.Namespace) -> Path:
    from mocas_tools.errors import InputError
    from mocas_tools.synthetic.params import BAG_FORMATS, preset_params

    # Refuse bad values before the heavy imports (scipy, neurokit2) below.
    preset_params(args.preset, participants=args.participants, false_isa_share=args.false_isa_share)
    if args.bag_format not in BAG_FORMATS:
        raise InputError(f"--format {args.bag_format!r}: unknown (choose from {', '.join(BAG_FORMATS)})")
    from mocas_tools.synthetic.cohort import build_cohort

    return build_cohort(out=args.out, root=args.root, preset=args.preset, seed=args.seed,
                        bag_format=args.bag_format, participants=args.participants,
                        false_isa_share=args.false_isa_share, force=args.force)
