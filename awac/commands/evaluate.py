"""`awac evaluate`: the evaluate stage (allocator.stage) on the command line;
every option is a field of `allocator.stage.EvaluateSettings`."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from allocator.stage import EVALUATE

    add_stage(subparsers, common, EVALUATE)
