"""`awac train-allocator`: the train-allocator stage (allocator.stage) on the
command line; every option is a field of `allocator.stage.TrainInputs` or
`allocator.train.TrainSettings`."""

from __future__ import annotations

import argparse

from awac.cli import add_stage


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from allocator.stage import TRAIN_ALLOCATOR

    add_stage(subparsers, common, TRAIN_ALLOCATOR)
