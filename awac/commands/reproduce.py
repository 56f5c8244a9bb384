"""`awac reproduce`: the reproduce stage (awac.reproduce.stage) on the command
line; every option is a field of `awac.reproduce.stage.ReproduceSettings`.

Writes ROOT/reports/reproduce/ (or --out DIR): numbers.json (every statistic,
ours beside the paper's), report.md (findings, every mismatch explained, the
figures inline) and the PNG figures.
"""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from awac.reproduce.stage import STAGE

    add_stage(subparsers, common, STAGE)
