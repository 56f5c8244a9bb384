"""`awac fit-apm`: cross-validate Husformer (the APM) on a prepared window dataset.

Each fold is its own artifact (stage ``fit-apm-fold``) under
``ROOT/checkpoints/apm/folds/``, so that folds can run as separate jobs
(``--fold K``); the cross-validation as a whole (stage ``fit-apm``) is
``ROOT/checkpoints/apm/apm-<fingerprint>/``, merged from the fold artifacts of
the same settings. Without ``--fold`` every fold is trained (or reused) and
merged; ``--merge`` only merges folds trained before.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from awac.cli import add_command

# HusformerConfig's dropouts, which --dropout sets together.
DROPOUTS = ("attn_dropout", "relu_dropout", "res_dropout", "embed_dropout", "out_dropout")

DESCRIPTION = """\
Cross-validate the Husformer APM (paper section III-A) on a prepare artifact:
seeded participant-grouped stratified K folds (--split participant, the
default) or the published window-level K folds (--split window, which puts a
participant's windows on both sides). Each fold trains on part of its
training side, stops early and keeps the best epoch by the loss on the rest
(the validation part), and predicts its held-out windows. Writes, per fold,
model.pt, metrics.json and the training log; overall metrics.json (mean and
sd over folds of accuracy and macro-F1, confusion matrices, each fold's
participants, the majority-class and logistic-regression baselines on the
same folds), oof.parquet (one out-of-fold prediction per window) and
curves.png.

To run folds as separate jobs: `awac fit-apm DATASET --fold K` for each K
(same other options), then `awac fit-apm DATASET --merge`."""


def register(subparsers, common: argparse.ArgumentParser) -> None:
    parser = add_command(subparsers, common, "fit-apm",
                         help="cross-validate the Husformer APM, with baselines",
                         run=run, description=DESCRIPTION)
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a prepare artifact folder")
    parser.add_argument("--folds", type=int, default=5, help="number of folds")
    parser.add_argument("--split", choices=("participant", "window"), default="participant",
                        help="group folds by participant, or split windows (published protocol)")
    parser.add_argument("--fold", type=int, nargs="+", metavar="K",
                        help="train only these folds (0-based); merged when all are given")
    parser.add_argument("--merge", action="store_true",
                        help="only merge the folds already trained with these options")
    parser.add_argument("--max-epochs", type=int, default=6, help="epochs at most per fold")
    parser.add_argument("--patience", type=int, default=2,
                        help="stop a fold after this many epochs without a lower validation loss")
    parser.add_argument("--batch-size", type=int, default=64, help="training batch size")
    parser.add_argument("--select-by", choices=("loss", "f1"), default="loss",
                        help="validation metric that picks a fold's best epoch and stops it")
    parser.add_argument("--token-mode", choices=("channel", "time"), default="time",
                        help="a token per patch of samples, or per channel (the original)")
    parser.add_argument("--loss", choices=("ce", "focal"), default="ce",
                        help="cross entropy, or focal loss (gamma 3, alpha inverse class frequency)")
    parser.add_argument("--lr", type=float, default=1e-3, help="learning rate")
    parser.add_argument("--optimizer", choices=("adam", "adamw"), default="adam",
                        help="Adam (weight decay as L2 in the gradient, the original) or AdamW "
                             "(decoupled weight decay)")
    parser.add_argument("--weight-decay", type=float, default=0.0, help="weight decay")
    parser.add_argument("--label-smoothing", type=float, default=0.0,
                        help="label smoothing of the training cross entropy (0: none)")
    parser.add_argument("--dropout", type=float, default=None,
                        help="every dropout of the network (attention, ReLU, residual, "
                             "embedding, output); default: the network's (0.1, output 0)")
    parser.add_argument("--gain-jitter", type=float, default=0.0,
                        help="training augmentation: per-window, per-channel gain 1 + N(0, x)")
    parser.add_argument("--offset-jitter", type=float, default=0.0,
                        help="training augmentation: per-window, per-channel offset of "
                             "N(0, x) training sds")
    parser.add_argument("--modality-dropout", type=float, default=0.15,
                        help="training augmentation: probability that a window's modality is "
                             "blanked (set to its training mean), as a failed sensor")
    parser.add_argument("--average-best", type=int, default=1, metavar="N",
                        help="final network of a fold: the mean weights of its N best epochs "
                             "by the validation metric (1: the best epoch's)")
    parser.add_argument("--width", type=int, default=20,
                        help="model width (the original: 30; see docs/fit-apm.md for the cost)")
    parser.add_argument("--layers", type=int, default=1,
                        help="layers per encoder (the original: 5)")
    group = parser.add_argument_group("Lightning (training hardware)")
    group.add_argument("--accelerator", default="cpu", help="cpu, gpu, auto ...")
    group.add_argument("--devices", default="1", help="a count, a list like 0,1, or auto")
    group.add_argument("--num-nodes", type=int, default=1, help="machines")
    group.add_argument("--strategy", default="auto", help="auto, ddp ...")
    group.add_argument("--jobs", type=int, default=0,
                       help="folds trained at once, in separate processes; 0: one per usable "
                            "core on --accelerator cpu, else 1")
    group.add_argument("--threads", type=int, default=1,
                       help="torch intra-op threads while training (0: torch's default); the "
                            "small network gains little from more, and loses on busy cores")


def _settings(args: argparse.Namespace):
    from husformer.cv import FitSettings, Hardware
    from mocas_tools.errors import InputError

    for name in ("folds", "max_epochs", "batch_size", "num_nodes", "average_best"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1")
    if args.patience < 0:
        raise InputError(f"--patience {args.patience}: must be >= 0")
    if args.threads < 0:
        raise InputError(f"--threads {args.threads}: must be >= 0")
    if args.jobs < 0:
        raise InputError(f"--jobs {args.jobs}: must be >= 0")
    for name in ("width", "layers"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} {getattr(args, name)}: must be >= 1")
    if not args.lr > 0:
        raise InputError(f"--lr {args.lr}: must be > 0")
    for name in ("weight_decay", "gain_jitter", "offset_jitter"):
        if getattr(args, name) < 0:
            raise InputError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 0")
    for name in ("label_smoothing", "modality_dropout", "dropout"):
        value = getattr(args, name)
        if value is not None and not 0 <= value < 1:
            raise InputError(f"--{name.replace('_', '-')} {value}: must be in [0, 1)")
    model = {"width": args.width, "layers": args.layers}
    if args.dropout is not None:
        model.update({key: args.dropout for key in DROPOUTS})
    settings = FitSettings(folds=args.folds, split=args.split, seed=args.seed,
                           max_epochs=args.max_epochs, patience=args.patience,
                           batch_size=args.batch_size, token_mode=args.token_mode,
                           loss=args.loss, model=model, select_by=args.select_by, lr=args.lr,
                           optimizer=args.optimizer, weight_decay=args.weight_decay,
                           label_smoothing=args.label_smoothing, gain_jitter=args.gain_jitter,
                           offset_jitter=args.offset_jitter,
                           modality_dropout=args.modality_dropout,
                           average_best=args.average_best)
    hardware = Hardware(accelerator=args.accelerator, devices=str(args.devices),
                        num_nodes=args.num_nodes, strategy=args.strategy, threads=args.threads,
                        jobs=args.jobs or _default_jobs(args.accelerator))
    distributed = str(args.devices) not in ("1", "auto") or args.num_nodes > 1 \
        or args.strategy != "auto"
    if distributed and hardware.jobs > 1:
        # Every rank must run the folds' fits in one order: one fold at a time.
        hardware.jobs = 1
    return settings, hardware


def _default_jobs(accelerator: str) -> int:
    import os

    if accelerator != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run(args: argparse.Namespace) -> Path | None:
    from husformer.fit_apm import fit_apm

    settings, hardware = _settings(args)
    return fit_apm(args.dataset, settings, hardware, args.root, folds=args.fold,
                   merge=args.merge, force=args.force)
