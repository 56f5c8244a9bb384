"""numbers.json and report.md from the comparison entries.

``numbers.json``: ``{key: {"ours", "paper", "match", "note", "printed",
"location"}}``, one entry per statistic (see :mod:`awac.reproduce.compare`).
``report.md``: findings, every mismatch with its explanation, the full table
of statistic / paper / ours / match, and the figures inline.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from awac.reproduce.compare import Entry, entries_json


def write_numbers(entries: Mapping[str, Entry], path: Path | str) -> Path:
    path = Path(path)
    path.write_text(json.dumps(entries_json(dict(entries)), indent=2, allow_nan=False) + "\n")
    return path


def _ours_text(entry: Entry) -> str:
    if entry.ours is None:
        return "-"
    if isinstance(entry.ours, int):
        return str(entry.ours)
    # Two digits beyond what the paper prints, so a reader sees how it rounds.
    decimals = (len(entry.printed.split(".")[1]) + 2) if entry.printed and "." in entry.printed else 4
    return f"{entry.ours:.{decimals}f}"


def _match_text(entry: Entry) -> str:
    return {True: "yes", False: "**no**", None: "-"}[entry.match]


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def write_report(entries: Mapping[str, Entry], findings: Sequence[str],
                 figures: Sequence[tuple[str, str]], path: Path | str,
                 libraries: Mapping[str, str] | None = None) -> Path:
    """``figures``: (file name relative to the report, caption) pairs."""
    lines = [
        "# The paper's team-performance statistics, reproduced",
        "",
        "Computed by `awac reproduce` from the paper's own data: the normalised team performance of "
        "16 teams in Tasks A, D, F, H (Table S1) and B, C, E, G (Table S3), transcribed from "
        "the paper's supplementary tables into `awac/reproduce/data/`. Every statistic is computed with pingouin "
        "(repeated-measures ANOVA, paired t-tests with Bonferroni correction, one-way ANOVA) and "
        "compared with the number the paper prints, at the paper's own rounding: a number matches "
        "when ours rounds to the printed one. The paper's significance level is alpha = .10.",
        "",
    ]
    if libraries:
        lines += ["Libraries: " + ", ".join(f"{name} {version}" for name, version in libraries.items()), ""]
    lines += ["## Findings", ""] + [f"- {finding}" for finding in findings] + [""]
    mismatched = [entry for entry in entries.values() if entry.match is False]
    lines += ["## Mismatches and what explains them", ""]
    if not mismatched:
        lines += ["None: every printed number that can be recomputed matches.", ""]
    for entry in mismatched:
        lines += [f"- **`{entry.key}`** ({entry.location}): paper {entry.printed}, ours {_ours_text(entry)}. "
                  + (entry.note or "**No explanation found.**")]
    lines += [""]
    unreproducible = [entry for entry in entries.values() if entry.paper is not None and entry.ours is None]
    if unreproducible:
        lines += ["## Printed numbers that need data the paper does not print", ""]
        lines += [f"- `{entry.key}` = {entry.printed} ({entry.location}). {entry.note}" for entry in unreproducible]
        lines += [""]
    lines += ["## Every statistic", "",
              "| statistic | paper | ours | match | note |",
              "| --- | --- | --- | --- | --- |"]
    for entry in entries.values():
        lines.append(f"| `{entry.key}` | {entry.printed or '-'} | {_ours_text(entry)} | {_match_text(entry)} "
                     f"| {_cell(entry.note)} |")
    lines += ["", "## Figures", ""]
    for file_name, caption in figures:
        lines += [f"### {caption}", "", f"![{caption}]({file_name})", ""]
    path = Path(path)
    path.write_text("\n".join(lines).rstrip() + "\n")
    return path
