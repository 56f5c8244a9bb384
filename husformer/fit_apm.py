"""The fit-apm stage as artifacts, for any registered architecture.

- Each fold is its own artifact (stage ``fit-apm-fold``, under
  ``ROOT/checkpoints/apm/folds/``), so that folds can run as separate jobs;
  on a CPU, folds train in parallel processes.
- The final model (stage ``fit-apm-final``, beside the folds) trains on every
  window for the median of the folds' best epochs, once the folds are there:
  the model to deploy, while the folds estimate how well it does.
- The merged cross-validation (stage ``fit-apm``,
  ``ROOT/checkpoints/apm/apm-<model>-<fingerprint>/``) is built from the fold
  artifacts and the final model of the same settings;
  ``husformer.load_pretrained(<it>)`` loads its final model.
"""

from __future__ import annotations

import json
from pathlib import Path

from husformer.settings import FitSettings, Hardware

STAGE = "fit-apm"
FOLD_STAGE = "fit-apm-fold"
FINAL_STAGE = "fit-apm-final"
# Bump when the meaning of the outputs changes (2: architectures, final model).
STAGE_VERSION = 2
FINAL_FOLDER = "final"  # the final model's folder in the merged artifact (husformer.cv)


def fit_apm(dataset_path: Path | str, settings: FitSettings, hardware: Hardware,
            root: Path | str, folds: list[int] | None = None, merge: bool = False,
            final: bool = False, force: bool = False) -> Path | None:
    """Train (or reuse) the wanted folds and, when every fold is there, the
    final model, and merge them. Returns the merged artifact, the last fold's
    artifact when only some folds were asked for, the final model's artifact
    with ``final`` (the --final-only step), or None in a helper rank of a
    distributed fit. With ``settings.final_model`` false no final model is
    trained: the merged artifact is the cross-validation alone.

    In a distributed fit every rank trains, only rank 0 writes, merges and
    publishes, and the other ranks end only once it has."""
    from husformer.training import wait_for_rank_zero

    result = _fit_apm(dataset_path, settings, hardware, root, folds, merge, final, force)
    wait_for_rank_zero()
    return result


def _fit_apm(dataset_path, settings, hardware, root, folds, merge, final, force):
    from husformer.folds import make_folds
    from mocas_tools.artifacts import build, plan, verify
    from mocas_tools.errors import InputError
    from mocas_tools.progress import status
    from mocas_tools.window_store import WindowStore
    from mocas_tools.windows import dataset_labels, read_windows

    if _helper_rank():
        from mocas_tools.progress import set_quiet

        set_quiet(True)  # rank 0 tells what the fit does, once
    dataset = verify(dataset_path, "prepare")
    params = settings.to_params()
    inputs = {"dataset": dataset["fingerprint"]}
    parent = Path(root) / "checkpoints" / "apm"
    name = f"apm-{settings.model}"
    merged = plan(parent, name, STAGE, STAGE_VERSION, params, inputs)
    fold_artifacts = [plan(parent / "folds", f"{name}-fold{k}", FOLD_STAGE, STAGE_VERSION,
                           {**params, "fold": k}, inputs) for k in range(settings.folds)]

    if sum(bool(option) for option in (merge, final, folds)) > 1:
        raise InputError("--fold, --final-only and --merge are separate steps; give one of them")
    if final and not settings.final_model:
        raise InputError("--final-only with --no-final-model: nothing to train")
    wanted = sorted(set(folds)) if folds else list(range(settings.folds))
    bad = [k for k in wanted if not 0 <= k < settings.folds]
    if bad:
        raise InputError(f"--fold {bad[0]}: folds are 0..{settings.folds - 1}")
    merging = not final and (merge or len(wanted) == settings.folds)
    if merging and not force and merged.is_complete():
        status(f"[dim]{STAGE}: up to date, reusing {merged.path}[/dim]")
        return merged.path

    to_train = [] if (merge or final) else [k for k in wanted
                                            if force or not fold_artifacts[k].is_complete()]
    if merge or final:
        missing = [k for k, artifact in enumerate(fold_artifacts) if not artifact.is_complete()]
        if missing:
            step = "--merge" if merge else "--final-only"
            raise InputError(f"{step}: folds {', '.join(map(str, missing))} are not trained with "
                             f"these options; run `awac fit-apm {dataset_path} --fold "
                             f"{' '.join(map(str, missing))}` with the same options first")
    for k in wanted:
        if k not in to_train and not (merge or final):
            status(f"[dim]{FOLD_STAGE}: fold {k} up to date, reusing "
                   f"{fold_artifacts[k].path}[/dim]")
    windows = None
    helper_best_epochs: dict[int, int] = {}  # a helper rank's folds (rank 0's are on disk)
    if to_train:
        from husformer.training import check_hardware, model_config

        # A bad model setting fails once, here, before any fold starts.
        model_config(settings, dataset["info"]["modalities"], dataset_labels(dataset))
        check_hardware(hardware)
    if len(to_train) > 1 and hardware.jobs > 1:
        # Bad fold settings fail here, once, before any worker starts.
        meta = read_windows(dataset["path"], manifest=dataset, modalities=[]).meta
        check_classes(meta, make_folds(meta, settings.folds, settings.split, settings.seed),
                      dataset["path"], dataset_labels(dataset))
        _train_in_processes(dataset, to_train, fold_artifacts, settings, hardware, force)
    elif to_train:
        windows = WindowStore.from_dataset(dataset["path"], manifest=dataset)
        split_folds = make_folds(windows.meta, settings.folds, settings.split, settings.seed)
        check_classes(windows.meta, split_folds, dataset["path"], windows.labels)
        for k in to_train:
            status(f"fit-apm: {settings.model} fold {k} of 0..{settings.folds - 1} "
                   f"({settings.split} split)")
            best_epoch = build_fold(windows, split_folds[k], fold_artifacts[k], settings,
                                    hardware, force)
            if best_epoch is not None:
                helper_best_epochs[k] = best_epoch

    train_final = (merging or final) and settings.final_model
    if _helper_rank():
        if train_final:
            _build_final(dataset, fold_artifacts, settings, hardware, force, windows,
                         helper_best_epochs)
        return None  # rank 0 prints the artifact path
    if not merging and not final:
        return fold_artifacts[wanted[-1]].path
    final_artifact = (_build_final(dataset, fold_artifacts, settings, hardware, force, windows)
                      if train_final else None)
    if final:
        return final_artifact.path

    def fill_merged(writer) -> None:
        from husformer.cv import merge_folds
        from mocas_tools.windows import dataset_labels

        expected = read_windows(dataset["path"], manifest=dataset, modalities=[]).meta
        for artifact in fold_artifacts:  # what is merged is what each fold's manifest lists
            verify(artifact.path, FOLD_STAGE)
        summary = merge_folds([a.path for a in fold_artifacts], writer.folder, expected, settings,
                              final_folder=final_artifact.path if final_artifact else None,
                              labels=dataset_labels(dataset))
        writer.info.update({
            "model": settings.model, "split": settings.split, "folds": settings.folds,
            "windows": summary["windows"],
            "fold_artifacts": {str(k): a.fingerprint for k, a in enumerate(fold_artifacts)},
            "macro_f1": {m: summary[m]["macro_f1"]["mean"]
                         for m in (settings.model, "majority", "logistic_regression")}})
        if final_artifact is not None:
            writer.info.update({"final_artifact": final_artifact.fingerprint,
                                "final_epochs": summary["final"]["epochs"]})

    # A run that waited for another one building the same merge reuses it.
    return build(merged, fill_merged, force=force)


def _helper_rank() -> bool:
    """True in a process that Lightning started for one more device or node of a
    distributed fit: it re-runs this command, takes part in every fold's
    training in the same order, and writes nothing (rank 0 writes the artifacts)."""
    import os

    return os.environ.get("LOCAL_RANK", "0") != "0" or os.environ.get("NODE_RANK", "0") != "0"


def check_classes(meta, folds, where, labels=None) -> None:
    """InputError, before any training, when the labels cannot train a
    classifier: one class in the whole dataset, or in a fold's training part
    (scikit-learn's baselines and the loss need at least two). ``labels``: the
    dataset's classes (low, medium, high by default)."""
    import numpy as np

    from mocas_tools.errors import InputError
    from mocas_tools.windows import LABELS

    classes = list(labels or LABELS)

    def named(index) -> str:
        return repr(classes[index]) if 0 <= index < len(classes) else str(index)

    values = meta["label"].to_numpy()
    present = sorted(set(values.tolist()))
    unknown = [k for k in present if not 0 <= k < len(classes)]
    if unknown:
        raise InputError(f"{where}: windows with label {unknown[0]}, but the dataset's classes "
                         f"are {', '.join(classes)} (0..{len(classes) - 1})")
    if len(present) < 2:
        only = named(present[0]) if present else "?"
        raise InputError(f"{where}: every window has label {only}; "
                         "fit-apm needs windows of at least two classes (check the trials table's "
                         "label column or --label-rule)")
    for fold in folds:
        training = np.unique(values[np.concatenate([fold.train, fold.val])])
        if len(training) < 2:
            raise InputError(f"{where}: fold {fold.index}'s training windows all have label "
                             f"{named(int(training[0]))}; use fewer --folds or more "
                             "participants")


def _build_final(dataset, fold_artifacts, settings, hardware, force, windows=None,
                 known_best_epochs: dict[int, int] | None = None):
    """Train (or reuse) the final model: every window, the folds' median best
    epoch. ``known_best_epochs``: folds whose best epoch this process knows
    without their artifact (a helper rank's, which rank 0 may still be writing)."""
    import tempfile

    from husformer.training import check_hardware, final_epochs, train_final
    from mocas_tools.artifacts import build, plan
    from mocas_tools.progress import status
    from mocas_tools.window_store import WindowStore

    known = known_best_epochs or {}
    best_epochs = [known[k] if k in known
                   else json.loads((a.path / "metrics.json").read_text())["best_epoch"]
                   for k, a in enumerate(fold_artifacts)]
    epochs = final_epochs(best_epochs)
    parent = fold_artifacts[0].path.parent
    artifact = plan(parent, f"apm-{settings.model}-final", FINAL_STAGE, STAGE_VERSION,
                    {**settings.to_params(), "epochs": epochs},
                    {"dataset": dataset["fingerprint"],
                     **{f"fold{k}": a.fingerprint for k, a in enumerate(fold_artifacts)}})
    if artifact.is_complete() and not force:
        status(f"[dim]{FINAL_STAGE}: up to date, reusing {artifact.path}[/dim]")
        return artifact
    check_hardware(hardware)
    if windows is None:
        windows = WindowStore.from_dataset(dataset["path"], manifest=dataset)
    status(f"fit-apm: {settings.model} final model, every window, {epochs} epochs (the "
           "folds' median best)")
    if _helper_rank():
        with tempfile.TemporaryDirectory(prefix="fit-apm-rank-") as scratch:
            train_final(windows, settings, epochs, Path(scratch), hardware, best_epochs)
        return artifact

    def fill(writer) -> None:
        metrics = train_final(windows, settings, epochs, writer.folder, hardware, best_epochs)
        writer.info.update({"model": settings.model, "epochs": epochs,
                            "windows": metrics["windows"], "hardware": hardware.to_json()})

    build(artifact, fill, force=force)
    return artifact


def build_fold(windows, fold, artifact, settings, hardware, force: bool = False) -> int | None:
    """Train one fold into its artifact (reusing one that another run
    published meanwhile; replacing one there with ``force``). A helper rank of
    a distributed fit trains in a scratch folder and returns the fold's best
    epoch, as rank 0 found it."""
    import tempfile

    from husformer.training import train_fold
    from mocas_tools.artifacts import build

    if _helper_rank():
        with tempfile.TemporaryDirectory(prefix="fit-apm-rank-") as scratch:
            return train_fold(windows, fold, settings, Path(scratch), hardware)["best_epoch"]

    def fill(writer) -> None:
        metrics = train_fold(windows, fold, settings, writer.folder, hardware)
        writer.info.update({"fold": fold.index, "model": settings.model,
                            "hardware": hardware.to_json(),
                            "participants": metrics["participants"],
                            "macro_f1": {m: metrics[m]["macro_f1"]
                                         for m in (settings.model, "majority",
                                                   "logistic_regression")}})

    build(artifact, fill, force=force)
    return None


def _fold_job(dataset: dict, k: int, artifact, settings, hardware, force: bool) -> int:
    """One fold in a worker process: it reads the windows itself (spawned
    workers share nothing) and is silent (bars of parallel folds would interleave)."""
    from husformer.folds import make_folds
    from mocas_tools.progress import set_quiet
    from mocas_tools.window_store import WindowStore

    set_quiet(True)
    with WindowStore.from_dataset(dataset["path"], manifest=dataset) as windows:
        folds = make_folds(windows.meta, settings.folds, settings.split, settings.seed)
        build_fold(windows, folds[k], artifact, settings, hardware, force)
    return k


def _train_in_processes(dataset, to_train, fold_artifacts, settings, hardware, force) -> None:
    """Folds in ``hardware.jobs`` processes at once. Each fold seeds itself, so
    the result is the same as one after the other; on a CPU, processes of one
    thread each use the cores better than one process with more threads (the
    networks' matrices are small)."""
    import multiprocessing
    from concurrent.futures import as_completed

    from mocas_tools.progress import status
    from mocas_tools.workers import process_pool

    status(f"fit-apm: {settings.model} folds {', '.join(map(str, to_train))} in "
           f"{hardware.jobs} processes ({settings.split} split)")
    # spawn, not fork: a forked child of a process that has used torch's
    # thread pool can deadlock.
    context = multiprocessing.get_context("spawn")
    with process_pool(min(hardware.jobs, len(to_train)), mp_context=context) as pool:
        futures = [pool.submit(_fold_job, dataset, k, fold_artifacts[k], settings, hardware, force)
                   for k in to_train]
        for future in as_completed(futures):
            status(f"fit-apm: fold {future.result()} done")


# --- what the stage shows ------------------------------------------------------------

_SHOWN_NAMES = {"logistic_regression": "logistic regression", "majority": "majority class"}


def _score(block: dict) -> str:
    f1 = block["macro_f1"]
    return f"{f1['mean']:.3f} ± {f1['sd']:.3f}" if isinstance(f1, dict) else f"{f1:.3f}"


def summary_lines(path: Path | str) -> list[str]:
    """What a fit-apm artifact (merged, a fold, or the final model) found,
    read from its metrics.json: the model, the split, macro-F1 (mean ± sd
    over folds) against the baselines on the same folds, the final model."""
    from husformer.cv import model_metrics, model_name

    path = Path(path)
    metrics = json.loads((path / "metrics.json").read_text())
    model = model_name(metrics)
    if metrics.get("final") is True:  # the final model's own artifact
        return [f"fit-apm: {model} final model trained on {len(metrics['trained_on'])} "
                f"participants ({metrics['windows']} windows) for {metrics['epochs']} epochs"]
    baselines = "; ".join(f"{_SHOWN_NAMES[name]} {_score(metrics[name])}"
                          for name in ("logistic_regression", "majority") if name in metrics)
    if "fold" in metrics and "folds" not in metrics:  # one fold's artifact
        return [f"fit-apm: {model} fold {metrics['fold']} ({metrics['split']} split), test "
                f"macro-F1 {_score(model_metrics(metrics))}; {baselines}",
                f"  best epoch {metrics['best_epoch'] + 1} of {metrics['epochs_run']} run"]
    lines = [f"fit-apm: {model}, {metrics['split']} split, {metrics['folds']} folds, "
             f"{metrics['windows']} windows; macro-F1, mean ± sd over folds:"]
    for name in (model, "logistic_regression", "majority"):
        if name in metrics:
            lines.append(f"  {_SHOWN_NAMES.get(name, name):<20} {_score(metrics[name])}")
    final = metrics.get("final")
    if final:
        lines.append(f"  final model: all {len(final['trained_on'])} participants, "
                     f"{final['epochs']} epochs (load_pretrained of this folder)")
    else:
        lines.append("  no final model (cross-validation only)")
    return lines
