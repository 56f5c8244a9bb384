"""`awac study`: the study stage (awac.study.stage) on the command line; every
option is a field of its settings (`awac.study.stage.StudySettings`,
`awac.study.operators.StudySessions`, `awac.study.stage.StudyPower`)."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from awac.study.controllers import planner_names
    from awac.study.stage import STAGE

    # --planner's choices are the registered allocation methods, plugins' included.
    add_stage(subparsers, common, STAGE, choices={"planner": planner_names()})
