"""`awac simulate`: the simulate stage (mocas_tools.synthetic.stage) on the
command line; every option is a field of
`mocas_tools.synthetic.stage.SimulateSettings`."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from mocas_tools.synthetic.stage import STAGE

    add_stage(subparsers, common, STAGE)
