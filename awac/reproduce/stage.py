"""The reproduce stage: the paper's statistics and figures from its own data
(and, given an HPM and transitions, this run's curves and Fig. 8) to
ROOT/reports/reproduce/ (or --out DIR). Its settings are `ReproduceSettings`;
``awac reproduce`` and ``awac.stages.reproduce`` are derived from them
(`mocas_tools.stage`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mocas_tools.settings import check_settings, setting
from mocas_tools.stage import Output, Stage

NAME = "reproduce"
# Bump when numbers.json's keys or meaning change. 2: the manifest's figures
# say whose data each shows ("data": paper, illustration or run).
STAGE_VERSION = 2

DESCRIPTION = """\
Recompute the paper's statistics from its own data (Tables S1 and S3, shipped
with the package): the rmANOVAs of Tables S2 and S4, the post-hoc paired
t-tests (uncorrected and Bonferroni), Task A vs B, the friendship test and the
p-value trend of Fig. S4; compare each with the number the paper prints, at
its rounding, and explain every mismatch. With --hpm and --transitions also
draws the fitted HPM curves and an allocation-transition example (Fig. 8)."""


@dataclass(kw_only=True)
class ReproduceSettings:
    """Where the reproduction goes and the run's own inputs it draws."""

    out: Path | None = setting(None, "output folder (default: ROOT/reports/reproduce)",
                               nullable=True)
    hpm: Path | None = setting(None, "an hpm.json, or a fit-hpm artifact folder: adds the "
                               "fitted HPM curves", nullable=True)
    transitions: Path | None = setting(None, "a .csv or .json of allocation transitions "
                                       "(docs/interfaces.md): adds Fig. 8", nullable=True)

    def __post_init__(self) -> None:
        check_settings(self, NAME)


def build_reproduction(settings: ReproduceSettings, output: Output) -> Path:
    """Build (or reuse) the reproduce artifact of these settings; its path."""
    from awac.reproduce.build import write_reproduction
    from awac.reproduce.inputs import load_hpm_sources, load_transitions
    from awac.reproduce.paper_data import data_digest
    from mocas_tools.artifacts import Artifact, build, refuse_foreign_folder

    out = (Path(settings.out) if settings.out is not None
           else Path(output.root) / "reports" / "reproduce")
    refuse_foreign_folder(out, NAME)
    hpm_sources = transitions = None
    params = {"data": data_digest(), "hpm": None, "transitions": None}
    inputs = {}
    if settings.hpm is not None:
        hpm_sources, params["hpm"] = load_hpm_sources(settings.hpm)
        inputs["hpm"] = params["hpm"]
    if settings.transitions is not None:
        transitions, params["transitions"] = load_transitions(settings.transitions)
    artifact = Artifact(path=out, stage=NAME, stage_version=STAGE_VERSION, params=params,
                        inputs=inputs)

    def fill(writer) -> None:
        writer.info.update(write_reproduction(writer.folder, hpm_sources, transitions))

    return build(artifact, fill, force=output.force)


def summary_lines(path: Path) -> list[str]:
    """How many printed numbers match, from the manifest."""
    from mocas_tools.artifacts import MANIFEST

    info = json.loads((path / MANIFEST).read_text()).get("info", {})
    return [f"reproduce: {info['matched']} of {info['compared']} printed numbers match; "
            f"{len(info['mismatched'])} mismatches, {len(info['unexplained'])} unexplained "
            "(see report.md)"]


STAGE = Stage(NAME, (ReproduceSettings, Output), build=build_reproduction,
              help="the paper's tables and figures from its own data", description=DESCRIPTION,
              summarize=summary_lines)
