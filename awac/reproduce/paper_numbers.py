"""Every statistic the paper prints for the team-performance analyses, as printed.

Each number keeps the paper's text (``printed``), so a comparison rounds ours
to exactly the decimals the paper shows, and where it is (``location``), so a
reader can find it in the paper. Keys are the stable names of
``numbers.json`` (see :mod:`awac.reproduce.compare`).

Section names: V-A "AWAC Validation and Results", V-B "Comparison of Workload
Allocation Methods", V-C "Analysis of Subjective Questionnaires", V-D
"Analysis of Post-Interview". Where the paper prints the same test twice with
different numbers (the Tasks A/D/F/H ANOVA in V-A and again in V-B), both are
kept, as ``table_s2.text1.*`` and ``table_s2.text2.*``.

The numbers are data: ``data/paper_numbers.csv`` (one row a number: its key,
the text the paper prints and where), beside Tables S1 and S3, whose own
Mean and S.D. rows come from their transcription (``printed_summary.json``).
Of the post-hoc paired t-tests the paper prints five of the six A/D/F/H
pairs and none of B/C/E/G; ``set2.*`` and ``questionnaires.*`` are printed
statistics whose data the paper does not print, so only their internal
consistency (p from the printed F and df) can be checked.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources

from awac.reproduce.paper_data import DATA_PACKAGE, printed_summary

NUMBERS_FILE = "paper_numbers.csv"


@dataclass(frozen=True)
class PaperNumber:
    key: str
    printed: str
    location: str

    @property
    def value(self) -> float:
        return float(self.printed)

    @property
    def decimals(self) -> int:
        """Digits the paper prints after the point (0 for integers such as df)."""
        return len(self.printed.split(".")[1]) if "." in self.printed else 0


def _numbers() -> list[PaperNumber]:
    """Tables S1 and S3's Mean and S.D. rows (their transcription,
    ``printed_summary.json``), then every other printed statistic
    (``paper_numbers.csv``: key, printed, location), in that order."""
    numbers = []
    for table, rows in printed_summary().items():
        label = "Table S1" if table == "table_s1" else "Table S3"
        for row, by_task in rows.items():
            for task, printed in by_task.items():
                numbers.append(PaperNumber(f"{table}.{row}.{task}", printed, f"{label}, row "
                                           f"'{'Mean' if row == 'mean' else 'S.D.'}', Task {task}"))
    with resources.files(DATA_PACKAGE).joinpath(NUMBERS_FILE).open("r", newline="") as handle:
        numbers += [PaperNumber(row["key"], row["printed"], row["location"])
                    for row in csv.DictReader(handle)]
    return numbers


PAPER_NUMBERS: dict[str, PaperNumber] = {number.key: number for number in _numbers()}
