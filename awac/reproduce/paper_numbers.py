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
"""

from __future__ import annotations

from dataclasses import dataclass

from awac.reproduce.paper_data import printed_summary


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
    numbers: list[PaperNumber] = []

    def add(key: str, printed: str, location: str) -> None:
        numbers.append(PaperNumber(key, printed, location))

    # Tables S1 and S3: the Mean and S.D. rows under the scores.
    for table, rows in printed_summary().items():
        label = "Table S1" if table == "table_s1" else "Table S3"
        for row, by_task in rows.items():
            for task, printed in by_task.items():
                add(f"{table}.{row}.{task}", printed,
                    f"{label}, row '{'Mean' if row == 'mean' else 'S.D.'}', Task {task}")

    # Table S2: rmANOVA, Tasks A, D, F, H.
    s2 = "Table S2, row '{row}', column '{column}'"
    for row, stats in (("Between groups", (("df_effect", "3", "DF"), ("ss_effect", "0.103", "Sum of Square"),
                                           ("ms_effect", "0.034", "Mean Square"), ("F", "2.214", "F Statistic"),
                                           ("p", "0.0995", "p-value"))),
                       ("Within groups", (("df_within_groups", "60", "DF"),
                                          ("ss_within_groups", "1.161", "Sum of Square"),
                                          ("ms_within_groups", "0.019", "Mean Square"))),
                       ("Error", (("df_error", "45", "DF"), ("ss_error", "0.6955", "Sum of Square"),
                                  ("ms_error", "0.016", "Mean Square")))):
        for key, printed, column in stats:
            add(f"table_s2.{key}", printed, s2.format(row=row, column=column))
    add("table_s2.ng2", ".0813", "Sec. V-A and V-B text, printed as 'eta_p^2 = .0813'")
    add("table_s2.np2", ".0813", "Sec. V-A and V-B text, printed as 'eta_p^2 = .0813'")
    text1 = "Sec. V-A text, '(F(3, 45) = 2.2134, p = .0995, eta_p^2 = .0813) with mean scores ...'"
    for key, printed in (("df_effect", "3"), ("df_error", "45"), ("F", "2.2134"), ("p", ".0995"),
                         ("mean.A", "0.9564"), ("mean.D", "0.9645"), ("mean.F", "1.0483"),
                         ("mean.H", "1.0303")):
        add(f"table_s2.text1.{key}", printed, text1)
    text2 = "Sec. V-B text, '(F(3, 60) = 2.2139, p = .0995, eta_p^2 = .0813). The mean of Task A ...'"
    for key, printed in (("df_effect", "3"), ("df_error", "60"), ("F", "2.2139"), ("p", ".0995"),
                         ("mean.A", "0.9564"), ("mean.D", "0.9645"), ("mean.F", "1.048"),
                         ("mean.H", "1.03")):
        add(f"table_s2.text2.{key}", printed, text2)

    # Table S4: rmANOVA, Tasks B, C, E, G.
    s4 = "Table S4, row '{row}', column '{column}'"
    for row, stats in (("Between groups", (("df_effect", "3", "DF"), ("ss_effect", "0.1092", "Sum of Square"),
                                           ("ms_effect", "0.0364", "Mean Square"), ("F", "2.3588", "F Statistic"),
                                           ("p", "0.0842", "p-value"))),
                       ("Within groups", (("df_within_groups", "60", "DF"),
                                          ("ss_within_groups", "1.1596", "Sum of Square"),
                                          ("ms_within_groups", "0.0193", "Mean Square"))),
                       ("Error", (("df_error", "45", "DF"), ("ss_error", "0.6946", "Sum of Square"),
                                  ("ms_error", "0.0154", "Mean Square")))):
        for key, printed, column in stats:
            add(f"table_s4.{key}", printed, s4.format(row=row, column=column))
    add("table_s4.ng2", ".0861", "Sec. V-B text, printed as 'eta_p^2 = .0861'")
    add("table_s4.np2", ".0861", "Sec. V-B text, printed as 'eta_p^2 = .0861'")
    text_s4 = "Sec. V-B text, '(F(3, 45) = 2.3585, p = .0842, eta_p^2 = .0861) with Task B having a mean of ...'"
    for key, printed in (("df_effect", "3"), ("df_error", "45"), ("F", "2.3585"), ("p", ".0842"),
                         ("mean.B", "1.0275"), ("mean.C", "0.9316"), ("mean.E", "1.0046"),
                         ("mean.G", "1.037")):
        add(f"table_s4.text.{key}", printed, text_s4)

    # Post-hoc paired t-tests, Sec. V-A (the paper prints five of the six A/D/F/H pairs, none of B/C/E/G).
    for pair, t, p in (("A_F", "-1.8182", ".0891"), ("D_H", "-2.1536", ".0479"), ("A_D", "-0.1713", ".8663"),
                       ("D_F", "-1.6795", ".1138"), ("F_H", "0.4053", ".6909")):
        where = f"Sec. V-A text, Task {pair[0]} vs {pair[2]}: 'T(15) = {t}, p = {p}'"
        add(f"posthoc.{pair}.df", "15", where)
        add(f"posthoc.{pair}.t", t, where)
        add(f"posthoc.{pair}.p", p, where)

    # Task A versus Task B, Sec. V-B.
    where = "Sec. V-B text, Task A vs B: 'F(1, 30) = 1.5959, p = .2258, eta_p^2 = .0640'"
    for key, printed in (("df_effect", "1"), ("df_error", "30"), ("F", "1.5959"), ("p", ".2258"),
                         ("ng2", ".0640"), ("np2", ".0640")):
        add(f"a_vs_b.{key}", printed, where)

    # Friendship, Sec. V-D: Task A, Teams 1, 7, 8, 9, 10 against the rest.
    where = "Sec. V-D text, Group A vs B in Task A: 'F(1, 15) = 0.0182, p = .8945, eta_p^2 = 0.036'"
    for key, printed in (("df_effect", "1"), ("df_error", "15"), ("F", "0.0182"), ("p", ".8945"),
                         ("np2", "0.036"), ("eta", "0.036")):
        add(f"friendship.{key}", printed, where)

    # Printed statistics whose data the paper does not print: only their
    # internal consistency (p from the printed F and df) can be checked.
    where = "Sec. V-A text, 2nd set of Tasks A/D/F/H: 'F(3, 45) = 2.5976, p = .0639, eta_p^2 = .0931'"
    for key, printed in (("F", "2.5976"), ("p", ".0639"), ("np2", ".0931")):
        add(f"set2.{key}", printed, where)
    where = "Sec. V-C text, subjective questionnaires: 'F(7, 255) = 1.7411, p = .3474'"
    for key, printed in (("F", "1.7411"), ("p", ".3474")):
        add(f"questionnaires.{key}", printed, where)
    return numbers


PAPER_NUMBERS: dict[str, PaperNumber] = {number.key: number for number in _numbers()}
