"""The paper's statistics, reusable on any table of the same layout.

Every function takes a *wide* table: a DataFrame with one row per subject
(the paper's teams, in the index) and one numeric column per condition (the
paper's tasks), as :func:`awac.reproduce.paper_data.load_table` returns and as
``awac study`` simulates. The tests themselves are pingouin's; this module
fixes which test and which columns, and returns plain numbers.

- :func:`rm_anova` - one-way repeated-measures ANOVA (Tables S2 and S4), with
  generalised and partial eta squared and the rows of a between-subjects
  one-way ANOVA that the paper's tables also print ("Within groups").
- :func:`pairwise_paired_tests` - every pair of columns, paired t-test, with
  uncorrected and Bonferroni p (the paper's post-hoc tests).
- :func:`p_value_trend` - the rm-ANOVA p as the first 4, 8, 12, ... subjects
  are included (the paper's Fig. S4).
- :func:`between_groups_anova` - one-way between-groups ANOVA of one column
  split into two groups (the paper's friendship test), with the Welch and
  Student alternatives beside it.
- :func:`rounding_range` - the range a statistic takes over all tables that
  round to the given one (how much a table printed to 4 decimals can move it).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError

SUBJECT = "subject"
CONDITION = "condition"
SCORE = "score"


def check_wide(wide: pd.DataFrame, name: str = "table", min_subjects: int = 2,
               min_conditions: int = 2) -> pd.DataFrame:
    """The table as float64, or InputError naming ``name`` and the problem."""
    if not isinstance(wide, pd.DataFrame):
        raise InputError(f"{name}: expected a DataFrame (subjects x conditions), got {type(wide).__name__}")
    if wide.shape[1] < min_conditions:
        raise InputError(f"{name}: {wide.shape[1]} condition column(s), need at least {min_conditions}")
    if wide.shape[0] < min_subjects:
        raise InputError(f"{name}: {wide.shape[0]} subject row(s), need at least {min_subjects}")
    if wide.columns.duplicated().any():
        raise InputError(f"{name}: duplicated condition columns {list(wide.columns[wide.columns.duplicated()])}")
    if wide.index.duplicated().any():
        raise InputError(f"{name}: duplicated subjects {list(wide.index[wide.index.duplicated()])}")
    try:
        values = wide.astype(np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name}: non-numeric scores ({err})") from err
    if not np.isfinite(values.to_numpy()).all():
        bad = values.columns[~np.isfinite(values.to_numpy()).all(axis=0)]
        raise InputError(f"{name}: missing or non-finite scores in column(s) {', '.join(map(str, bad))}")
    return values


def to_long(wide: pd.DataFrame) -> pd.DataFrame:
    """Columns ``subject``, ``condition`` (categorical, in column order), ``score``."""
    long = wide.rename_axis(index=SUBJECT, columns=CONDITION).stack().rename(SCORE).reset_index()
    long[CONDITION] = pd.Categorical(long[CONDITION].astype(str),
                                     categories=[str(column) for column in wide.columns], ordered=True)
    long[SUBJECT] = long[SUBJECT].astype(str)
    return long


@dataclass(frozen=True)
class RmAnova:
    """A one-way repeated-measures ANOVA and the related sums of squares.

    ``*_effect`` is the conditions' row, ``*_error`` the subjects x conditions
    residual the F is tested against, ``*_subjects`` the subjects' row.
    ``*_within_groups`` is the residual of a *between-subjects* one-way ANOVA
    on the same scores (total minus effect, df N - k): the paper's tables
    print it as "Within groups". ``ng2`` is generalised eta squared
    (effect / (effect + subjects + error)), ``np2`` partial eta squared
    (effect / (effect + error)); ``p_gg`` the Greenhouse-Geisser corrected p.
    """

    conditions: tuple[str, ...]
    n_subjects: int
    ss_effect: float
    df_effect: int
    ms_effect: float
    F: float
    p: float
    p_gg: float
    epsilon_gg: float
    ss_error: float
    df_error: int
    ms_error: float
    ss_subjects: float
    df_subjects: int
    ss_within_groups: float
    df_within_groups: int
    ms_within_groups: float
    ng2: float
    np2: float

    def to_dict(self) -> dict:
        values = asdict(self)
        values["conditions"] = list(self.conditions)
        return values


def rm_anova(wide: pd.DataFrame, name: str = "table") -> RmAnova:
    """One-way repeated-measures ANOVA of the columns of ``wide`` (pingouin)."""
    import pingouin as pg

    values = check_wide(wide, name)
    long = to_long(values)
    with warnings.catch_warnings():
        # pingouin warns when it cannot test sphericity (two conditions); the
        # GG epsilon is then 1 and p_gg = p, which is what we report.
        warnings.simplefilter("ignore")
        table = pg.rm_anova(data=long, dv=SCORE, within=CONDITION, subject=SUBJECT,
                            detailed=True, effsize="ng2", correction=True)
    effect, error = table.iloc[0], table.iloc[1]
    scores = values.to_numpy()
    ss_total = float(((scores - scores.mean()) ** 2).sum())
    ss_effect, ss_error = float(effect["SS"]), float(error["SS"])
    n_subjects, n_conditions = scores.shape
    df_within_groups = scores.size - n_conditions
    p_gg = float(effect["p_GG_corr"]) if "p_GG_corr" in table and pd.notna(effect["p_GG_corr"]) \
        else float(effect["p_unc"])
    epsilon = float(effect["eps"]) if "eps" in table and pd.notna(effect["eps"]) else 1.0
    return RmAnova(
        conditions=tuple(str(column) for column in values.columns),
        n_subjects=n_subjects,
        ss_effect=ss_effect, df_effect=int(effect["DF"]), ms_effect=float(effect["MS"]),
        F=float(effect["F"]), p=float(effect["p_unc"]), p_gg=p_gg, epsilon_gg=epsilon,
        ss_error=ss_error, df_error=int(error["DF"]), ms_error=float(error["MS"]),
        ss_subjects=ss_total - ss_effect - ss_error, df_subjects=n_subjects - 1,
        ss_within_groups=ss_total - ss_effect, df_within_groups=df_within_groups,
        ms_within_groups=(ss_total - ss_effect) / df_within_groups,
        ng2=float(effect["ng2"]), np2=ss_effect / (ss_effect + ss_error),
    )


def pairwise_paired_tests(wide: pd.DataFrame, name: str = "table") -> pd.DataFrame:
    """Paired t-tests between every pair of columns (pingouin's pairwise_tests).

    One row per pair ``(a, b)`` with ``a`` before ``b`` in column order:
    ``t`` (of a minus b), ``df``, ``p`` (uncorrected, two-sided),
    ``p_bonferroni`` (over all pairs of this table) and ``hedges``.
    """
    import pingouin as pg

    values = check_wide(wide, name)
    order = {str(column): position for position, column in enumerate(values.columns)}
    table = pg.pairwise_tests(data=to_long(values), dv=SCORE, within=CONDITION, subject=SUBJECT,
                              parametric=True, padjust="bonf", alternative="two-sided")
    rows = []
    for _, row in table.iterrows():
        first, second, sign = str(row["A"]), str(row["B"]), 1.0
        if order[first] > order[second]:
            first, second, sign = second, first, -1.0
        # With a single pair pingouin adds no corrected column: Bonferroni over one test is p itself.
        corrected = row["p_corr"] if "p_corr" in row.index else row["p_unc"]
        rows.append({"a": first, "b": second, "t": sign * float(row["T"]), "df": int(row["dof"]),
                     "p": float(row["p_unc"]), "p_bonferroni": float(corrected),
                     "hedges": sign * float(row["hedges"])})
    result = pd.DataFrame(rows)
    return result.sort_values(["a", "b"], key=lambda column: column.map(order)).reset_index(drop=True)


def p_value_trend(wide: pd.DataFrame, subject_counts: Sequence[int] | None = None,
                  name: str = "table") -> pd.DataFrame:
    """The rm-ANOVA F and p on the first n subjects (rows in table order), per n.

    ``subject_counts`` defaults to 4, 8, 12, ... up to all subjects (the
    paper's Teams 1-4, 1-8, 1-12, 1-16). Columns ``n_subjects``, ``F``, ``p``,
    ``ng2``.
    """
    values = check_wide(wide, name)
    total = len(values)
    if subject_counts is None:
        subject_counts = sorted({*range(4, total + 1, 4), total})
    rows = []
    for count in subject_counts:
        if not 2 <= count <= total:
            raise InputError(f"{name}: cannot take the first {count} subjects of {total} (need 2..{total})")
        result = rm_anova(values.iloc[:count], name=f"{name}, first {count} subjects")
        rows.append({"n_subjects": int(count), "F": result.F, "p": result.p, "ng2": result.ng2})
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class GroupComparison:
    """One score column, two groups of subjects: the one-way between-groups
    ANOVA (``F``, ``p``, ``eta_squared`` and its square root ``eta``), with the
    equivalent Student t-test and the Welch ANOVA that does not pool variances."""

    n_in_group: int
    n_out_group: int
    mean_in_group: float
    mean_out_group: float
    F: float
    df_effect: int
    df_error: int
    p: float
    eta_squared: float
    eta: float
    t_student: float
    p_student: float
    welch_F: float
    welch_df_error: float
    welch_p: float

    def to_dict(self) -> dict:
        return asdict(self)


def between_groups_anova(scores: pd.Series, in_group: pd.Series | Sequence[bool],
                         name: str = "scores") -> GroupComparison:
    """One-way between-groups ANOVA of ``scores`` split by the boolean ``in_group``."""
    import pingouin as pg
    from scipy import stats as scipy_stats

    values = pd.Series(scores, dtype=np.float64).reset_index(drop=True)
    mask = pd.Series(np.asarray(in_group, dtype=bool))
    if len(mask) != len(values):
        raise InputError(f"{name}: {len(values)} scores but {len(mask)} group flags")
    if not np.isfinite(values.to_numpy()).all():
        raise InputError(f"{name}: missing or non-finite scores")
    if mask.sum() < 2 or (~mask).sum() < 2:
        raise InputError(f"{name}: each group needs at least 2 subjects "
                         f"(got {int(mask.sum())} and {int((~mask).sum())})")
    frame = pd.DataFrame({SCORE: values, "group": np.where(mask, "in", "out")})
    with warnings.catch_warnings():
        # pingouin 0.7 calls a pandas method pandas 3.1 deprecates; harmless here.
        warnings.filterwarnings("ignore", message="The inplace keyword")
        classic = pg.anova(data=frame, dv=SCORE, between="group", detailed=True)
        welch = pg.welch_anova(data=frame, dv=SCORE, between="group")
    student = scipy_stats.ttest_ind(values[mask], values[~mask], equal_var=True)
    eta_squared = float(classic.loc[0, "np2"])  # one factor: partial = classic eta squared
    return GroupComparison(
        n_in_group=int(mask.sum()), n_out_group=int((~mask).sum()),
        mean_in_group=float(values[mask].mean()), mean_out_group=float(values[~mask].mean()),
        F=float(classic.loc[0, "F"]), df_effect=int(classic.loc[0, "DF"]),
        df_error=int(classic.loc[1, "DF"]), p=float(classic.loc[0, "p_unc"]),
        eta_squared=eta_squared, eta=math.sqrt(eta_squared),
        t_student=float(student.statistic), p_student=float(student.pvalue),
        welch_F=float(welch.loc[0, "F"]), welch_df_error=float(welch.loc[0, "ddof2"]),
        welch_p=float(welch.loc[0, "p_unc"]),
    )


def rm_anova_sums(scores: np.ndarray) -> dict[str, float]:
    """Closed-form one-way rm-ANOVA on a (subjects x conditions) array.

    The same numbers as :func:`rm_anova` (the tests check it), written out in
    numpy because :func:`rounding_range` evaluates it ~130 times per
    statistic, where a pingouin call each would cost far more (docs/study.md).
    """
    n_subjects, n_conditions = scores.shape
    grand = scores.mean()
    ss_total = float(((scores - grand) ** 2).sum())
    ss_effect = float(n_subjects * ((scores.mean(axis=0) - grand) ** 2).sum())
    ss_subjects = float(n_conditions * ((scores.mean(axis=1) - grand) ** 2).sum())
    ss_error = ss_total - ss_effect - ss_subjects
    df_effect, df_error = n_conditions - 1, (n_subjects - 1) * (n_conditions - 1)
    from scipy import stats as scipy_stats

    F = (ss_effect / df_effect) / (ss_error / df_error)
    return {
        "ss_effect": ss_effect, "ms_effect": ss_effect / df_effect, "F": F,
        "p": float(scipy_stats.f.sf(F, df_effect, df_error)),
        "ss_error": ss_error, "ms_error": ss_error / df_error,
        "ss_within_groups": ss_total - ss_effect,
        "ms_within_groups": (ss_total - ss_effect) / (scores.size - n_conditions),
        "ng2": ss_effect / ss_total, "np2": ss_effect / (ss_effect + ss_error),
    }


def rounding_range(wide: pd.DataFrame, statistic: Callable[[np.ndarray], float],
                   half_unit: float = 0.5e-4, step: float = 1e-7,
                   name: str = "table") -> tuple[float, float]:
    """The lowest and highest ``statistic`` over tables that round to ``wide``.

    A table printed to 4 decimals stands for every table whose cells lie
    within +-``half_unit`` of it. The statistic's gradient (central
    differences) gives, for each cell, the direction that raises it; the two
    corner tables ``wide -+ half_unit * sign(gradient)`` are then evaluated
    exactly. Both are tables that round to ``wide``, so every value between
    the two results is reached by some such table (the box is connected);
    to first order they are the extremes.
    """
    scores = check_wide(wide, name).to_numpy()
    gradient = np.zeros_like(scores)
    for index in np.ndindex(scores.shape):
        up, down = scores.copy(), scores.copy()
        up[index] += step
        down[index] -= step
        gradient[index] = (statistic(up) - statistic(down)) / (2 * step)
    direction = np.sign(gradient)
    low = statistic(scores - half_unit * direction)
    high = statistic(scores + half_unit * direction)
    return (min(low, high), max(low, high))
