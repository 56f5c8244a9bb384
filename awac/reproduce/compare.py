"""Our statistics beside the paper's printed ones, with every mismatch explained.

:func:`compute` runs every analysis of the paper's Sec. V on Tables S1 and S3
(:mod:`awac.reproduce.stats`); :func:`compare` turns the results into one
:class:`Entry` per statistic, keyed by the stable names of ``numbers.json``.

A number matches when ours rounds to what the paper prints (it lies within
half a unit of the paper's last printed digit). A mismatch gets a note only
when a specific explanation is *checked* against the data here (e.g. "the
printed value is generalised, not partial, eta squared" is written only if
our generalised eta squared rounds to the printed value). A mismatch that no
checked explanation covers keeps an empty note, and the tests fail on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal
from fnmatch import fnmatchcase

import numpy as np
import pandas as pd

from awac.reproduce import stats
from awac.reproduce.paper_data import FRIEND_TEAMS, load_table, task_table
from awac.reproduce.paper_numbers import PAPER_NUMBERS, PaperNumber

# The paper's significance level (Sec. V: "we adjusted a significance level of alpha to .10").
PAPER_ALPHA = 0.10
TREND_SUBJECT_COUNTS = (4, 8, 12, 16)
# The paper's table of each rm-ANOVA and the name of its task group in keys.
ANOVA_TABLES = {"table_s2": ("table_s1", "ADFH"), "table_s4": ("table_s3", "BCEG")}
# Printed tests whose data the paper does not print: (key prefix, df effect, df error).
UNPRINTED_DATA_TESTS = {"set2": (3, 45), "questionnaires": (7, 255)}
RM_STATISTICS = ("ss_effect", "ms_effect", "F", "p", "ss_error", "ms_error",
                 "ss_within_groups", "ms_within_groups", "ng2", "np2")


@dataclass
class Entry:
    key: str
    ours: float | None
    paper: float | None = None
    printed: str | None = None
    location: str | None = None
    match: bool | None = None
    note: str = ""

    def to_json(self) -> dict:
        return {"ours": self.ours, "paper": self.paper, "match": self.match, "note": self.note,
                "printed": self.printed, "location": self.location}


@dataclass
class Results:
    """Everything computed from Tables S1 and S3."""

    tables: dict[str, pd.DataFrame]
    anova: dict[str, stats.RmAnova]
    posthoc: dict[str, pd.DataFrame]
    a_vs_b: stats.RmAnova
    a_vs_b_paired_t: float
    a_vs_b_between: stats.GroupComparison
    friendship: stats.GroupComparison
    trends: dict[str, pd.DataFrame]


def round_half_up(value: float, decimals: int) -> Decimal:
    """Round as a person does (0.01545 -> 0.0155), on the shortest repr of the float."""
    return Decimal(repr(float(value))).quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_UP)


def matches_printed(ours: float, number: PaperNumber) -> bool:
    """True when ``ours`` rounds to the printed value (within half its last digit)."""
    half_unit = 0.5 * 10.0 ** -number.decimals
    return abs(ours - number.value) <= half_unit * (1 + 1e-9)


def _interval_meets_printed(low: float, high: float, number: PaperNumber) -> bool:
    half_unit = 0.5 * 10.0 ** -number.decimals
    return low <= number.value + half_unit and high >= number.value - half_unit


def compute() -> Results:
    tables = {name: load_table(name) for name in ("table_s1", "table_s3")}
    anova, posthoc, trends = {}, {}, {}
    for result_table, (data_table, tasks) in ANOVA_TABLES.items():
        wide = tables[data_table]
        anova[result_table] = stats.rm_anova(wide, name=data_table)
        posthoc[tasks] = stats.pairwise_paired_tests(wide, name=data_table)
        trends[tasks] = stats.p_value_trend(wide, TREND_SUBJECT_COUNTS, name=data_table)
    a_and_b = task_table("AB")
    both_tasks = pd.concat([a_and_b["A"], a_and_b["B"]], ignore_index=True)
    task_a = tables["table_s1"]["A"]
    return Results(
        tables=tables, anova=anova, posthoc=posthoc,
        a_vs_b=stats.rm_anova(a_and_b, name="Tasks A and B"),
        a_vs_b_paired_t=float(stats.pairwise_paired_tests(a_and_b).loc[0, "t"]),
        a_vs_b_between=stats.between_groups_anova(both_tasks, np.arange(len(both_tasks)) < len(a_and_b),
                                                  name="Tasks A and B"),
        friendship=stats.between_groups_anova(task_a, task_a.index.isin(FRIEND_TEAMS), name="Task A"),
        trends=trends,
    )


def _our_values(results: Results) -> dict[str, float | None]:
    ours: dict[str, float | None] = {}
    for table_name, wide in results.tables.items():
        for task in wide.columns:
            ours[f"{table_name}.mean.{task}"] = float(wide[task].mean())
        for task in wide.columns:
            ours[f"{table_name}.sd.{task}"] = float(wide[task].std(ddof=1))
    for result_table, (data_table, _) in ANOVA_TABLES.items():
        anova = results.anova[result_table]
        for name, value in anova.to_dict().items():
            if name != "conditions":
                ours[f"{result_table}.{name}"] = value
        means = results.tables[data_table].mean()
        prefixes = ("text1", "text2") if result_table == "table_s2" else ("text",)
        for prefix in prefixes:
            for name in ("df_effect", "df_error", "F", "p"):
                ours[f"{result_table}.{prefix}.{name}"] = getattr(anova, name)
            for task, mean in means.items():
                ours[f"{result_table}.{prefix}.mean.{task}"] = float(mean)
    for tasks, pairs in results.posthoc.items():
        for row in pairs.itertuples():
            for name in ("t", "df", "p", "p_bonferroni"):
                ours[f"posthoc.{row.a}_{row.b}.{name}"] = getattr(row, name)
    for name in ("df_effect", "df_error", "F", "p", "ng2", "np2", "ss_effect", "ss_error"):
        ours[f"a_vs_b.{name}"] = getattr(results.a_vs_b, name)
    ours["a_vs_b.t"] = results.a_vs_b_paired_t
    friendship = results.friendship
    ours.update({
        "friendship.df_effect": friendship.df_effect, "friendship.df_error": friendship.df_error,
        "friendship.F": friendship.F, "friendship.p": friendship.p,
        "friendship.np2": friendship.eta_squared, "friendship.eta": friendship.eta,
        "friendship.t_student": friendship.t_student,
        "friendship.welch_F": friendship.welch_F, "friendship.welch_p": friendship.welch_p,
        "friendship.mean_friends": friendship.mean_in_group,
        "friendship.mean_others": friendship.mean_out_group,
    })
    for tasks, trend in results.trends.items():
        for row in trend.itertuples():
            ours[f"ptrend.{tasks}.teams_1_{row.n_subjects}.F"] = row.F
            ours[f"ptrend.{tasks}.teams_1_{row.n_subjects}.p"] = row.p
    from scipy import stats as scipy_stats

    for prefix, (df_effect, df_error) in UNPRINTED_DATA_TESTS.items():
        # Only the p that the printed F and df imply can be computed.
        printed_F = PAPER_NUMBERS[f"{prefix}.F"].value
        ours[f"{prefix}.F"] = None
        ours[f"{prefix}.p"] = float(scipy_stats.f.sf(printed_F, df_effect, df_error))
        if f"{prefix}.np2" in PAPER_NUMBERS:
            ours[f"{prefix}.np2"] = None
    return {key: (None if value is None else (int(value) if isinstance(value, (int, np.integer))
                                               else float(value)))
            for key, value in ours.items()}


def _fmt(value: float, decimals: int = 4) -> str:
    return f"{value:.{decimals}f}"


def _rounding_note(number: PaperNumber, wide: pd.DataFrame, statistic: str) -> str:
    low, high = stats.rounding_range(wide, lambda scores: stats.rm_anova_sums(scores)[statistic])
    if not _interval_meets_printed(low, high, number):
        return ""
    return (f"Within the rounding of the data: Tables S1/S3 print the scores to 4 decimals, and "
            f"tables that round to them give {statistic} from {_fmt(low, 5)} to {_fmt(high, 5)}, "
            f"which includes the printed {number.printed}; the paper computed from unrounded scores, "
            f"so this digit is not determined by the printed data.")


def _explain_rm_statistic(entry: Entry, number: PaperNumber, wide: pd.DataFrame,
                          anova: stats.RmAnova, statistic: str) -> str:
    notes = []
    if statistic in ("np2", "ng2"):
        if statistic == "np2" and matches_printed(anova.ng2, number):
            notes.append(f"The paper labels this eta_p^2 (partial eta squared), but the printed value is "
                         f"generalised eta squared, ng2 = {_fmt(anova.ng2)}; partial eta squared "
                         f"(SS_effect / (SS_effect + SS_error)) is {_fmt(anova.np2)}.")
        return " ".join(notes)
    if entry.ours is not None and not matches_printed(entry.ours, number):
        double = round_half_up(float(round_half_up(entry.ours, number.decimals + 1)), number.decimals)
        if double == Decimal(number.printed):
            notes.append(f"Double rounding: {_fmt(entry.ours, 6)} rounds to {round_half_up(entry.ours, number.decimals + 1)}"
                         f" and that, again, to the printed {number.printed}; correctly rounded it is "
                         f"{round_half_up(entry.ours, number.decimals)}.")
        else:
            notes.append(_rounding_note(number, wide, statistic))
    return " ".join(note for note in notes if note)


def _explain_df(entry: Entry, number: PaperNumber, results: Results) -> str:
    """Notes for printed degrees of freedom that differ from the test's."""
    key = entry.key
    if key == "table_s2.text2.df_error":
        anova = results.anova["table_s2"]
        between_F = anova.ms_effect / anova.ms_within_groups
        from scipy import stats as scipy_stats

        between_p = float(scipy_stats.f.sf(between_F, anova.df_effect, anova.df_within_groups))
        printed_F = PAPER_NUMBERS["table_s2.text2.F"]
        implied_p = float(scipy_stats.f.sf(printed_F.value, 3, 60))
        if not matches_printed(between_F, printed_F):
            return (f"Misprinted df: F(3, 60) is printed for the repeated-measures test of 16 teams, whose "
                    f"df are (3, 45). 60 is the within-groups df of a between-subjects one-way ANOVA "
                    f"(64 scores - 4 tasks), which gives F = {_fmt(between_F)}, p = {_fmt(between_p)}, "
                    f"not the printed values; and F = {printed_F.printed} on (3, 60) df would give "
                    f"p = {_fmt(implied_p)}, not the printed .0995, which is the (3, 45) test's.")
    if key == "a_vs_b.df_error":
        between = results.a_vs_b_between
        printed_F = PAPER_NUMBERS["a_vs_b.F"]
        if not matches_printed(between.F, printed_F):
            return (f"Misprinted df: (1, 30) is the df of a between-groups one-way ANOVA on the 32 scores, "
                    f"which gives F = {_fmt(between.F)}, p = {_fmt(between.p)}; the printed F and p are "
                    f"those of the repeated-measures (paired) test over the 16 teams, df (1, 15), the same "
                    f"test as a paired t-test, t(15) = {_fmt(results.a_vs_b_paired_t)} (t^2 = F).")
    if key == "friendship.df_error":
        from scipy import stats as scipy_stats

        friendship = results.friendship
        p_at_15 = float(scipy_stats.f.sf(friendship.F, 1, 15))
        if matches_printed(friendship.p, PAPER_NUMBERS["friendship.p"]) and not matches_printed(
                p_at_15, PAPER_NUMBERS["friendship.p"]):
            return (f"Misprinted df: groups of {friendship.n_in_group} and {friendship.n_out_group} teams give "
                    f"df (1, {friendship.df_error}); the printed p = .8945 is the (1, 14) test's (the same F "
                    f"on (1, 15) df gives p = {_fmt(p_at_15)}); 15 is n - 1.")
    return ""


def _anova_table_notes(entry: Entry, number: PaperNumber, entries: dict[str, Entry],
                       results: Results) -> list[str]:
    table = entry.key.split(".")[0]
    anova, wide = results.anova[table], results.tables[ANOVA_TABLES[table][0]]
    statistic = entry.key.split(".")[-1]
    notes = []
    if statistic.startswith("df_"):
        if not entry.match:
            notes.append(_explain_df(entry, number, results))
    elif statistic in RM_STATISTICS:
        if not entry.match or statistic == "ng2":
            notes.append(_explain_rm_statistic(entry, number, wide, anova, statistic))
        if statistic == "ng2" and entry.match:
            notes.append("The paper prints it as eta_p^2 (see the np2 entry).")
        if statistic == "ms_within_groups" or statistic == "ss_within_groups":
            notes.append("'Within groups' is the residual of a between-subjects one-way ANOVA "
                         "(total minus tasks, df 60), not a row of the repeated-measures test.")
    return notes


def _greenhouse_geisser_notes(entry: Entry, number: PaperNumber | None,
                              entries: dict[str, Entry], results: Results) -> list[str]:
    anova = results.anova[entry.key.split(".")[0]]
    return [f"Greenhouse-Geisser corrected p (epsilon = {_fmt(anova.epsilon_gg)}); the paper "
            f"reports only the uncorrected p = {_fmt(anova.p)}. "
            + (f"Corrected, the effect is not significant at the paper's alpha = {PAPER_ALPHA}."
               if anova.p_gg >= PAPER_ALPHA > anova.p else "")]


def _posthoc_notes(entry: Entry, number: PaperNumber | None, entries: dict[str, Entry],
                   results: Results) -> list[str]:
    _, pair, statistic = entry.key.split(".")
    uncorrected, corrected = entries[f"posthoc.{pair}.p"], entries[f"posthoc.{pair}.p_bonferroni"]
    printed = PAPER_NUMBERS.get(f"posthoc.{pair}.p")
    notes = []
    if statistic == "p" and printed is not None:
        if uncorrected.match:
            notes.append(f"Uncorrected p. Sec. V-A says the post-hoc tests used Bonferroni "
                         f"correction, but the printed p is the uncorrected one; corrected "
                         f"over the six pairs it is {_fmt(corrected.ours)}.")
        elif matches_printed(corrected.ours, printed):
            notes.append("The printed p is the Bonferroni-corrected one (see p_bonferroni).")
    if statistic == "p_bonferroni" and printed is not None:
        notes.append("Not printed by the paper: it prints the uncorrected p "
                     f"({printed.printed}) although it names Bonferroni correction.")
    if statistic == "t" and printed is None:
        notes.append("Not printed by the paper.")
    return notes


def _a_vs_b_notes(entry: Entry, number: PaperNumber, entries: dict[str, Entry],
                  results: Results) -> list[str]:
    statistic = entry.key.split(".")[-1]
    # From the results' own tables, so simulated tables (awac study) are explained by their data.
    wide = pd.concat([results.tables["table_s1"]["A"], results.tables["table_s3"]["B"]], axis=1)
    if statistic.startswith("df_") and not entry.match:
        return [_explain_df(entry, number, results)]
    if statistic in ("np2", "ng2"):
        return [_explain_rm_statistic(entry, number, wide, results.a_vs_b, statistic)]
    if not entry.match:
        return [_rounding_note(number, wide, statistic)]
    return []


def _friendship_notes(entry: Entry, number: PaperNumber, entries: dict[str, Entry],
                      results: Results) -> list[str]:
    friendship = results.friendship
    statistic = entry.key.split(".")[-1]
    notes = []
    if statistic.startswith("df_") and not entry.match:
        notes.append(_explain_df(entry, number, results))
    if statistic == "np2" and not entry.match and matches_printed(friendship.eta, number):
        notes.append(f"The printed 'eta_p^2 = 0.036' is eta, the square root of eta squared "
                     f"(sqrt({_fmt(friendship.eta_squared)}) = {_fmt(friendship.eta)}); eta "
                     f"squared itself is {_fmt(friendship.eta_squared)}.")
    if statistic == "eta" and entry.match:
        notes.append("Printed as 'eta_p^2 = 0.036' (see friendship.np2).")
    if statistic == "F" and entry.match:
        welch_matches = matches_printed(friendship.welch_F, number)
        notes.append(
            f"The test is the classic one-way between-groups ANOVA of Task A scores (equal variances "
            f"pooled), which is Student's t-test squared (t({friendship.df_error}) = "
            f"{_fmt(friendship.t_student)}); Welch's ANOVA gives F = {_fmt(friendship.welch_F)}, "
            f"p = {_fmt(friendship.welch_p)}, which "
            + ("also matches." if welch_matches else "does not match the paper."))
    return notes


def _unprinted_data_notes(entry: Entry, number: PaperNumber, entries: dict[str, Entry],
                          results: Results) -> list[str]:
    test = entry.key.split(".")[0]
    if entry.ours is None:
        return ["Not reproducible: the paper does not print the data of this test."]
    if entry.key.split(".")[-1] != "p":
        return []
    df_effect, df_error = UNPRINTED_DATA_TESTS[test]
    F = PAPER_NUMBERS[f"{test}.F"].printed
    if entry.match:
        return [f"Ours is the p that the printed F({df_effect}, {df_error}) = {F} implies; "
                f"consistent. The data are not printed, so F itself cannot be recomputed."]
    return [f"Inconsistent in the paper: the printed F({df_effect}, {df_error}) = {F} "
            f"implies p = {_fmt(entry.ours)}, not the printed {number.printed}. The data "
            f"are not printed, so neither number can be recomputed."]


@dataclass(frozen=True)
class NoteRule:
    """Entries whose key matches ``pattern`` (fnmatch) get ``note``: a fixed
    text, or what ``note(entry, paper number, entries, results)`` explains.
    With ``printed``, only entries of a number the paper prints."""

    pattern: str
    note: str | Callable[[Entry, PaperNumber | None, dict[str, Entry], Results], list[str]]
    printed: bool = False


# The first rule that matches a key gives its note; a key no rule matches has none.
NOTE_RULES: tuple[NoteRule, ...] = (
    *(NoteRule(f"{table}.*", _anova_table_notes, printed=True) for table in ANOVA_TABLES),
    *(NoteRule(f"{table}.p_gg", _greenhouse_geisser_notes) for table in ANOVA_TABLES),
    NoteRule("posthoc.*", _posthoc_notes),
    NoteRule("a_vs_b.*", _a_vs_b_notes, printed=True),
    NoteRule("friendship.*", _friendship_notes, printed=True),
    NoteRule("ptrend.*", "The paper plots this in Fig. S4 but prints no value."),
    *(NoteRule(f"{test}.*", _unprinted_data_notes, printed=True) for test in UNPRINTED_DATA_TESTS),
    NoteRule("a_vs_b.t", "Paired t-test of A minus B; t^2 equals the rm-ANOVA F."),
)


def _note(entry: Entry, entries: dict[str, Entry], results: Results) -> str:
    """The entry's note: checked explanations of a mismatch, and the facts a
    reader needs beside a match (NOTE_RULES)."""
    number = PAPER_NUMBERS.get(entry.key)
    for rule in NOTE_RULES:
        if fnmatchcase(entry.key, rule.pattern) and (number is not None or not rule.printed):
            notes = [rule.note] if isinstance(rule.note, str) else rule.note(entry, number, entries,
                                                                             results)
            return " ".join(note.strip() for note in notes if note and note.strip())
    return ""


def compare(results: Results | None = None) -> dict[str, Entry]:
    """One entry per statistic, in a stable order: ours, then paper-only keys."""
    results = results or compute()
    ours = _our_values(results)
    keys = list(ours) + [key for key in PAPER_NUMBERS if key not in ours]
    entries: dict[str, Entry] = {}
    for key in keys:
        value = ours.get(key)
        entry = Entry(key=key, ours=value)
        number = PAPER_NUMBERS.get(key)
        if number is not None:
            entry.paper, entry.printed, entry.location = number.value, number.printed, number.location
            if value is not None:
                entry.match = matches_printed(value, number)
        entries[key] = entry
    for entry in entries.values():
        entry.note = _note(entry, entries, results)
    return entries


def findings(results: Results, entries: dict[str, Entry]) -> list[str]:
    """The conclusions a reader of report.md needs, each computed here."""
    lines = []
    printed = [entry for entry in entries.values() if entry.paper is not None]
    compared = [entry for entry in printed if entry.match is not None]
    matched = [entry for entry in compared if entry.match]
    lines.append(f"{len(matched)} of the {len(compared)} printed numbers that can be checked (recomputed "
                 f"from Tables S1/S3, or a p from its printed F and df) match at the paper's rounding; {len(compared) - len(matched)} do not, each "
                 f"explained below; {len(printed) - len(compared)} printed numbers need data the paper "
                 f"does not print.")
    for result_table, (_, tasks) in ANOVA_TABLES.items():
        anova = results.anova[result_table]
        lines.append(f"Tasks {', '.join(tasks)}: F({anova.df_effect}, {anova.df_error}) = {_fmt(anova.F)}, "
                     f"p = {_fmt(anova.p)}, generalised eta^2 = {_fmt(anova.ng2)} (partial "
                     f"{_fmt(anova.np2)}); Greenhouse-Geisser p = {_fmt(anova.p_gg)}"
                     + (" - significant at alpha = .10 only without the sphericity correction."
                        if anova.p < PAPER_ALPHA <= anova.p_gg else "."))
    adfh = results.posthoc["ADFH"]
    significant = adfh[adfh.p < PAPER_ALPHA]
    significant_corrected = adfh[adfh.p_bonferroni < PAPER_ALPHA]
    lines.append(
        "Post-hoc tests: the paper says Bonferroni but prints uncorrected p. Uncorrected, "
        f"{len(significant)} of the 6 A/D/F/H pairs are below alpha = .10 "
        f"({', '.join(f'{r.a}-{r.b}' for r in significant.itertuples()) or 'none'}); "
        f"Bonferroni-corrected, {len(significant_corrected)} "
        f"(smallest corrected p = {_fmt(adfh.p_bonferroni.min())})."
        + "".join(f" The paper does not print {row.a}-{row.b} (t({row.df}) = {_fmt(row.t)}, p = {_fmt(row.p)})."
                  for row in adfh.itertuples() if f"posthoc.{row.a}_{row.b}.p" not in PAPER_NUMBERS))
    friendship = results.friendship
    lines.append(f"Friendship (Task A, Teams {', '.join(map(str, FRIEND_TEAMS))} vs the other "
                 f"{friendship.n_out_group}): a classic one-way between-groups ANOVA, F(1, "
                 f"{friendship.df_error}) = {_fmt(friendship.F)}, p = {_fmt(friendship.p)}; the paper's "
                 f"'eta_p^2 = 0.036' is eta, not eta squared ({_fmt(friendship.eta_squared)}).")
    for tasks, trend in results.trends.items():
        p_values = trend.p.to_numpy()
        monotone = bool(np.all(np.diff(p_values) < 0))
        lines.append(f"p-value trend, Tasks {', '.join(tasks)}: "
                     + ", ".join(f"teams 1-{row.n_subjects}: p = {_fmt(row.p)}" for row in trend.itertuples())
                     + (" - decreasing as teams are added, as the paper says."
                        if monotone else " - not monotone, so the paper's 'the p-value decreased as more "
                                         "teams were included' holds for this task group only in part."))
    return lines


def entries_json(entries: dict[str, Entry]) -> dict[str, dict]:
    def clean(value):
        return None if value is None or (isinstance(value, float) and not math.isfinite(value)) else value

    return {key: {name: clean(value) for name, value in entry.to_json().items()}
            for key, entry in entries.items()}


