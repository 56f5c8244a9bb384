"""LF-LSTM: the late-fusion LSTM that MOCAS's paper (Jo et al., IEEE TAC 2025)
reports as its baseline on the real data.

One LSTM per modality reads that modality's window as a sequence of its
samples (each step a vector of the modality's channels); the final hidden
state of each modality's last layer is its summary. Late fusion: the
summaries are concatenated and a small classifier (dropout, a hidden
ReLU layer, dropout, a linear head) gives the logits. No modality sees
another before the classifier, which is what separates it from Husformer's
cross-modal attention.

Inputs are raw values, normalised inside per channel with the training
part's statistics (`husformer.base.InputNormaliser`), as Husformer does.
fit-apm's default size was chosen by a sweep on the default synthetic
cohort's participant split (docs/fit-apm.md).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from husformer.base import InputNormaliser, WindowModel
from husformer.configs import LFLSTMConfig


class ModalityLSTM(InputNormaliser):
    """Normalise one modality's (B, C, T) window and run its LSTM over T."""

    def __init__(self, channels: int, config: LFLSTMConfig) -> None:
        super().__init__(channels)
        self.lstm = nn.LSTM(channels, config.hidden_size, num_layers=config.layers,
                            batch_first=True,
                            dropout=config.dropout if config.layers > 1 else 0.0)

    def forward(self, window: Tensor) -> Tensor:
        """(B, C, T) -> (B, hidden_size): the last layer's final hidden state."""
        _, (hidden, _) = self.lstm(self.normalise(window).transpose(1, 2))
        return hidden[-1]


class LFLSTM(WindowModel):
    """LF-LSTM for the modalities of ``config``: ``forward({name: (B, C, T)})
    -> (B, n_classes)`` logits on raw values."""

    def __init__(self, config: LFLSTMConfig) -> None:
        super().__init__(config)
        self.encoders = nn.ModuleList(ModalityLSTM(m["channels"], config)
                                      for m in config.modalities)
        fused = config.hidden_size * len(config.modalities)
        if config.fusion_size:
            self.classifier = nn.Sequential(
                nn.Dropout(config.dropout), nn.Linear(fused, config.fusion_size), nn.ReLU(),
                nn.Dropout(config.dropout), nn.Linear(config.fusion_size, config.n_classes))
        else:
            self.classifier = nn.Sequential(nn.Dropout(config.dropout),
                                            nn.Linear(fused, config.n_classes))

    def normalisers(self) -> list[InputNormaliser]:
        return list(self.encoders)

    def forward_tensors(self, *windows: Tensor) -> Tensor:
        summaries = [encoder(window) for encoder, window in zip(self.encoders, windows)]
        return self.classifier(torch.cat(summaries, dim=1))

