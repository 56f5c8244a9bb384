"""`awac fit-apm`: cross-validate an APM (Husformer, LF-LSTM or another
registered architecture) on a prepared window dataset, then train the final
model on every participant.

Every option but the steps (--fold, --merge, --final) is derived from the
typed settings: `husformer.settings.FitSettings` (the run),
`husformer.settings.Hardware` (where it trains) and each architecture's
config (``--<architecture>.<field>``, e.g. ``--lflstm.hidden-size``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command, add_settings_options, option_errors, settings_from_args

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


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from husformer import architectures
    from husformer.settings import DATA_FIELDS, FitSettings, Hardware

    parser = add_command(subparsers, common, "fit-apm",
                         help="cross-validate an APM (Husformer, LF-LSTM), with baselines, "
                              "and train the final model",
                         run=run, description=DESCRIPTION, summarize=_summarize)
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a prepare artifact folder")
    steps = parser.add_argument_group("steps (for folds as separate jobs)")
    steps.add_argument("--fold", type=int, nargs="+", metavar="K",
                       help="train only these folds (0-based); all of them: train the final "
                            "model and merge too")
    steps.add_argument("--final-only", dest="final", action="store_true",
                       help="only train the final model (the folds must be trained)")
    steps.add_argument("--merge", action="store_true",
                       help="only merge the folds already trained with these options (and "
                            "train the final model if it is not)")
    add_settings_options(parser.add_argument_group("the run"), FitSettings,
                         choices={"model": architectures.names()})
    for name in architectures.names():
        entry = architectures.get(name)
        group = parser.add_argument_group(f"--model {name}", entry.description)
        add_settings_options(group, entry.config_class, prefix=f"{name}.",
                             exclude=DATA_FIELDS, defaults=entry.fit_defaults)
    add_settings_options(parser.add_argument_group("Lightning (training hardware)"), Hardware)


def _settings(args: argparse.Namespace):
    from husformer import architectures
    from husformer.settings import FitSettings, Hardware
    from mocas_tools.errors import InputError

    from awac.cli import settings_values

    # --model's choices are the registered names; absent unless given.
    model = getattr(args, "model", FitSettings.model)
    options = {}
    for name in architectures.names():
        given = settings_values(architectures.get(name).config_class, args, prefix=f"{name}.")
        if given and name != model:
            option = next(iter(given)).replace("_", "-")
            raise InputError(f"--{name}.{option}: a setting of --model {name}, not of "
                             f"--model {model}")
        if name == model:
            options = given
    with option_errors(architectures.get(model).config_class, prefix=f"{model}."):
        settings = settings_from_args(FitSettings, args, seed=args.seed, model_options=options)
    hardware = settings_from_args(Hardware, args)
    return settings, hardware


def _summarize(path: Path) -> list[str]:
    from husformer.fit_apm import summary_lines

    return summary_lines(path)


def run(args: argparse.Namespace) -> Path | None:
    from husformer.fit_apm import fit_apm

    settings, hardware = _settings(args)
    return fit_apm(args.dataset, settings, hardware, args.root, folds=args.fold,
                   merge=args.merge, final=args.final, force=args.force)
