"""The simulate stage: a synthetic MOCAS-style cohort (ROS2 bags, trials.csv,
truth.json) to ROOT/datasets/cohort-<preset>-<fingerprint>/ or to ``out``.
Its settings are `SimulateSettings`; ``awac simulate`` and
``awac.stages.simulate`` are derived from them (`mocas_tools.stage`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mocas_tools.settings import check_settings, setting
from mocas_tools.stage import Output, Seed, Stage
from mocas_tools.synthetic.params import BAG_FORMATS, PRESETS, check_bag_format, preset_params

NAME = "simulate"

DESCRIPTION = """\
Generate a synthetic MOCAS-style cohort: per trial one ROS2 bag with every
biosensor topic (E4, Emotiv Insight, webcam features), trials.csv with the
answers, score and workload class, and truth.json with every generating
parameter. The same seed gives byte-identical bags and tables.

Presets: tiny (5 participants x 3 trials x 20 s, clean: for tests),
default (11 x 9 x 100 s with dropouts and artefacts: the demo),
mocas (21 x 9 x 100 s: the MOCAS scale)."""


@dataclass(kw_only=True)
class SimulateSettings:
    """The options of one simulate run. The preset and the format are checked
    here, not by the command line's choices, so that a bad one is a one-line
    error; the cohort's own bounds are `CohortParams`'."""

    preset: str = setting("default", f"cohort size and realism: {', '.join(PRESETS)}",
                          metavar="PRESET")
    out: Path | None = setting(None, "write the cohort exactly here "
                               "(default: ROOT/datasets/cohort-<preset>-<fingerprint>)",
                               nullable=True, metavar="OUT")
    bag_format: str = setting("mcap", f"bag storage ({', '.join(BAG_FORMATS)}): ROS2 MCAP, or "
                              "ROS2 Foxy sqlite3 (a folder with metadata.yaml and a .db3)",
                              flag="format", metavar="FORMAT")
    participants: int | None = setting(None, "override the preset's number of participants "
                                       "(default: the preset's)", nullable=True, metavar="N")
    false_isa_share: float | None = setting(None, "override the preset's share of participants "
                                            "answering ISA falsely, 0..1 (default: the "
                                            "preset's)", nullable=True, metavar="SHARE")

    def __post_init__(self) -> None:
        check_settings(self, NAME)
        # Bad values are refused here, before the generator's heavy imports (scipy, neurokit2).
        preset_params(self.preset, participants=self.participants,
                      false_isa_share=self.false_isa_share)
        check_bag_format(self.bag_format)


def build_simulated_cohort(settings: SimulateSettings, seed: Seed, output: Output) -> Path:
    """Build (or reuse) the cohort of these settings; its path."""
    from mocas_tools.synthetic.cohort import build_cohort

    return build_cohort(out=settings.out, root=output.root, preset=settings.preset,
                        seed=seed.seed, bag_format=settings.bag_format,
                        participants=settings.participants,
                        false_isa_share=settings.false_isa_share, force=output.force)


STAGE = Stage(NAME, (SimulateSettings, Seed, Output), build=build_simulated_cohort,
              help="generate a synthetic MOCAS-style cohort", description=DESCRIPTION)
