"""`awac demo`: the demo stage (awac.demo.stage) on the command line: simulate,
prepare, fit-apm (Husformer on both splits, LF-LSTM on the participant split),
fit-hpm, train-allocator, evaluate and reproduce, then a report a person reads
first."""

from __future__ import annotations

from awac.cli import add_stage


def register(subparsers, common) -> None:
    from awac.demo.stage import STAGE

    add_stage(subparsers, common, STAGE)
