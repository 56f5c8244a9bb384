"""The model zoo's APM kind (`APM_KIND`): an APM of any registered
architecture, with files ``model`` (husformer.export format), ``onnx`` and
``golden`` (``.npz``: an input and the model's probabilities for it), made
from a fit-apm artifact (`add_fit_apm`) or a model (`add_model`), checked by
its golden output (`check_golden`).

The registry itself (names, entries, sha256-verified `fetch`, `add_files`,
`add_artifact`, licences) is `mocas_tools.zoo`, shared with the allocator's
policies; it is re-exported here so ``husformer.zoo.fetch`` and friends keep
working.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from husformer.fit_apm import FINAL_FOLDER, STAGE
from mocas_tools.errors import InputError
from mocas_tools.zoo import (KINDS, NAME_PATTERN, REGISTRY_FILE, REGISTRY_VERSION,
                             SOURCE_ZOO, ZOO_ENV, Card, Kind, add_artifact, add_files, fetch,
                             get_entry, is_model_name, load_registry, model_names, source_zoo,
                             zoo_root)

__all__ = [  # the generic registry (re-exported), then the APM parts
    "KINDS", "NAME_PATTERN", "REGISTRY_FILE", "REGISTRY_VERSION", "SOURCE_ZOO", "ZOO_ENV",
    "add_files", "fetch", "get_entry", "is_model_name", "load_registry", "model_names",
    "source_zoo", "zoo_root",
    "GOLDEN_OUTPUT", "GOLDEN_TOLERANCE", "golden_input", "add_model", "load_golden",
    "check_golden", "golden_calibration", "add_fit_apm", "listed_models", "APM_KIND",
]

GOLDEN_OUTPUT = "__proba__"  # key of the stored output in golden.npz
GOLDEN_TOLERANCE = 1e-4


def golden_input(model, seed: int = 0, batch: int = 4) -> dict[str, np.ndarray]:
    """A reproducible input in the model's own value range: each channel
    drawn around its training mean with its training spread."""
    rng = np.random.default_rng(seed)
    stats = model.normalisation()
    window = {}
    for modality in model.config.modalities:
        mean, std = stats[modality["name"]]
        noise = rng.standard_normal((batch, modality["channels"], modality["samples"]))
        window[modality["name"]] = (mean[None, :, None] + std[None, :, None] * noise
                                    ).astype(np.float32)
    return window


def add_model(name: str, model, *, trained_on: Mapping[str, Any], metrics: Mapping[str, Any],
              licence: str, description: str = "", root: Path | str | None = None,
              golden: Mapping[str, np.ndarray] | None = None, overwrite: bool = False,
              info: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Put an APM (any registered architecture) into the zoo: its weights
    (husformer.export format, with ``info`` as the checkpoint's metadata), its
    ONNX graph, and a golden input with the output this model gives for it."""
    import tempfile

    with tempfile.TemporaryDirectory() as scratch:
        return add_files(name, "apm", _model_files(model, Path(scratch), golden, info),
                         trained_on=trained_on, metrics=metrics, licence=licence,
                         description=description, root=root, overwrite=overwrite)


def _model_files(model, folder: Path, golden: Mapping[str, np.ndarray] | None = None,
                 info: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """An APM's zoo files, written into ``folder``, by role."""
    import torch

    from husformer.export import export_onnx, save_model

    golden = dict(golden) if golden is not None else golden_input(model)
    model.eval()
    with torch.inference_mode():
        proba = torch.softmax(model(
            {key: torch.from_numpy(np.asarray(value, np.float32)) for key, value in golden.items()}
        ), dim=-1).numpy()
    if GOLDEN_OUTPUT in golden:
        raise InputError(f"golden input may not use the key {GOLDEN_OUTPUT!r}")
    save_model(folder / "model.pt", model, info=info)
    export_onnx(model, folder / "model.onnx")
    np.savez(folder / "golden.npz", **golden, **{GOLDEN_OUTPUT: proba})
    return {"model": folder / "model.pt", "onnx": folder / "model.onnx",
            "golden": folder / "golden.npz"}


def load_golden(path: Path | str) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(input per modality, stored probabilities) of a golden file."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            arrays = {key: stored[key] for key in stored.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        # ValueError: an object array, which only unpickling could read.
        raise InputError(f"{path}: not a golden file of plain arrays "
                         f"({type(err).__name__}: {' '.join(str(err).split())[:200]})") from err
    if GOLDEN_OUTPUT not in arrays:
        raise InputError(f"{path}: golden file without stored output")
    return {k: v for k, v in arrays.items() if k != GOLDEN_OUTPUT}, arrays[GOLDEN_OUTPUT]


def golden_calibration(predictor, window: Mapping[str, np.ndarray]):
    """The calibration a golden input is predicted with: none for a model of
    dataset statistics; for one of per-person statistics, one that leaves the
    input as it is, since the golden output is the network's on that input
    itself (add_model): it stands for one person's standardised windows."""
    if predictor.normalisation != "participant":
        return None
    from husformer.calibration import Calibration

    return Calibration.identity({key: value.shape[-2] for key, value in window.items()})


def check_golden(name: str, root: Path | str | None = None, backend: str = "auto") -> float:
    """Largest difference between the stored golden output and what the
    loaded model gives now; InputError when above GOLDEN_TOLERANCE."""
    from husformer.inference import load_pretrained

    files = fetch(name, kind="apm", root=root)
    if "golden" not in files:
        raise InputError(f"zoo model {name!r} has no golden file")
    window, expected = load_golden(files["golden"])
    predictor = load_pretrained(name, backend=backend, zoo_root=root)
    error = float(np.abs(predictor.predict_proba(window, golden_calibration(predictor, window))
                         - expected).max())
    if error > GOLDEN_TOLERANCE:
        raise InputError(f"zoo model {name!r}: output differs from its golden output by "
                         f"{error:.2e} (> {GOLDEN_TOLERANCE})")
    return error


def _metric_summary(values: Mapping[str, Any]) -> dict[str, float]:
    return {"mean": float(values["mean"]), "sd": float(values["sd"])}


def listed_models(manifest: Mapping[str, Any]) -> dict[str, str]:
    """The models a verified fit-apm manifest lists, by selector: ``fold_K``
    for ``fold_K/model.pt``, and the folder's name for any other
    ``<folder>/model.pt`` (``final``: the final model on all participants)."""
    return {name.rsplit("/", 1)[0]: name for name in sorted(manifest.get("files", {}))
            if name.count("/") == 1 and name.endswith("/model.pt")}


def add_fit_apm(name: str, apm_folder: Path | str, fold: int | None = None, *,
                root: Path | str | None = None, description: str = "",
                licence: str | None = None, overwrite: bool = False) -> dict[str, Any]:
    """Register a fit-apm artifact's (verified) final model, trained on every
    participant, or with ``fold`` that fold's model (either one its manifest
    lists), as an APM zoo model (`fit_apm_card` says what it records).
    ``licence`` defaults to the synthetic data's licence for a simulated
    cohort, and to a note that the terms are unstated otherwise."""
    return add_artifact(name, "apm", apm_folder, fold=fold, root=root, description=description,
                        licence=licence, overwrite=overwrite)


def _fit_apm_metrics(manifest: Mapping[str, Any], part: str, fold: int | None) -> dict[str, Any]:
    """The metrics an entry records from the artifact's metrics.json and its
    model's folder (``final/`` or ``fold_K/``)."""
    from husformer.cv import model_metrics, model_name
    from mocas_tools.artifacts import listed_path

    overall = json.loads(listed_path(manifest, "metrics.json").read_text())
    metrics = {
        "architecture": model_name(overall),
        "split": overall["split"], "folds": int(overall["folds"]),
        "cv_macro_f1": _metric_summary(model_metrics(overall)["macro_f1"]),
        "cv_accuracy": _metric_summary(model_metrics(overall)["accuracy"]),
        # Over the dataset's classes; an older artifact's metrics.json has neither.
        **{f"cv_{key}": _metric_summary(overall[key]) for key in ("balanced_accuracy", "auroc")
           if isinstance(overall.get(key), dict)},
        "baselines_cv_macro_f1": {
            model: _metric_summary(overall[model]["macro_f1"])
            for model in ("majority", "logistic_regression") if model in overall},
    }
    own = json.loads(listed_path(manifest, f"{part}/metrics.json").read_text())
    if fold is None:
        metrics["final"] = {"epochs": int(own["epochs"]), "windows": int(own["windows"]),
                            "participants": list(own["trained_on"])}
    else:
        metrics["fold"] = int(fold)
        metrics["fold_test"] = {
            "accuracy": float(model_metrics(own)["accuracy"]),
            "macro_f1": float(model_metrics(own)["macro_f1"]),
            "windows": int(own["windows"]["test"]),
            "participants": list(own["participants"]["test"])}
    return metrics


def fit_apm_card(folder: Path, manifest: Mapping[str, Any], cache: dict, scratch: Path,
                 fold: int | None = None) -> Card:
    """The card of a fit-apm artifact's final model (or ``fold``'s): its
    architecture, its classes (``labels``), the CV macro-F1 and accuracy (mean,
    sd over folds) of the artifact's split, a fold's own test metrics, and the
    data it was trained on (mocas_tools.zoo.data_origin: an awac simulate
    cohort, or a user's own recordings by their content fingerprint)."""
    from husformer.export import model_from_checkpoint, read_checkpoint
    from mocas_tools.artifacts import listed_path
    from mocas_tools.zoo import data_origin, input_manifest, is_synthetic, recorded

    models = listed_models(manifest)
    part = FINAL_FOLDER if fold is None else f"fold_{fold}"
    if part not in models:
        folds = manifest.get("info", {}).get("folds", "?")
        what = ("no final model (fit-apm ran with --no-final-model, or an older awac made "
                "it): give --fold K" if fold is None else
                f"no fold_{fold}/model.pt (the artifact has {folds} folds)")
        raise InputError(f"{folder}: its manifest lists {what}; it lists "
                         f"{', '.join(models) or 'no model'}")
    model_path = listed_path(manifest, models[part])
    metrics = recorded(folder, f"metrics.json of the artifact or of {part}",
                       lambda: _fit_apm_metrics(manifest, part, fold))
    origin = data_origin(input_manifest(folder, "dataset", "prepare", cache=cache), cache)
    checkpoint = read_checkpoint(model_path)
    info = checkpoint.get("info", {})
    model = model_from_checkpoint(checkpoint, str(model_path))
    # The classes the model's outputs are, in order (the dataset's, least workload first).
    metrics["labels"] = list(model.config.labels)
    which = (f"the final model on all participants (CV over {metrics['folds']} folds, "
             f"{metrics['split']} split)" if fold is None else
             f"fold {fold} of {metrics['folds']} ({metrics['split']} split)")
    data = (f"the {origin['preset']} synthetic cohort" if is_synthetic(origin)
            else origin["data"])
    return Card(
        files=_model_files(model, scratch, info=info), metrics=metrics, origin=origin,
        trained_on={
            "fold_train_participants": list(info.get("trained_on", [])),
            "fold_val_participants": list(info.get("validated_on", [])),
            "fit_apm_params": {key: value for key, value in manifest["params"].items()
                               if isinstance(value, (int, float, str, bool, dict))}},
        description=(f"{model.config.display_name}, {which}, trained on {data} "  # "LF-LSTM", ...
                     f"(classes {', '.join(model.config.labels)})"))


def _check(name: str, files: Mapping[str, Path], root: Path | str | None) -> str | None:
    if "golden" not in files:
        return None
    return (f"{name}: golden output reproduced (max abs difference "
            f"{check_golden(name, root=root):.2e})")


def _headline(metrics: Mapping[str, Any]) -> str:
    f1 = metrics["cv_macro_f1"]
    text = (f"{metrics.get('architecture', 'husformer')},macro_f1={f1['mean']:.3f}±"
            f"{f1['sd']:.3f} ({metrics['split']} CV, {metrics['folds']} folds)")
    if "fold" in metrics:
        return f"{text},fold{metrics['fold']}_test_macro_f1={metrics['fold_test']['macro_f1']:.3f}"
    return f"{text},final model ({metrics['final']['epochs']} epochs, all participants)"


APM_KIND = Kind(name="apm", stage=STAGE, roles=("model",), people="recordings of people",
                card=fit_apm_card, check=_check, headline=_headline)
