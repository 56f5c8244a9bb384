"""The network side of every APM architecture: the protocol (`WindowModel`)
the rest of awac uses.

An architecture is a config dataclass (a `husformer.config.ModelConfig`:
plain JSON values, ``to_dict``/``from_dict``) and an ``nn.Module`` built from
it (a `WindowModel`): ``forward({modality: (B, C, T) tensor}) -> (B, n_classes)``
logits on raw values. The model normalises its inputs itself, with per-channel
statistics held as buffers (`set_normalisation`), so a saved model needs
nothing else; ``forward_tensors(*windows)`` is the same computation with the
windows as positional tensors in model order, which ONNX export traces and
the predictor calls. Architectures register by name in
`husformer.architectures`; training, saving, export, prediction and the zoo
use only what is here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from husformer.config import ModelConfig, labels_field  # noqa: F401  (labels_field: for configs)
from mocas_tools.errors import InputError

# A channel whose training-set standard deviation is below this is constant:
# it is centred but not scaled (dividing by ~0 would blow it up).
MIN_STD = 1e-6


class InputNormaliser(nn.Module):
    """A modality's per-channel training mean and sd, as buffers
    ``input_mean`` and ``input_std`` (saved with the weights)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.channels = channels
        self.register_buffer("input_mean", torch.zeros(channels))
        self.register_buffer("input_std", torch.ones(channels))

    def normalise(self, window: Tensor) -> Tensor:
        """(B, C, T) raw -> standardised per channel."""
        return (window - self.input_mean[:, None]) / self.input_std[:, None]


class WindowModel(nn.Module):
    """Base of every APM network: the protocol the rest of awac uses.

    A subclass builds its layers from ``config`` and implements
    `forward_tensors`; it keeps one `InputNormaliser` per modality, in model
    order, and says where with `normalisers` (Husformer's live inside its
    per-modality input modules, so its state-dict keys stay as they were).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.names = config.modality_names
        self._shapes = [(m["channels"], m["samples"]) for m in config.modalities]

    def normalisers(self) -> list[InputNormaliser]:
        raise NotImplementedError

    def forward_tensors(self, *windows: Tensor) -> Tensor:
        """(B, n_classes) logits from raw windows, one positional (B, C, T)
        tensor per modality in model order."""
        raise NotImplementedError

    # -- normalisation ----------------------------------------------------
    def set_normalisation(self, stats: Mapping[str, tuple[Any, Any]]) -> None:
        """Set each modality's per-channel mean and std (from a training set).

        ``stats[name] = (mean[C], std[C])``; every modality must be given. A
        std below MIN_STD (a constant channel) is replaced by 1.
        """
        missing = [name for name in self.names if name not in stats]
        if missing:
            raise InputError(f"set_normalisation: no statistics for modalities {missing}")
        for name, module in zip(self.names, self.normalisers()):
            mean, std = (np.asarray(value, dtype=np.float64).reshape(-1) for value in stats[name])
            if mean.shape != (module.channels,) or std.shape != (module.channels,):
                raise InputError(f"set_normalisation: modality {name!r} has {module.channels} "
                                 f"channels, got mean {mean.shape} and std {std.shape}")
            if not (np.isfinite(mean).all() and np.isfinite(std).all()) or (std < 0).any():
                raise InputError(f"set_normalisation: modality {name!r} has non-finite "
                                 "or negative statistics")
            std = np.where(std < MIN_STD, 1.0, std)
            module.input_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            module.input_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def normalisation(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{modality: (mean[C], std[C])} as numpy copies."""
        return {name: (module.input_mean.cpu().numpy().copy(),
                       module.input_std.cpu().numpy().copy())
                for name, module in zip(self.names, self.normalisers())}

    def input_statistics(self) -> dict[str, tuple[Tensor, Tensor]]:
        """{modality: (mean[C], std[C])} as the model's own tensors (on its
        device), for training-time augmentation in raw units."""
        return {name: (module.input_mean, module.input_std)
                for name, module in zip(self.names, self.normalisers())}

    # -- forward ----------------------------------------------------------
    def check_inputs(self, inputs: Mapping[str, Tensor]) -> list[Tensor]:
        """The windows of ``inputs`` in model order, shapes checked."""
        what = self.config.display_name
        windows = []
        for name, (channels, samples) in zip(self.names, self._shapes):
            window = inputs.get(name)
            if window is None:
                raise InputError(f"{what} input: missing modality {name!r} "
                                 f"(expected {self.names})")
            if window.dim() != 3 or window.shape[1] != channels or window.shape[2] != samples:
                raise InputError(f"{what} input: modality {name!r} must be (B, "
                                 f"{channels}, {samples}), got {tuple(window.shape)}")
            windows.append(window)
        return windows

    def forward(self, inputs: Mapping[str, Tensor]) -> Tensor:
        return self.forward_tensors(*self.check_inputs(inputs))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
