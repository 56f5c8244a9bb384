"""`awac prepare SRC --spec mocas`: the prepare stage (mocas_tools.prepare_stage)
on the command line; every option is a field of
`mocas_tools.prepare_stage.PrepareInputs` or `mocas_tools.prepare.PrepareOptions`."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from mocas_tools.prepare_stage import STAGE

    add_stage(subparsers, common, STAGE)
