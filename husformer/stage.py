"""The fit-apm stage: a prepare artifact's windows to a cross-validated APM,
ROOT/checkpoints/apm/apm-<model>-<fingerprint>/ (husformer.fit_apm builds
it). Its settings are `FitApmSteps` (the dataset and which step to run),
`husformer.settings.FitSettings` (what decides the result), `Hardware` (where
it trains) and `Output`; ``awac fit-apm`` and ``awac.stages.fit_apm`` are
derived from them (`mocas_tools.stage`). An architecture's own settings are
the ``model_options`` value (``--<model>.<field>`` on the command line)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from husformer.fit_apm import summary_lines
from husformer.settings import FitSettings, Hardware
from mocas_tools.settings import check_settings, setting
from mocas_tools.stage import Output, Stage

DESCRIPTION = """\
Cross-validate an APM (paper section III-A) on a prepare artifact: --model
husformer (the default) or lflstm (MOCAS's late-fusion LSTM). Seeded
participant-grouped stratified K folds (--split participant, the default) or
the published window-level K folds (--split window, which puts a
participant's windows on both sides). Each fold trains on part of its
training side, stops early and keeps the best epoch by the loss on the rest
(the validation part), and predicts its held-out windows. Then the final
model trains on every window for the median of the folds' best epochs: the
model to deploy (husformer.load_pretrained(ARTIFACT) loads it); the folds
estimate how well it does. Writes metrics.json (mean and sd over folds of
accuracy and macro-F1, confusion matrices, each fold's participants, the
majority-class and logistic-regression baselines on the same folds),
oof.parquet (one out-of-fold prediction per window), curves.png, fold_<k>/
and final/ (model.pt, metrics.json, the training log).

To run the steps as separate jobs: `awac fit-apm DATASET --fold K` for each K,
then `--final-only` (or let --merge train it), then `--merge`, with the same
other options. A model's own settings are --<model>.<setting> (for --model
lflstm: --lflstm.hidden-size ...)."""


@dataclass(kw_only=True)
class FitApmSteps:
    """The dataset a fit-apm run reads, and which of its steps it runs (all
    of them by default; one of the others for folds as separate jobs)."""

    dataset: Path = setting(help="a prepare artifact folder", positional=True, metavar="DATASET")
    fold: tuple[int, ...] | None = setting(None, "train only these folds (0-based); all of "
                                           "them: train the final model and merge too",
                                           nullable=True, metavar="K")
    final_only: bool = setting(False, "only train the final model (the folds must be trained)")
    merge: bool = setting(False, "only merge the folds already trained with these options "
                          "(and train the final model if it is not)")

    def __post_init__(self) -> None:
        check_settings(self, "fit-apm")


def build_apm(steps: FitApmSteps, settings: FitSettings, hardware: Hardware,
              output: Output) -> Path | None:
    """Run the step the settings ask for (`husformer.fit_apm.fit_apm`): the
    merged artifact's path, a fold's or the final model's for those steps,
    None in a helper rank of a distributed fit."""
    from husformer.fit_apm import fit_apm

    return fit_apm(steps.dataset, settings, hardware, output.root,
                   folds=list(steps.fold) if steps.fold else None, merge=steps.merge,
                   final=steps.final_only, force=output.force)


STAGE = Stage("fit-apm", (FitApmSteps, FitSettings, Hardware, Output), build=build_apm,
              help="cross-validate an APM (Husformer, LF-LSTM), with baselines, and train the "
                   "final model", description=DESCRIPTION, summarize=summary_lines)
