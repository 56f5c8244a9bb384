"""The paper's figures as PNG files, from plain data.

Every function takes numbers (a wide DataFrame, a dict, a list of rows) and a
path, draws one figure and writes it; none reads an artifact, so ``awac
demo`` and ``awac study`` can call them on their own results. Figures are
built on :class:`matplotlib.figure.Figure` with the Agg canvas rather than
through ``pyplot``: no global figure state, no GUI backend, safe to call from
any process.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mocas_tools.errors import InputError

DPI = 120
TRANSITION_COLUMNS = ("operator", "step", "isa", "team_performance", "cameras", "predicted_cwl")
# Fig. 8: the scales of the ISA rating and the APM's expected level.
ISA_LIMITS = (-2.4, 2.4)
PREDICTED_CWL_LIMITS = (-0.1, 2.1)


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path | str) -> Path:
    path = Path(path)
    figure.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path


def plot_yerkes_dodson(path: Path | str, optimum: float = 0.0, width: float = 1.0) -> Path:
    """Fig. S1: the inverted U of performance against cognitive workload."""
    figure = _new_figure(6.0, 3.6)
    axes = figure.add_subplot()
    workload = np.linspace(optimum - 3 * width, optimum + 3 * width, 301)
    performance = np.exp(-0.5 * ((workload - optimum) / width) ** 2)
    axes.plot(workload, performance, color="black", linewidth=2)
    axes.axvline(optimum, color="grey", linestyle="--", linewidth=1)
    axes.annotate("optimal CWL", (optimum, 1.0), xytext=(optimum + 0.35 * width, 1.02), fontsize=9)
    for x, text in ((optimum - 2 * width, "under-load:\nboredom, low arousal"),
                    (optimum + 2 * width, "overload:\nstress, anxiety")):
        axes.text(x, 0.35, text, ha="center", fontsize=9)
    axes.set_xticks([optimum - 2.5 * width, optimum, optimum + 2.5 * width], ["low", "medium", "high"])
    axes.set_ylim(0, 1.15)
    axes.set_yticks([])
    axes.set_xlabel("cognitive workload (CWL)")
    axes.set_ylabel("performance")
    axes.set_title("Yerkes-Dodson law (Fig. S1)")
    return _save(figure, path)


# Box plots: the median is the box's line, the mean a diamond, each team a dot.
MEDIAN_STYLE = {"color": "tab:orange", "linewidth": 1.5}
MEAN_STYLE = {"marker": "D", "color": "tab:red", "s": 30, "zorder": 3}
POINT_STYLE = {"s": 14, "alpha": 0.6, "color": "tab:blue"}


def _boxes_with_key(axes, values: Sequence[np.ndarray], positions: np.ndarray,
                    point_offsets: np.ndarray | None = None) -> None:
    """Boxes (median line), the teams as points and the means as diamonds, with a key."""
    from matplotlib.lines import Line2D

    axes.boxplot(values, positions=positions, widths=0.5, showfliers=False, medianprops=MEDIAN_STYLE)
    for position, column_values in zip(positions, values):
        offsets = np.zeros(len(column_values)) if point_offsets is None else point_offsets[:len(column_values)]
        axes.scatter(position + offsets, column_values, **POINT_STYLE)
        axes.scatter([position], [np.mean(column_values)], **MEAN_STYLE)
    handles = [Line2D([], [], **MEDIAN_STYLE, label="median"),
               Line2D([], [], linestyle="none", marker="D", color=MEAN_STYLE["color"], label="mean"),
               Line2D([], [], linestyle="none", marker="o", color=POINT_STYLE["color"],
                      alpha=POINT_STYLE["alpha"], label="team"),
               Line2D([], [], color="black", linewidth=1, label="box: quartiles; whiskers: furthest within 1.5 IQR")]
    # Outside the axes, so the key never covers a team.
    axes.figure.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=2)


def plot_task_boxplots(wide: pd.DataFrame, path: Path | str, title: str,
                       ylabel: str = "normalised team performance") -> Path:
    """Fig. 7a / S5 / S6: one box per task (column), teams as points, means as diamonds."""
    if wide.empty:
        raise InputError(f"no scores to plot for '{title}'")
    figure = _new_figure(1.6 + 1.3 * wide.shape[1], 4.0)
    axes = figure.add_subplot()
    columns = [str(column) for column in wide.columns]
    values = [wide[column].to_numpy(dtype=float) for column in wide.columns]
    positions = np.arange(1, len(columns) + 1)
    # A fixed-seed jitter: the same figure every run.
    jitter = np.random.default_rng(0).uniform(-0.12, 0.12, size=len(wide))
    _boxes_with_key(axes, values, positions, jitter)
    axes.set_xticks(positions, [f"Task {column}" for column in columns])
    axes.set_ylabel(ylabel)
    axes.set_title(title)
    axes.grid(axis="y", alpha=0.3)
    return _save(figure, path)


def plot_p_value_trend(trends: Mapping[str, pd.DataFrame], path: Path | str,
                       alpha: float = 0.10) -> Path:
    """Fig. S4: rm-ANOVA p against the number of teams included, one line per task group.

    ``trends`` maps a label (e.g. ``"A, D, F, H"``) to a frame with columns
    ``n_subjects`` and ``p`` (:func:`awac.reproduce.stats.p_value_trend`).
    """
    if not trends:
        raise InputError("no p-value trend to plot")
    figure = _new_figure(6.0, 3.8)
    axes = figure.add_subplot()
    for label, trend in trends.items():
        axes.plot(trend["n_subjects"], trend["p"], marker="o", label=f"Tasks {label}")
    axes.axhline(alpha, color="tab:red", linestyle="--", linewidth=1, label=f"alpha = {alpha:g}")
    axes.axhline(0.05, color="grey", linestyle=":", linewidth=1, label="alpha = 0.05")
    counts = sorted({int(n) for trend in trends.values() for n in trend["n_subjects"]})
    axes.set_xticks(counts, [f"1-{n}" for n in counts])
    axes.set_xlabel("teams included")
    axes.set_ylabel("rmANOVA p-value")
    axes.set_ylim(0, max(1.0, max(float(trend["p"].max()) for trend in trends.values())) * 1.02)
    axes.set_title("p-value against the number of teams (Fig. S4)")
    axes.legend(fontsize=8)
    axes.grid(alpha=0.3)
    return _save(figure, path)


def plot_group_comparison(scores: Sequence[float], in_group: Sequence[bool], path: Path | str,
                          labels: tuple[str, str] = ("Group A", "Group B"), title: str = "") -> Path:
    """Fig. S8: one score column split into two groups, as two boxes."""
    scores = np.asarray(scores, dtype=float)
    mask = np.asarray(in_group, dtype=bool)
    frame = pd.DataFrame({labels[0]: pd.Series(scores[mask]), labels[1]: pd.Series(scores[~mask])})
    figure = _new_figure(4.5, 4.0)
    axes = figure.add_subplot()
    _boxes_with_key(axes, [frame[column].dropna().to_numpy() for column in frame.columns],
                    np.array([1, 2]))
    axes.set_xticks([1, 2], [f"{labels[0]} (n={mask.sum()})", f"{labels[1]} (n={(~mask).sum()})"])
    axes.set_ylabel("normalised team performance")
    axes.set_title(title)
    axes.grid(axis="y", alpha=0.3)
    return _save(figure, path)


def plot_hpm_curves(sources: Mapping[str, Mapping[str, Any]], path: Path | str) -> Path:
    """The fitted HPM: one Yerkes-Dodson curve per CWL source.

    ``sources`` is the ``sources`` object of an hpm.json (docs/interfaces.md):
    source name -> ``mu``, ``sigma``, ``A``, ``cwl_range``, ``cwl_per_camera``
    and, optionally, ``mu_ci``. The curve is evaluated by hpm_fit's own model,
    so the figure shows exactly the function the allocator uses.
    """
    from hpm_fit.model import SourceModel

    if not sources:
        raise InputError("hpm: no sources to plot")
    units = {"objective": "objective CWL (APM expected level, 0-2)",
             "subjective": "subjective CWL (ISA rating, -2..2)"}
    figure = _new_figure(4.2 * len(sources), 3.6)
    for index, (name, parameters) in enumerate(sources.items(), start=1):
        model = SourceModel.from_dict(dict(parameters), where=f"hpm source {name}")
        low, high = model.cwl_range
        margin = max(0.25 * (high - low), model.sigma)
        grid = np.linspace(min(low, model.mu) - margin, max(high, model.mu) + margin, 301)
        axes = figure.add_subplot(1, len(sources), index)
        axes.plot(grid, model.performance(grid), color="black", linewidth=2)
        axes.axvspan(low, high, color="tab:blue", alpha=0.08, label="CWL range of the data")
        axes.axvline(model.mu, color="tab:red", linestyle="--", linewidth=1, label=f"mu = {model.mu:.2f}")
        if model.mu_ci is not None:
            axes.axvspan(*model.mu_ci, color="tab:red", alpha=0.15, label="mu interval")
        axes.set_xlabel(units.get(name, f"{name} CWL"))
        axes.set_ylabel("P(S)")
        if model.degenerate:
            from hpm_fit.degenerate import reason_codes

            axes.set_title(f"{name}: sigma = {model.sigma:.2f}, A = {model.A:.2f}\n"
                           f"DEGENERATE: {reason_codes(model.degenerate_reasons)}", color="tab:red",
                           fontsize=9)
        else:
            axes.set_title(f"{name}: sigma = {model.sigma:.2f}, A = {model.A:.2f}")
        axes.legend(fontsize=7)
        axes.grid(alpha=0.3)
    return _save(figure, path)


def check_transitions(transitions: pd.DataFrame | Sequence[Mapping[str, Any]],
                      where: str = "transitions") -> pd.DataFrame:
    """The rows as a DataFrame with the columns Fig. 8 needs, or InputError."""
    frame = pd.DataFrame(transitions) if not isinstance(transitions, pd.DataFrame) else transitions.copy()
    missing = [column for column in TRANSITION_COLUMNS if column not in frame.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {', '.join(missing)} "
                         f"(need {', '.join(TRANSITION_COLUMNS)}, optional 'set')")
    if frame.empty:
        raise InputError(f"{where}: no rows")
    numeric = [column for column in TRANSITION_COLUMNS if column != "operator"] + (
        ["set"] if "set" in frame.columns else [])
    for column in numeric:
        converted = pd.to_numeric(frame[column], errors="coerce")
        if converted.isna().any():
            raise InputError(f"{where}: column '{column}' has missing or non-numeric values")
        frame[column] = converted
    frame["operator"] = frame["operator"].astype(str)
    return frame


# Fig. 8's operators: one colour, marker and line style each, so equal values
# of two operators stay visible.
OPERATOR_STYLES = (("tab:purple", "o", "-"), ("tab:orange", "s", "--"), ("tab:cyan", "^", "-."),
                   ("tab:brown", "v", ":"))


def plot_allocation_transitions(transitions: pd.DataFrame | Sequence[Mapping[str, Any]],
                                path: Path | str) -> Path:
    """Fig. 8: ISA, cameras, predicted CWL (one line per operator) and team
    performance over the decision steps, each quantity on its own panel.

    ``transitions`` has one row per operator and decision step with the
    columns ``operator``, ``step``, ``isa``, ``team_performance``,
    ``cameras``, ``predicted_cwl`` and optionally ``set`` (1..3; set
    boundaries are drawn as dashed lines). Cameras are grouped bars, one per
    operator and step, so two operators holding the same count stay visible;
    the lines of the other quantities are dodged sideways by operator.
    """
    frame = check_transitions(transitions)
    operators = list(dict.fromkeys(frame["operator"]))
    steps = sorted(int(step) for step in frame["step"].unique())
    panels = [("isa", "ISA score"), ("cameras", "cameras allocated"),
              ("predicted_cwl", "predicted CWL"), ("team_performance", "team performance")]
    figure = _new_figure(7.0, 1.9 * len(panels) + 0.6)
    axes_list = figure.subplots(len(panels), 1, sharex=True)
    width = 0.8 / max(len(operators), 1)
    # The first step of each set after the first, where the panels draw a boundary.
    set_starts = []
    if "set" in frame.columns:
        ordered = frame.drop_duplicates("step").sort_values("step")
        set_starts = list(ordered["step"][ordered["set"].diff().fillna(0) != 0])
    for axes, (column, label) in zip(axes_list, panels):
        if column == "team_performance":
            team = frame.groupby("step")["team_performance"].first().sort_index()
            axes.plot(team.index, team.to_numpy(), color="tab:blue", marker="o", markersize=4,
                      label="team")
        else:
            for index, operator in enumerate(operators):
                rows = frame[frame["operator"] == operator].sort_values("step")
                colour, marker, linestyle = OPERATOR_STYLES[index % len(OPERATOR_STYLES)]
                offset = (index - (len(operators) - 1) / 2) * width
                if column == "cameras":
                    axes.bar(rows["step"] + offset, rows[column], width=width * 0.9, color=colour,
                             label=f"operator {operator}")
                else:
                    axes.plot(rows["step"] + offset * 0.25, rows[column], color=colour, marker=marker,
                              linestyle=linestyle, markersize=4, label=f"operator {operator}")
        if column in ("isa", "cameras"):
            axes.yaxis.get_major_locator().set_params(integer=True)
        if column == "isa":
            axes.set_ylim(*ISA_LIMITS)
        elif column == "cameras":
            axes.set_ylim(0, float(frame["cameras"].max()) + 0.5)
        elif column == "predicted_cwl":
            axes.set_ylim(*PREDICTED_CWL_LIMITS)
        axes.set_ylabel(label, fontsize=9)
        axes.grid(alpha=0.3)
        for step in set_starts:
            axes.axvline(step - 0.5, color="grey", linestyle="--", linewidth=1)
    # One key for the operators (line, marker and bar colour), outside the panels.
    handles, labels = axes_list[0].get_legend_handles_labels()
    figure.legend(handles, labels, fontsize=8, loc="outside upper center", ncols=len(operators))
    axes_list[-1].set_xticks(steps, [str(step) for step in steps])
    axes_list[-1].set_xlabel("decision step")
    return _save(figure, path)
