"""The typed settings of one fit-apm run (`FitSettings`: what decides the
result, the artifact's params) and of where it trains (`Hardware`: not part
of the fingerprint). Each field is declared once, with its help and checks
(`mocas_tools.settings.setting`); ``awac fit-apm``'s options are derived from
these fields and from the chosen architecture's config fields
(`awac.cli.add_settings_options`), and `husformer.lightning_module` reads its
training settings from a `FitSettings`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from husformer import architectures
from mocas_tools.errors import InputError
from mocas_tools.settings import SettingError, check_settings, check_values, setting

# How folds are made (husformer.folds).
SPLITS = ("participant", "window")
LOSSES = ("ce", "focal")
CLASS_WEIGHTS = ("none", "balanced")
OPTIMIZERS = ("adam", "adamw")
SELECT_BY = ("loss", "f1")
NORMALISATIONS = ("dataset", "participant")  # husformer.calibration's
# Config fields a dataset decides, never an option.
DATA_FIELDS = ("modalities", "n_classes", "labels")


@dataclass(kw_only=True)
class FitSettings:
    """Everything that decides a fit-apm run's result (the artifact's params)."""

    model: str = setting("husformer", "APM architecture (registered in husformer.architectures)")
    folds: int = setting(5, "number of folds", minimum=2)
    split: str = setting("participant", "group folds by participant, or split windows "
                         "(the published protocol, which leaks participants)", choices=SPLITS)
    seed: int = setting(0, "random seed")
    max_epochs: int = setting(6, "epochs at most per fold", minimum=1)
    patience: int = setting(2, "stop a fold after this many epochs without a better "
                            "validation score", minimum=0)
    batch_size: int = setting(64, "training batch size", minimum=1)
    # What picks the best epoch and stops a fold: the validation loss (smooth,
    # and it favours calibrated probabilities, which the HPM reads through
    # expected_cwl) or the validation macro-F1.
    select_by: str = setting("loss", "validation metric that picks a fold's best epoch and "
                             "stops it", choices=SELECT_BY)
    loss: str = setting("ce", "cross entropy, or focal loss (alpha: inverse class frequency)",
                        choices=LOSSES)
    focal_gamma: float = setting(3.0, "focal loss gamma", minimum=0)
    # For a study whose classes are far from even: with unweighted cross entropy
    # the lowest validation loss can be a model that calls nearly every window
    # the majority class (docs/benchmarks.md).
    class_weight: str = setting("none", "cross entropy's class weights: none, or balanced "
                                "(each class by the inverse of its training frequency, "
                                "scikit-learn's 'balanced'), in the training and the "
                                "validation loss", choices=CLASS_WEIGHTS)
    lr: float = setting(1e-3, "learning rate", above=0)
    lr_factor: float = setting(0.5, "ReduceLROnPlateau factor on the validation loss",
                               above=0, below=1)
    lr_patience: int = setting(2, "ReduceLROnPlateau patience (epochs)", minimum=0)
    gradient_clip: float = setting(0.8, "gradient norm clipping (0: none)", minimum=0)
    optimizer: str = setting("adam", "Adam (weight decay as L2 in the gradient, the original) "
                             "or AdamW (decoupled weight decay)", choices=OPTIMIZERS)
    weight_decay: float = setting(0.0, "weight decay", minimum=0)
    label_smoothing: float = setting(0.0, "label smoothing of the training cross entropy",
                                     minimum=0, below=1)
    # Training-time augmentation (husformer.lightning_module.APMModule.augment);
    # whole-modality dropout on by default, from the measurements in docs/fit-apm.md.
    gain_jitter: float = setting(0.0, "training augmentation: per-window, per-channel gain "
                                 "1 + N(0, x)", minimum=0)
    offset_jitter: float = setting(0.0, "training augmentation: per-window, per-channel "
                                   "offset of N(0, x) training sds", minimum=0)
    modality_dropout: float = setting(0.15, "training augmentation: probability that a "
                                      "window's modality is blanked (set to its training "
                                      "mean), as a failed sensor", minimum=0, below=1)
    average_best: int = setting(1, "final network of a fold: the mean weights of its N best "
                                "epochs by the validation metric (1: the best epoch's)",
                                minimum=1, metavar="N")
    # Before the network's own per-channel statistics (husformer.calibration);
    # "participant" needs a calibration of each new person at inference.
    normalisation: str = setting("dataset", "input statistics of the whole training part, or "
                                 "each participant's own windows first (a calibration step: "
                                 "the predictor then needs the person's unlabelled windows)",
                                 choices=NORMALISATIONS)
    final_model: bool = setting(True, "after the folds, train the final model on every window "
                                "for the median of their best epochs (the model to deploy); "
                                "--no-final-model: cross-validation only")
    # Overrides of the architecture's config, on top of its fit defaults
    # (husformer.architectures); given on the command line as --<model>.<field>.
    model_options: dict[str, Any] = setting({}, cli=False)

    def __post_init__(self) -> None:
        check_settings(self)
        entry = architectures.get(self.model)
        check_values(entry.config_class, self.model_options, owner=f"{self.model} option")
        data = sorted(set(self.model_options) & set(DATA_FIELDS))
        if data:
            raise InputError(f"{self.model} options {data}: set by the dataset, not an option")
        if self.class_weight != "none" and self.loss != "ce":
            raise SettingError("class_weight", self.class_weight,
                               f"weights the cross entropy; loss {self.loss} weights its "
                               "classes by its own alpha")

    def model_values(self) -> dict[str, Any]:
        """The architecture's config overrides this run trains with: its fit
        defaults, then ``model_options``."""
        return {**architectures.get(self.model).fit_defaults, **self.model_options}

    def to_params(self) -> dict[str, Any]:
        """Plain values for the fingerprint and the checkpoint: the model's
        overrides resolved, so a changed fit default changes the fingerprint."""
        params = asdict(self)
        params["model_options"] = self.model_values()
        if params["normalisation"] == "dataset":
            # The default, left out so that runs from before the setting keep
            # their fingerprints.
            del params["normalisation"]
        if params["class_weight"] == "none":
            del params["class_weight"]  # the default, left out for the same reason
        return params

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> FitSettings:
        return cls(**params)


@dataclass(kw_only=True)
class Hardware:
    """Where a fold trains. Not part of the fingerprint: folds trained on a
    cluster's GPUs merge with a merge run on a login node's CPU."""

    accelerator: str = setting("cpu", "Lightning accelerator: cpu, gpu, auto ...")
    devices: str = setting("1", "Lightning devices: a count, a list like 0,1, or auto")
    num_nodes: int = setting(1, "machines", minimum=1)
    strategy: str = setting("auto", "Lightning strategy: auto, ddp ...")
    # One intra-op thread (torch and BLAS) by default: the networks' matrices
    # are small, so extra threads gain little, and on cores shared with other
    # processes OpenMP's waiting threads made a training step many times
    # slower (docs/fit-apm.md). 0: the libraries' defaults.
    threads: int = setting(1, "torch and BLAS intra-op threads while training (0: the "
                           "libraries' default)", minimum=0)
    jobs: int = setting(0, "folds trained at once, in separate processes; 0: one per usable "
                        "core on --accelerator cpu, else 1", minimum=0)

    def __post_init__(self) -> None:
        check_settings(self)
        if self.jobs == 0:
            self.jobs = _usable_cores() if self.accelerator == "cpu" else 1
        if self.distributed and self.jobs > 1:
            # Every rank must run the folds' fits in one order: one fold at a time.
            self.jobs = 1

    @property
    def distributed(self) -> bool:
        return self.devices not in ("1", "auto") or self.num_nodes > 1 or self.strategy != "auto"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _usable_cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
