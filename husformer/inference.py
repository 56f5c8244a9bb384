"""Inference with a saved APM of any registered architecture: one window, a
batch, or a live stream.

``load_pretrained(name_or_path)`` accepts a ``model.pt`` written by
`husformer.export.save_model`, a fit-apm artifact (its final model, trained
on every participant), a fit-apm fold folder, or a model-zoo name
(`husformer.zoo`); weights loaded by path are first checked against their
artifact's manifest (``verify=False`` for a file in no artifact). Everything
the predictor needs (architecture, modalities, shapes, rates, normalisation,
labels) comes from the file; nothing is unpickled
(``torch.load(..., weights_only=True)``) and nothing is re-derived.

Backends: ``"onnx"`` runs the model in ONNX Runtime (several times faster
than eager PyTorch for one window: its per-operator overhead is far lower, and
one window is nearly all overhead; docs/husformer.md has bench/apm.py's
figures); ``"torch"`` runs it eagerly; ``"auto"`` (the default) takes ONNX
Runtime when it is installed and the export succeeds, else torch.
Both give the same probabilities within 1e-4 (tested).
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from husformer.base import WindowModel
from husformer.config import cwl_levels, probability_columns
from husformer.export import MODEL_FILE, export_onnx, model_from_checkpoint, read_checkpoint
from husformer.fit_apm import FINAL_FOLDER
from mocas_tools.errors import InputError

BACKENDS = ("auto", "onnx", "torch")


class Predictor:
    """Class probabilities for windows of raw (unnormalised) values.

    ``predict_proba({name: (C, T)})`` -> (n_classes,);
    ``predict_proba({name: (B, C, T)})`` -> (B, n_classes), in the order of
    ``labels`` (the classes the model was trained on, least workload first);
    ``predict_frame`` the same as a table with a ``prob_<class>`` column each.
    """

    def __init__(self, model: WindowModel, backend: str = "auto", threads: int = 1,
                 onnx_path: Path | str | None = None, source: str = "model",
                 normalisation: str = "dataset") -> None:
        if backend not in BACKENDS:
            raise InputError(f"APM predictor: backend must be one of {BACKENDS}, "
                             f"got {backend!r}")
        self.model = model.eval()
        self.config = model.config
        self.labels: list[str] = list(self.config.labels)
        self.source = source
        self.threads = threads
        # "participant": trained on per-person standardised windows
        # (husformer.calibration); every prediction needs a person's Calibration.
        from husformer.settings import NORMALISATIONS

        if normalisation not in NORMALISATIONS:
            raise InputError(f"{source}: input normalisation {str(normalisation)[:40]!r} is not "
                             f"one of {', '.join(NORMALISATIONS)}")
        self.normalisation = normalisation
        self._shapes = [(m["name"], m["channels"], m["samples"]) for m in self.config.modalities]
        self._session = None
        if backend in ("auto", "onnx"):
            try:
                self._session = _onnx_session(model, threads, onnx_path)
            except Exception as err:  # noqa: BLE001 - any failure means "use torch"
                if backend == "onnx":
                    raise InputError(f"{source}: ONNX Runtime backend unavailable "
                                     f"({type(err).__name__}: {err})") from err
                warnings.warn(f"{source}: ONNX Runtime unavailable ({err}); using torch",
                              RuntimeWarning, stacklevel=2)
        self.backend = "onnx" if self._session is not None else "torch"
        self._input_names = [f"input_{i}" for i in range(len(self._shapes))]
        if self._session is not None and onnx_path is not None:
            self._check_shipped_onnx(onnx_path)

    def _check_shipped_onnx(self, onnx_path: Path | str) -> None:
        """A shipped ONNX graph must give the weights' probabilities: one exported
        from other weights (a re-registered file) is refused, not used as is."""
        from husformer.zoo import GOLDEN_TOLERANCE, golden_input

        golden = golden_input(self.model)
        arrays = [np.ascontiguousarray(golden[name]) for name, _, _ in self._shapes]
        try:
            shipped = self._session.run(None, dict(zip(self._input_names, arrays)))[0]
        except Exception as err:  # onnxruntime raises its own types for a foreign graph
            raise InputError(f"{onnx_path}: the ONNX graph does not take this model's inputs "
                             f"({type(err).__name__})") from err
        with torch.inference_mode():
            weights = torch.softmax(self.model.forward_tensors(
                *(torch.from_numpy(a) for a in arrays)), dim=-1).numpy()
        error = float(np.abs(shipped - weights).max())
        if not error <= GOLDEN_TOLERANCE:
            raise InputError(f"{onnx_path}: the ONNX graph disagrees with the model's weights "
                             f"by {error:.2g} in probability on the golden input (over "
                             f"{GOLDEN_TOLERANCE}); register the model again from its weights")

    @property
    def modality_names(self) -> list[str]:
        return [name for name, _, _ in self._shapes]

    def _arrays(self, window: Mapping[str, Any]) -> tuple[list[np.ndarray], bool]:
        if not isinstance(window, Mapping):
            raise InputError("predict_proba: give a dict of modality name -> array")
        arrays, single = [], None
        for name, channels, samples in self._shapes:
            if name not in window:
                raise InputError(f"predict_proba: missing modality {name!r} "
                                 f"(the model takes {self.modality_names})")
            array = np.asarray(window[name], dtype=np.float32)
            is_single = array.ndim == 2
            if array.shape[-2:] != (channels, samples) or array.ndim not in (2, 3):
                raise InputError(f"predict_proba: modality {name!r} must be ({channels}, "
                                 f"{samples}) or (B, {channels}, {samples}), got {array.shape}")
            if single is not None and is_single != single:
                raise InputError("predict_proba: mix of single windows and batches")
            single = is_single
            arrays.append(array[None] if is_single else array)
        batch_sizes = {array.shape[0] for array in arrays}
        if len(batch_sizes) != 1:
            raise InputError(f"predict_proba: modalities have different batch sizes {batch_sizes}")
        for (name, _, _), array in zip(self._shapes, arrays):
            if not np.isfinite(array).all():
                raise InputError(f"predict_proba: modality {name!r} has NaN or infinite values")
        return [np.ascontiguousarray(array) for array in arrays], bool(single)

    def _proba(self, arrays: list[np.ndarray]) -> np.ndarray:
        if arrays[0].shape[0] == 0:
            return np.zeros((0, len(self.labels)), dtype=np.float32)
        if self._session is not None:
            return self._session.run(None, dict(zip(self._input_names, arrays)))[0]
        with torch.inference_mode():
            logits = self.model.forward_tensors(*(torch.from_numpy(a) for a in arrays))
            return torch.softmax(logits, dim=-1).numpy()

    def calibrate(self, windows: Mapping[str, Any]):
        """A `husformer.calibration.Calibration` of one person from their
        unlabelled windows {modality: (N, C, T)} (raw values, the model's
        shapes), for ``predict_proba(..., calibration=)``."""
        from husformer.calibration import Calibration

        arrays, _ = self._arrays(windows)
        return Calibration.of(dict(zip(self.modality_names, arrays)))

    def _calibrated(self, window: Mapping[str, Any], calibration) -> Mapping[str, Any]:
        if self.normalisation == "dataset":
            if calibration is not None:
                raise InputError(f"{self.source}: this APM normalises with its training "
                                 "statistics; it takes no calibration")
            return window
        if calibration is None:
            raise InputError(f"{self.source}: this APM was trained with per-participant "
                             "normalisation; give calibration=predictor.calibrate(<the "
                             "person's unlabelled windows>)")
        if not isinstance(window, Mapping):
            raise InputError("predict_proba: give a dict of modality name -> array")
        return calibration.apply({name: window[name] for name in self.modality_names
                                  if name in window})

    def predict_proba(self, window: Mapping[str, Any], calibration=None) -> np.ndarray:
        arrays, single = self._arrays(self._calibrated(window, calibration))
        proba = self._proba(arrays)
        return proba[0] if single else proba

    @property
    def probability_columns(self) -> list[str]:
        """``prob_<class>`` for each class, as in fit-apm's oof.parquet."""
        return probability_columns(self.labels)

    def predict_frame(self, window: Mapping[str, Any], calibration=None) -> pd.DataFrame:
        """`predict_proba` as a DataFrame: one row per window, one
        ``prob_<class>`` column per class."""
        proba = np.atleast_2d(self.predict_proba(window, calibration))
        return pd.DataFrame(proba, columns=self.probability_columns)

    def predict_dataset(self, dataset: Path | str, batch_windows: int = 256) -> pd.DataFrame:
        """Every window of a prepared dataset (a prepare artifact folder), read
        from disk a batch at a time (`mocas_tools.window_store`), so that what
        is held grows with a batch, not with the dataset: one row per window,
        ``participant``, ``trial``, ``window`` and a ``prob_<class>`` column
        per class, in `mocas_tools.windows.read_windows`' order. A model
        trained on per-participant normalisation calibrates each participant
        on all of their windows in the dataset
        (`husformer.calibration.by_participant_on_disk`)."""
        from husformer.calibration import by_participant_on_disk
        from mocas_tools.window_store import WindowStore

        if not (isinstance(batch_windows, int) and batch_windows >= 1):
            raise InputError(f"predict_dataset: batch_windows {batch_windows!r}: must be an "
                             "int >= 1")
        with WindowStore.from_dataset(dataset, modalities=self.modality_names) as store:
            source = (by_participant_on_disk(store) if self.normalisation == "participant"
                      else store)
            try:
                # Standardised already (a participant model) or raw (the network's own
                # statistics): either way what the network takes, as predict_proba gives it.
                proba = [self._proba(self._arrays(arrays)[0])
                         for _, arrays in source.chunks(batch_windows)]
            finally:
                if source is not store:
                    source.close()
            keys = store.meta[["participant", "trial", "window"]].reset_index(drop=True)
        values = (np.concatenate(proba) if proba
                  else np.zeros((0, len(self.labels)), dtype=np.float32))
        return pd.concat([keys, pd.DataFrame(values, columns=self.probability_columns)], axis=1)

    def predict(self, window: Mapping[str, Any], calibration=None) -> np.ndarray | int:
        """The most probable class index (0 = labels[0], ...)."""
        proba = self.predict_proba(window, calibration)
        return int(proba.argmax()) if proba.ndim == 1 else proba.argmax(axis=1)

    def expected_level(self, window: Mapping[str, Any], calibration=None
                       ) -> np.ndarray | float:
        """The expected CWL (0..2): each class's place on the scale
        (`husformer.config.cwl_levels`; 0, 1, 2 for low, medium, high) times its
        probability, summed, as fit-apm's expected_cwl."""
        proba = self.predict_proba(window, calibration)
        value = proba @ cwl_levels(proba.shape[-1])
        return float(value) if proba.ndim == 1 else value

    def stream(self, native_rates: Mapping[str, float] | None = None, **options: Any):
        """A `husformer.streaming.StreamingPredictor` on this predictor:
        ``native_rates`` {modality: Hz} of the samples to push (default: the
        model's rates); ``output_hz``, ``backlog_s``, ``stale_after_s``,
        ``origin_s``, ``gap_tolerance_s``, ``calibration`` as there."""
        from husformer.streaming import StreamingPredictor

        return StreamingPredictor(self, native_rates, **options)


def _onnx_session(model: WindowModel, threads: int, onnx_path: Path | str | None):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    if onnx_path is None:
        # Exported in memory: nothing is written next to a user's checkpoint.
        buffer = io.BytesIO()
        export_onnx(model, buffer)
        source: Any = buffer.getvalue()
    else:
        source = str(onnx_path)
    return onnxruntime.InferenceSession(source, options, providers=["CPUExecutionProvider"])


def resolve(name_or_path: str | Path, zoo_root: Path | str | None = None, verify: bool = True
            ) -> tuple[Path, Path | None]:
    """(model.pt, shipped ONNX file or None) for a path, a fit-apm artifact
    (its final model), a fold folder or a zoo name; a path's model.pt is
    checked against the manifest of the artifact that holds it
    (`mocas_tools.artifacts.verify_file`; one in no artifact needs
    ``verify=False``)."""
    from husformer import zoo
    from mocas_tools.artifacts import verify_file
    from mocas_tools.zoo import resolve_name_or_path

    kind, path = resolve_name_or_path(name_or_path, root=zoo_root)
    if kind == "zoo":
        files = zoo.fetch(str(name_or_path), kind="apm", root=zoo_root)
        return files["model"], files.get("onnx")
    if path.is_file():
        verify_file(path, required=verify)
        return path, None
    if path.is_dir():
        for candidate in (path / MODEL_FILE, path / FINAL_FOLDER / MODEL_FILE):
            if candidate.is_file():
                verify_file(candidate, required=verify)
                return candidate, None
        folds = sorted(p.relative_to(path).as_posix() for p in path.glob(f"*/{MODEL_FILE}"))
        hint = (f"; it has {folds} (a fit-apm artifact without a final model, from "
                "--no-final-model or an older awac: pick one fold folder)") if folds else ""
        raise InputError(f"{path}: folder holds no {MODEL_FILE}{hint}")
    known = ", ".join(zoo.model_names(kind="apm", root=zoo_root)) or "none"
    raise InputError(f"{name_or_path}: not a model file, a fit-apm artifact or fold folder, "
                     f"or a zoo model name (zoo APMs: {known})")


def load_pretrained(name_or_path: str | Path, backend: str = "auto", threads: int = 1,
                    zoo_root: Path | str | None = None, verify: bool = True) -> Predictor:
    """A `Predictor` for a model.pt, a fit-apm artifact (its final model), a
    fit-apm fold folder or a zoo name.

    ``threads``: intra-op threads of the ONNX Runtime session (1 keeps one
    predictor on one core; torch's thread count is the process's own).
    ``zoo_root``: look names up in this zoo folder (default: the installed
    zoo, or $AWAC_ZOO_DIR). ``verify``: a path's weights are checked against
    their artifact's manifest (a zoo model's against the registry) before
    loading; False loads a model.pt that is in no artifact, unchecked.
    """
    model_path, onnx_path = resolve(name_or_path, zoo_root, verify)
    checkpoint = read_checkpoint(model_path)
    model = model_from_checkpoint(checkpoint, str(model_path))
    info = checkpoint.get("info") or {}
    if not isinstance(info, Mapping):
        raise InputError(f"{model_path}: the model's info is a {type(info).__name__}, "
                         "not a mapping")
    normalisation = info.get("input_normalisation", "dataset")
    return Predictor(model, backend=backend, threads=threads, onnx_path=onnx_path,
                     source=str(name_or_path), normalisation=normalisation)
