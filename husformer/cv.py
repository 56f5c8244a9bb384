"""K-fold cross-validation of Husformer and its baselines, and the merge of the folds.

Two steps, so that a cluster scheduler can run the folds as separate jobs:

1. ``train_fold`` trains one fold (``husformer.folds``) into a folder:
   ``model.pt`` (the best epoch's network, by validation loss, saved with
   ``husformer.export.save_model``), ``metrics.json`` (the test part's
   metrics, for Husformer and both baselines, and the fold's participants),
   ``predictions.parquet`` (one row per test window: the oof.parquet columns
   plus the baselines' predictions) and ``logs/metrics.csv`` (Lightning's CSV
   logger, one row per epoch).
2. ``merge_folds`` builds the whole cross-validation from the fold folders:
   ``metrics.json`` (mean and sd over folds, pooled confusion matrices, each
   fold's participants, the baselines), ``oof.parquet`` (every window exactly
   once, predicted by the fold that did not train on it), ``curves.png`` and
   a copy of each fold as ``fold_<k>/``.

The fold is the unit of reproducibility: it seeds everything from the seed
alone, so a fold trained in its own process equals the same fold trained in
a loop with the others.
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
import warnings
from contextlib import redirect_stdout
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from husformer import baselines
from husformer.folds import Fold
from mocas_tools.errors import InputError
from mocas_tools.progress import is_quiet
from mocas_tools.windows import LABELS, WindowSet

PROBABILITY_COLUMNS = [f"prob_{label}" for label in LABELS]
OOF_COLUMNS = ["participant", "trial", "window", "label", "fold", *PROBABILITY_COLUMNS,
               "pred", "expected_cwl"]
BASELINE_COLUMNS = {name: f"pred_{name}" for name in baselines.BASELINES}
MODELS = ("husformer", *baselines.BASELINES)
DEFAULT_MODEL = {"width": 20, "layers": 1}


@dataclass
class FitSettings:
    """Everything that decides a fold's result (the artifact's params)."""

    folds: int = 5
    split: str = "participant"
    seed: int = 0
    max_epochs: int = 6
    patience: int = 2
    batch_size: int = 64
    # Time-as-token by default: on the default synthetic cohort it scored higher
    # than channel-as-token on 4 of 5 participant folds and all 5 window folds,
    # and a step costs less (docs/fit-apm.md).
    token_mode: str = "time"
    loss: str = "ce"
    focal_gamma: float = 3.0
    lr: float = 1e-3
    gradient_clip: float = 0.8
    optimizer: str = "adam"
    weight_decay: float = 0.0
    label_smoothing: float = 0.0
    # Training-time augmentation (husformer.lightning_module.HusformerModule.augment).
    # Whole-modality dropout at 0.15 by default: on the default synthetic cohort's
    # participant split it raised Husformer's macro-F1 from 0.493 +- 0.047 to
    # 0.586 +- 0.057 (0.3: 0.578 +- 0.041), level with the logistic regression
    # (0.579 +- 0.083), same folds; gain/offset jitter alone gave 0.559 and on
    # top of it 0.569, so they stay off (docs/fit-apm.md).
    gain_jitter: float = 0.0
    offset_jitter: float = 0.0
    modality_dropout: float = 0.15
    # The final network of a fold: the best epoch's weights (1), or the mean of
    # the weights of the N best epochs by the selection metric (N > 1), all from
    # one training run, chosen on the validation part alone.
    average_best: int = 1
    # What picks the best epoch and stops a fold: the validation loss (smooth,
    # and it favours calibrated probabilities, which the HPM reads through
    # expected_cwl) or the validation macro-F1.
    select_by: str = "loss"
    # Overrides of HusformerConfig. Smaller than the original's (width 30, 5
    # layers) by default, for time: on the default synthetic cohort's 10
    # modalities (55 channel tokens) a training step costs about 16 ms of one
    # core per window at width 30 x 5 layers and about 2 ms at width 20 x 1
    # layer (measured on busy cores), and fit-apm must run 5 folds in about
    # two minutes on 2 cores. docs/fit-apm.md has the scores of both.
    model: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_MODEL))

    def to_params(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Hardware:
    """Where a fold trains. Not part of the fingerprint: folds trained on a
    cluster's GPUs merge with a merge run on a login node's CPU."""

    accelerator: str = "cpu"
    devices: str = "1"
    num_nodes: int = 1
    strategy: str = "auto"
    # One intra-op thread (torch and BLAS) by default: the network's matrices
    # are small (width 30), so extra threads gain little, and on cores shared
    # with other processes OpenMP's waiting threads made a training step 15x
    # slower (0.16 s vs 2.4 s for batch 64 on 2 busy cores, measured here).
    # 0: the libraries' defaults. Use --jobs for more cores.
    threads: int = 1
    jobs: int = 1  # folds trained at once, each in its own process (husformer.fit_apm)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


# --- metrics -------------------------------------------------------------------------


def classification_metrics(labels: np.ndarray, predictions: np.ndarray) -> dict[str, Any]:
    """Accuracy, macro-F1 over the three levels, and the confusion matrix (rows true)."""
    from sklearn.metrics import accuracy_score, confusion_matrix, f1_score

    classes = list(range(len(LABELS)))
    return {"accuracy": float(accuracy_score(labels, predictions)),
            "macro_f1": float(f1_score(labels, predictions, labels=classes, average="macro",
                                       zero_division=0)),
            "confusion_matrix": confusion_matrix(labels, predictions, labels=classes).tolist()}


def _mean_sd(values: list[float]) -> dict[str, Any]:
    array = np.asarray(values, dtype=np.float64)
    # Sample sd (ddof 1) over folds: the folds are a sample of possible splits.
    sd = float(array.std(ddof=1)) if len(array) > 1 else 0.0
    return {"mean": float(array.mean()), "sd": sd, "per_fold": [float(v) for v in array]}


# --- one fold ------------------------------------------------------------------------


def model_config(windows: WindowSet, settings: FitSettings) -> dict[str, Any]:
    """The network's config, as a plain dict, for this dataset's modalities."""
    from husformer.model import HusformerConfig

    shapes = {name: shape.to_json() for name, shape in windows.modalities.items()}
    labels = list(windows.manifest.get("info", {}).get("labels") or LABELS)
    return HusformerConfig.from_manifest(shapes, labels=labels, token_mode=settings.token_mode,
                                         **settings.model).to_dict()


def _focal_alpha(train_labels: np.ndarray) -> list[float]:
    """Per-class alpha, inversely proportional to the class's training frequency,
    normalised to sum to 1 (the published focal loss weights rare levels up)."""
    counts = np.bincount(train_labels, minlength=len(LABELS)).astype(np.float64)
    inverse = 1.0 / np.maximum(counts, 1.0)
    return (inverse / inverse.sum()).tolist()


def _quiet_lightning() -> None:
    import lightning  # noqa: F401  (its import sets its loggers' levels; set ours after)

    # Lightning's advice about worker processes does not apply: the tensors are
    # in memory and a worker would only add copies (husformer.datamodule).
    warnings.filterwarnings("ignore", ".*does not have many workers.*")
    warnings.filterwarnings("ignore", ".*number of training batches.*log_every_n_steps.*")
    warnings.filterwarnings("ignore", ".*isinstance.treespec, LeafSpec.*")
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logger = logging.getLogger(name)
        if _drop_tips not in logger.filters:
            logger.addFilter(_drop_tips)
    if is_quiet():
        for name in ("lightning.pytorch", "lightning.fabric", "lightning"):
            logging.getLogger(name).setLevel(logging.WARNING)


def _drop_tips(record: logging.LogRecord) -> bool:
    """Drop Lightning's advertisements for its cloud services."""
    return "Tip:" not in str(record.msg)


def _parse_devices(devices: str) -> int | str | list[int]:
    if devices == "auto":
        return devices
    if "," in devices:
        return [int(d) for d in devices.split(",") if d]
    try:
        return int(devices)
    except ValueError as err:
        raise InputError(f"--devices {devices!r}: expected a count, a list like 0,1, or auto") from err


def _predict(network, loader) -> np.ndarray:
    """Class probabilities of a loader's windows, on the CPU, in evaluation mode."""
    import torch

    network = network.to("cpu").eval()
    with torch.inference_mode():
        chunks = [torch.softmax(network(inputs), dim=-1).numpy() for inputs, _ in loader]
    return np.concatenate(chunks).astype(np.float64)


def predictions_table(windows: WindowSet, fold: Fold, probabilities: np.ndarray,
                      baseline_predictions: dict[str, np.ndarray]) -> pd.DataFrame:
    meta = windows.meta.iloc[fold.test]
    table = pd.DataFrame({"participant": meta["participant"].astype(str).to_numpy(),
                          "trial": meta["trial"].to_numpy().astype(np.int32),
                          "window": meta["window"].to_numpy().astype(np.int32),
                          "label": meta["label"].to_numpy().astype(np.int8),
                          "fold": np.full(len(meta), fold.index, dtype=np.int32)})
    for column, values in zip(PROBABILITY_COLUMNS, probabilities.T):
        table[column] = values.astype(np.float32)
    table["pred"] = probabilities.argmax(axis=1).astype(np.int8)
    levels = np.arange(len(LABELS), dtype=np.float64)
    table["expected_cwl"] = (probabilities @ levels).astype(np.float32)
    for name, column in BASELINE_COLUMNS.items():
        table[column] = baseline_predictions[name].astype(np.int8)
    return table


def train_fold(windows: WindowSet, fold: Fold, settings: FitSettings, folder: Path,
               hardware: Hardware | None = None) -> dict[str, Any]:
    """Train and evaluate one fold into ``folder``; return its metrics."""
    import torch

    hardware = hardware or Hardware()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _quiet_lightning()
    if hardware.threads <= 0:
        return _train_fold(windows, fold, settings, folder, hardware)
    from threadpoolctl import threadpool_limits

    threads_before = torch.get_num_threads()
    torch.set_num_threads(hardware.threads)
    try:
        # The BLAS under scikit-learn too: its logistic regression took 15 s of
        # CPU with the default threads on busy cores and 0.55 s with one (measured).
        with threadpool_limits(limits=hardware.threads):
            return _train_fold(windows, fold, settings, folder, hardware)
    finally:
        torch.set_num_threads(threads_before)


def _train_fold(windows: WindowSet, fold: Fold, settings: FitSettings, folder: Path,
                hardware: Hardware) -> dict[str, Any]:
    import lightning as L
    import torch
    from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger

    from husformer.datamodule import WindowDataModule
    from husformer.export import save_model
    from husformer.lightning_module import EpochWeights, HusformerModule

    L.seed_everything(settings.seed, workers=True, verbose=False)
    data = WindowDataModule(windows, fold.train, fold.val, fold.test,
                            batch_size=settings.batch_size, seed=settings.seed)
    data.setup("fit")
    focal_alpha = _focal_alpha(data.train_labels()) if settings.loss == "focal" else None
    module = HusformerModule(model_config(windows, settings), loss=settings.loss,
                             focal_alpha=focal_alpha, focal_gamma=settings.focal_gamma,
                             lr=settings.lr, optimizer=settings.optimizer,
                             weight_decay=settings.weight_decay,
                             label_smoothing=settings.label_smoothing,
                             gain_jitter=settings.gain_jitter,
                             offset_jitter=settings.offset_jitter,
                             modality_dropout=settings.modality_dropout)
    module.net.set_normalisation(data.normalisation)

    checkpoint_dir = folder / "checkpoints.tmp"
    monitor, mode = ("val_f1", "max") if settings.select_by == "f1" else ("val_loss", "min")
    best = ModelCheckpoint(dirpath=checkpoint_dir, filename="best", monitor=monitor,
                           mode=mode, save_top_k=1, save_weights_only=True)
    stopper = EarlyStopping(monitor=monitor, mode=mode, patience=settings.patience)
    train_batches = -(-len(fold.train) // settings.batch_size)
    keeper = EpochWeights(monitor, mode) if settings.average_best > 1 else None
    trainer = L.Trainer(
        max_epochs=settings.max_epochs, accelerator=hardware.accelerator,
        devices=_parse_devices(hardware.devices), num_nodes=hardware.num_nodes,
        strategy=hardware.strategy, deterministic=True,
        gradient_clip_val=settings.gradient_clip,
        callbacks=[best, stopper, *([keeper] if keeper else [])],
        logger=CSVLogger(save_dir=folder, name="logs", version=""),
        default_root_dir=folder, enable_progress_bar=not is_quiet(),
        enable_model_summary=False, num_sanity_val_steps=0,
        log_every_n_steps=max(1, min(50, train_batches)))
    # Lightning's progress bar writes to stdout, which belongs to the artifact path.
    with redirect_stdout(sys.stderr):
        trainer.fit(module, datamodule=data)
    if not trainer.is_global_zero:
        return {}
    state = torch.load(best.best_model_path, map_location="cpu", weights_only=True)
    module.load_state_dict(state["state_dict"])
    if keeper is not None:
        module.net.load_state_dict(keeper.average(settings.average_best))
    shutil.rmtree(checkpoint_dir, ignore_errors=True)
    participants = fold.participants(windows.meta)
    save_model(folder / "model.pt", module.net,
               info={"fold": fold.index, "split": settings.split, "seed": settings.seed,
                     "trained_on": participants["train"], "validated_on": participants["val"],
                     "held_out": participants["test"]})

    probabilities = _predict(module.net, data.predict_dataloader())
    outside = np.concatenate([fold.train, fold.val])
    rows = np.concatenate([outside, fold.test])
    features, _ = baselines.window_features(
        {name: array[rows] for name, array in windows.arrays.items()}, windows.modalities)
    labels = windows.meta["label"].to_numpy().astype(np.int64)
    # The baselines need no validation part, so they train on the fold's whole
    # training side (train + val): everything but the test windows.
    baseline_predictions = baselines.fit_predict(features[:len(outside)], labels[outside],
                                                 features[len(outside):], seed=settings.seed)
    table = predictions_table(windows, fold, probabilities, baseline_predictions)
    table.to_parquet(folder / "predictions.parquet", index=False)

    test_labels = labels[fold.test]
    metrics = {"fold": fold.index, "split": settings.split,
               "windows": {"train": int(len(fold.train)), "val": int(len(fold.val)),
                           "test": int(len(fold.test))},
               "participants": participants,
               "best_epoch": _best_epoch(folder, monitor),
               "epochs_run": int(trainer.current_epoch),
               "selected_by": monitor, "best_score": float(best.best_model_score),
               "husformer": classification_metrics(test_labels, table["pred"].to_numpy())}
    for name, column in BASELINE_COLUMNS.items():
        metrics[name] = classification_metrics(test_labels, table[column].to_numpy())
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def _best_epoch(folder: Path, monitor: str) -> int | None:
    """The epoch (from 0) that ModelCheckpoint kept, from the CSV log (the first
    of equal scores, as ModelCheckpoint keeps the first)."""
    curves = read_curves(folder)
    if curves.empty or monitor not in curves:
        return None
    return int(curves[monitor].idxmax() if monitor == "val_f1" else curves[monitor].idxmin())


def read_curves(folder: Path) -> pd.DataFrame:
    """Per-epoch train loss, val loss, val accuracy and val macro-F1 of one fold."""
    path = Path(folder) / "logs" / "metrics.csv"
    if not path.is_file():
        return pd.DataFrame()
    log = pd.read_csv(path)
    if "epoch" not in log:
        return pd.DataFrame()
    # Training and validation values of one epoch are logged on separate rows.
    return log.drop(columns=[c for c in ("step",) if c in log]).groupby("epoch").mean()


# --- the merge -----------------------------------------------------------------------


def merge_folds(fold_folders: list[Path], folder: Path, expected_windows: pd.DataFrame,
                settings: FitSettings) -> dict[str, Any]:
    """Build the whole cross-validation in ``folder`` from its fold folders.

    ``expected_windows`` holds the dataset's (participant, trial, window, label)
    rows: the merge refuses out-of-fold predictions that miss a window or give
    one twice.
    """
    folder = Path(folder)
    fold_metrics, tables = [], []
    for index, fold_folder in enumerate(fold_folders):
        metrics = json.loads((Path(fold_folder) / "metrics.json").read_text())
        if metrics["fold"] != index:
            raise InputError(f"{fold_folder}: holds fold {metrics['fold']}, expected fold {index}")
        fold_metrics.append(metrics)
        tables.append(pd.read_parquet(Path(fold_folder) / "predictions.parquet"))
    predictions = pd.concat(tables, ignore_index=True)
    _check_every_window_once(predictions, expected_windows)
    predictions = predictions.sort_values(["participant", "trial", "window"]).reset_index(drop=True)
    predictions[OOF_COLUMNS].to_parquet(folder / "oof.parquet", index=False)

    labels = predictions["label"].to_numpy()
    summary: dict[str, Any] = {"split": settings.split, "folds": len(fold_folders),
                               "windows": int(len(predictions)), "labels": list(LABELS)}
    for model in MODELS:
        column = "pred" if model == "husformer" else BASELINE_COLUMNS[model]
        pooled = classification_metrics(labels, predictions[column].to_numpy())
        summary[model] = {
            "accuracy": _mean_sd([m[model]["accuracy"] for m in fold_metrics]),
            "macro_f1": _mean_sd([m[model]["macro_f1"] for m in fold_metrics]),
            "confusion_matrix": pooled["confusion_matrix"],
            "pooled": {"accuracy": pooled["accuracy"], "macro_f1": pooled["macro_f1"]}}
    # docs/interfaces.md: the top-level confusion matrix is the APM's, rows true.
    summary["accuracy"] = summary["husformer"]["accuracy"]
    summary["macro_f1"] = summary["husformer"]["macro_f1"]
    summary["confusion_matrix"] = summary["husformer"]["confusion_matrix"]
    summary["fold_participants"] = [{"fold": m["fold"], **m["participants"]} for m in fold_metrics]
    summary["fold_windows"] = [{"fold": m["fold"], **m["windows"]} for m in fold_metrics]
    summary["best_epochs"] = [m["best_epoch"] for m in fold_metrics]
    (folder / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")

    for index, fold_folder in enumerate(fold_folders):
        shutil.copytree(fold_folder, folder / f"fold_{index}",
                        ignore=shutil.ignore_patterns("manifest.json"))
    plot_curves([read_curves(f) for f in fold_folders], folder / "curves.png", settings.split)
    return summary


def _check_every_window_once(predictions: pd.DataFrame, expected: pd.DataFrame) -> None:
    keys = ["participant", "trial", "window"]
    duplicated = predictions.duplicated(keys)
    if duplicated.any():
        row = predictions[duplicated].iloc[0]
        raise InputError(f"window {row['participant']}/{row['trial']}/{row['window']} is predicted "
                         "by more than one fold; the fold folders come from different splits")
    got = predictions[keys].astype({"participant": str}).merge(
        expected[keys].astype({"participant": str}), how="outer", indicator=True)
    if (got["_merge"] != "both").any():
        missing = int((got["_merge"] == "right_only").sum())
        extra = int((got["_merge"] == "left_only").sum())
        raise InputError(f"the folds' predictions miss {missing} and add {extra} windows of the "
                         "dataset; the fold folders do not match this dataset")


def plot_curves(curves: list[pd.DataFrame], path: Path, split: str) -> None:
    """Loss (train solid, val dashed) and val macro-F1 per epoch, one colour per fold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    figure, (loss_axis, f1_axis) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for index, fold_curves in enumerate(curves):
        colour = colours[index % len(colours)]
        if fold_curves.empty:
            continue
        epochs = fold_curves.index.to_numpy() + 1
        if "train_loss" in fold_curves:
            loss_axis.plot(epochs, fold_curves["train_loss"], color=colour, label=f"fold {index} train")
        if "val_loss" in fold_curves:
            loss_axis.plot(epochs, fold_curves["val_loss"], color=colour, linestyle="--",
                           label=f"fold {index} val")
        if "val_f1" in fold_curves:
            f1_axis.plot(epochs, fold_curves["val_f1"], color=colour, marker="o", markersize=3,
                         label=f"fold {index}")
    loss_axis.set(xlabel="epoch", ylabel="loss", title=f"loss ({split} split)")
    f1_axis.set(xlabel="epoch", ylabel="validation macro-F1", title="validation macro-F1",
                ylim=(0.0, 1.0))
    for axis in (loss_axis, f1_axis):
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))
    loss_axis.legend(fontsize=7, ncol=2)
    f1_axis.legend(fontsize=7)
    figure.savefig(path, dpi=100)
    plt.close(figure)
