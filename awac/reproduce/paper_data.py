"""The paper's own team-performance data: supplementary Tables S1 and S3.

Each table is 16 teams x 4 tasks of normalised team performance (the team's
score divided by its mean over tasks, Sec. V), transcribed from the
paper's supplementary tables into ``data/table_s1.csv`` (Tasks A, D, F, H) and
``data/table_s3.csv`` (Tasks B, C, E, G). The Mean and S.D. rows the tables
print under the scores are kept apart, as printed, in
``data/printed_summary.json``, so the transcription can be checked against
the paper's own summary.

A table is returned *wide*: index ``team`` (1..16, the paper's T1..T16),
one float column per task letter, in the paper's column order. That is the
layout every function of :mod:`awac.reproduce.stats` takes.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources

import pandas as pd

from mocas_tools.errors import InputError

DATA_PACKAGE = "awac.reproduce.data"

# Table name -> (file, task columns in the paper's order).
TABLES = {
    "table_s1": ("table_s1.csv", ("A", "D", "F", "H")),
    "table_s3": ("table_s3.csv", ("B", "C", "E", "G")),
}
SUMMARY_FILE = "printed_summary.json"

# Sec. V-D: "Group A consists of Teams 1, 7, 8, 9, and 10, those who know each other."
FRIEND_TEAMS = (1, 7, 8, 9, 10)

def _data_file(name: str):
    return resources.files(DATA_PACKAGE).joinpath(name)


def load_table(table: str) -> pd.DataFrame:
    """One of ``table_s1`` / ``table_s3`` as a wide DataFrame (teams x tasks)."""
    if table not in TABLES:
        raise InputError(f"unknown paper table {table!r}: expected one of {', '.join(TABLES)}")
    file_name, tasks = TABLES[table]
    with _data_file(file_name).open("r") as handle:
        frame = pd.read_csv(handle)
    expected = ["team", *tasks]
    if list(frame.columns) != expected:
        raise InputError(f"{file_name}: columns {list(frame.columns)}, expected {expected}")
    return frame.set_index("team").astype(float)


def task_table(tasks: str | tuple[str, ...]) -> pd.DataFrame:
    """The wide table of any tasks, drawn from S1 and S3 (e.g. ``"AB"``)."""
    both = pd.concat([load_table(name) for name in TABLES], axis=1)
    missing = [task for task in tasks if task not in both.columns]
    if missing:
        raise InputError(f"no task {', '.join(missing)} in Tables S1/S3 (tasks A-H)")
    return both[list(tasks)]


def printed_summary() -> dict[str, dict[str, dict[str, str]]]:
    """``{table: {"mean"|"sd": {task: printed string}}}`` as the paper prints them."""
    with _data_file(SUMMARY_FILE).open("r") as handle:
        summary = json.load(handle)
    return {key: value for key, value in summary.items() if not key.startswith("_")}


def data_digest() -> str:
    """sha256 over the shipped data files: part of the reproduce artifact's
    params, so an edited transcription makes a new artifact."""
    digest = hashlib.sha256()
    for name in [file_name for file_name, _ in TABLES.values()] + [SUMMARY_FILE]:
        digest.update(name.encode())
        digest.update(_data_file(name).read_bytes())
    return digest.hexdigest()
