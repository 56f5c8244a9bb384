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

STAGE = "fit-apm"
FOLD_STAGE = "fit-apm-fold"
# Bump when the meaning of the outputs changes.
STAGE_VERSION = 1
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
    from husformer.cv import merge_folds
    from husformer.folds import make_folds
    from mocas_tools.artifacts import build, plan, verify
    from mocas_tools.errors import InputError
    from mocas_tools.progress import status
    from mocas_tools.windows import read_windows

    dataset = verify(args.dataset, "prepare")
    settings, hardware = _settings(args)
    params = settings.to_params()
    inputs = {"dataset": dataset["fingerprint"]}
    parent = Path(args.root) / "checkpoints" / "apm"
    merged = plan(parent, "apm", STAGE, STAGE_VERSION, params, inputs)
    fold_artifacts = [plan(parent / "folds", f"apm-fold{k}", FOLD_STAGE, STAGE_VERSION,
                           {**params, "fold": k}, inputs) for k in range(settings.folds)]

    if args.merge and args.fold:
        raise InputError("--merge merges every fold; leave out --fold")
    wanted = sorted(set(args.fold)) if args.fold else list(range(settings.folds))
    bad = [k for k in wanted if not 0 <= k < settings.folds]
    if bad:
        raise InputError(f"--fold {bad[0]}: folds are 0..{settings.folds - 1}")
    merging = args.merge or len(wanted) == settings.folds
    if merging and not args.force and merged.is_complete():
        status(f"[dim]{STAGE}: up to date, reusing {merged.path}[/dim]")
        return merged.path

    to_train = [] if args.merge else [k for k in wanted
                                      if args.force or not fold_artifacts[k].is_complete()]
    if args.merge:
        missing = [k for k, artifact in enumerate(fold_artifacts) if not artifact.is_complete()]
        if missing:
            raise InputError(f"--merge: folds {', '.join(map(str, missing))} are not trained with "
                             f"these options; run `awac fit-apm {args.dataset} --fold "
                             f"{' '.join(map(str, missing))}` with the same options first")
    for k in wanted:
        if k not in to_train and not args.merge:
            status(f"[dim]{FOLD_STAGE}: fold {k} up to date, reusing "
                   f"{fold_artifacts[k].path}[/dim]")
    if len(to_train) > 1 and hardware.jobs > 1:
        # Bad fold settings fail here, once, before any worker starts.
        make_folds(read_windows(dataset["path"], manifest=dataset, modalities=[]).meta,
                   settings.folds, settings.split, settings.seed)
        _train_in_processes(dataset, to_train, fold_artifacts, settings, hardware)
    elif to_train:
        windows = read_windows(dataset["path"], manifest=dataset)
        folds = make_folds(windows.meta, settings.folds, settings.split, settings.seed)
        for k in to_train:
            status(f"fit-apm: fold {k} of 0..{settings.folds - 1} ({settings.split} split)")
            build_fold(windows, folds[k], fold_artifacts[k], settings, hardware)

    if _helper_rank():
        return None  # rank 0 prints the artifact path
    if not merging:
        return fold_artifacts[wanted[-1]].path

    def fill_merged(writer) -> None:
        expected = read_windows(dataset["path"], manifest=dataset, modalities=[]).meta
        summary = merge_folds([a.path for a in fold_artifacts], writer.folder, expected, settings)
        writer.info.update({
            "split": settings.split, "folds": settings.folds, "windows": summary["windows"],
            "fold_artifacts": {str(k): a.fingerprint for k, a in enumerate(fold_artifacts)},
            "macro_f1": {m: summary[m]["macro_f1"]["mean"]
                         for m in ("husformer", "majority", "logistic_regression")}})

    path = build(merged, fill_merged, force=True)
    summary = merged_summary(path)
    status(summary)
    return path


def _helper_rank() -> bool:
    """True in a process that Lightning started for one more device or node of a
    distributed fit: it re-runs this command, takes part in every fold's
    training in the same order, and writes nothing (rank 0 writes the artifacts)."""
    import os

    return os.environ.get("LOCAL_RANK", "0") != "0" or os.environ.get("NODE_RANK", "0") != "0"


def build_fold(windows, fold, artifact, settings, hardware) -> None:
    """Train one fold into its artifact (replacing any there)."""
    import tempfile

    from husformer.cv import MODELS, train_fold
    from mocas_tools.artifacts import build

    if _helper_rank():
        with tempfile.TemporaryDirectory(prefix="fit-apm-rank-") as scratch:
            train_fold(windows, fold, settings, Path(scratch), hardware)
        return

    def fill(writer) -> None:
        metrics = train_fold(windows, fold, settings, writer.folder, hardware)
        writer.info.update({"fold": fold.index, "hardware": hardware.to_json(),
                            "participants": metrics["participants"],
                            "macro_f1": {m: metrics[m]["macro_f1"] for m in MODELS}})

    build(artifact, fill, force=True)


def _fold_job(dataset: dict, k: int, artifact, settings, hardware) -> int:
    """One fold in a worker process: it reads the windows itself (spawned
    workers share nothing) and is silent (bars of parallel folds would interleave)."""
    from husformer.folds import make_folds
    from mocas_tools.progress import set_quiet
    from mocas_tools.windows import read_windows

    set_quiet(True)
    windows = read_windows(dataset["path"], manifest=dataset)
    folds = make_folds(windows.meta, settings.folds, settings.split, settings.seed)
    build_fold(windows, folds[k], artifact, settings, hardware)
    return k


def _train_in_processes(dataset, to_train, fold_artifacts, settings, hardware) -> None:
    """Folds in ``hardware.jobs`` processes at once. Each fold seeds itself, so
    the result is the same as one after the other; on a CPU, processes of one
    thread each use the cores better than one process with more threads (the
    network's matrices are small)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from mocas_tools.progress import status

    status(f"fit-apm: folds {', '.join(map(str, to_train))} in {hardware.jobs} processes "
           f"({settings.split} split)")
    # spawn, not fork: a forked child of a process that has used torch's
    # thread pool can deadlock.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(hardware.jobs, len(to_train)),
                             mp_context=context) as pool:
        futures = [pool.submit(_fold_job, dataset, k, fold_artifacts[k], settings, hardware)
                   for k in to_train]
        for future in as_completed(futures):
            status(f"fit-apm: fold {future.result()} done")


def merged_summary(path: Path) -> str:
    """One line: macro-F1 mean ± sd of Husformer and both baselines."""
    import json

    metrics = json.loads((Path(path) / "metrics.json").read_text())
    parts = [f"{name} {metrics[name]['macro_f1']['mean']:.3f} ± {metrics[name]['macro_f1']['sd']:.3f}"
             for name in ("husformer", "majority", "logistic_regression")]
    return f"fit-apm ({metrics['split']} split) macro-F1: " + ", ".join(parts)
