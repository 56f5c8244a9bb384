"""`awac fit-hpm`: the fit-hpm stage (hpm_fit.stage) on the command line;
every option is a field of `hpm_fit.stage.FitHpmSettings`."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from hpm_fit.stage import STAGE

    add_stage(subparsers, common, STAGE)
