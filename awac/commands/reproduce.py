"""`awac reproduce`: the paper's team-performance tables and figures from its own data.

Writes ROOT/reports/reproduce/ (or --out DIR): numbers.json (every statistic,
ours beside the paper's), report.md (findings, every mismatch explained, the
figures inline) and the PNG figures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command

STAGE = "reproduce"
# Bump when numbers.json's keys or meaning change. 2: the manifest's figures
# say whose data each shows ("data": paper, illustration or run).
STAGE_VERSION = 2

DESCRIPTION = """\
Recompute the paper's statistics from its own data (Tables S1 and S3, shipped
with the package): the rmANOVAs of Tables S2 and S4, the post-hoc paired
t-tests (uncorrected and Bonferroni), Task A vs B, the friendship test and the
p-value trend of Fig. S4; compare each with the number the paper prints, at
its rounding, and explain every mismatch. With --hpm and --transitions also
draws the fitted HPM curves and an allocation-transition example (Fig. 8)."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "reproduce",
                         help="the paper's tables and figures from its own data",
                         run=run, description=DESCRIPTION, seed=False)
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder; ROOT/reports/reproduce when not given")
    parser.add_argument("--hpm", type=Path, default=None,
                        help="an hpm.json, or a fit-hpm artifact folder: adds the fitted HPM curves")
    parser.add_argument("--transitions", type=Path, default=None,
                        help="a .csv or .json of allocation transitions (docs/interfaces.md): adds Fig. 8")


def run(args: argparse.Namespace) -> Path:
    from awac.reproduce.build import write_reproduction
    from awac.reproduce.inputs import load_hpm_sources, load_transitions
    from awac.reproduce.paper_data import data_digest
    from mocas_tools.artifacts import Artifact, build, refuse_foreign_folder
    from mocas_tools.progress import status

    out = Path(args.out) if args.out is not None else Path(args.root) / "reports" / "reproduce"
    refuse_foreign_folder(out, STAGE)
    hpm_sources = transitions = None
    params = {"data": data_digest(), "hpm": None, "transitions": None}
    inputs = {}
    if args.hpm is not None:
        hpm_sources, params["hpm"] = load_hpm_sources(args.hpm)
        inputs["hpm"] = params["hpm"]
    if args.transitions is not None:
        transitions, params["transitions"] = load_transitions(args.transitions)
    artifact = Artifact(path=out, stage=STAGE, stage_version=STAGE_VERSION, params=params, inputs=inputs)

    def fill(writer) -> None:
        writer.info.update(write_reproduction(writer.folder, hpm_sources, transitions))
        info = writer.info
        status(f"reproduce: {info['matched']} of {info['compared']} printed numbers match; "
               f"{len(info['mismatched'])} mismatches, {len(info['unexplained'])} unexplained "
               f"(see report.md)")

    return build(artifact, fill, force=args.force)
