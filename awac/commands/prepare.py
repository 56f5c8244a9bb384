"""`awac prepare SRC --spec mocas`: recordings into the Parquet window dataset."""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command

DESCRIPTION = """\
Read a recordings folder (ROS2 .mcap or .db3 bags and trials.csv), decode the
spec's topics, resample each modality to its target rate, cut every trial into
windows and write ROOT/datasets/<name>-<fingerprint>/ (hive-partitioned Parquet,
trials.parquet, manifest.json). Windows with a gap longer than the tolerance or
with NaN/inf are dropped and counted. See docs/prepare.md."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "prepare",
                         "recordings (MCAP / db3 bags) into Parquet windows", run, DESCRIPTION)
    parser.add_argument("source", type=Path, metavar="SRC",
                        help="recordings folder: bags plus trials.csv")
    parser.add_argument("--spec", default="mocas",
                        help="modality spec: a shipped name (mocas) or a .toml file")
    parser.add_argument("--window-s", type=float, default=1.0, help="window length in seconds")
    parser.add_argument("--hop-s", type=float, default=1.0, help="seconds between window starts")
    parser.add_argument("--rate", type=float, default=100.0,
                        help="common target rate (Hz) for modalities the spec gives none")
    parser.add_argument("--label-rule", default="workload",
                        choices=("workload", "isa-tertiles", "tlx-tertiles"),
                        help="window label: the trials table's workload, or ISA / raw NASA-TLX "
                             "tertiles over all trials")
    parser.add_argument("--gap-tolerance-s", type=float, default=0.1,
                        help="longest extra gap between messages bridged by interpolation")
    parser.add_argument("--workers", type=int, default=1,
                        help="recordings processed in parallel (processes)")
    parser.add_argument("--skip-bad", action="store_true",
                        help="list bad recordings in the manifest and prepare the rest")


def run(args: argparse.Namespace) -> Path:
    from mocas_tools.prepare import PrepareOptions, prepare
    from mocas_tools.spec import load_spec

    options = PrepareOptions(window_s=args.window_s, hop_s=args.hop_s, rate_hz=args.rate,
                             label_rule=args.label_rule, gap_tolerance_s=args.gap_tolerance_s,
                             skip_bad=args.skip_bad)
    return prepare(args.source, load_spec(args.spec), options, args.root,
                   workers=args.workers, force=args.force)
