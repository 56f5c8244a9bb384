"""Husformer as a LightningModule: loss, optimiser, schedule and metrics.

Only plain values go into ``save_hyperparameters`` (the network's config as a
dict, the loss settings, the learning rate), and the network is built from
``self.hparams``, so a Lightning checkpoint loads with ``weights_only=True``.
Settings are the published ones: Adam at lr 1e-3, ReduceLROnPlateau on the
validation loss, gradient clipping at 0.8 (the Trainer's
``gradient_clip_val``, set by ``husformer.cv``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torchmetrics.classification import MulticlassAccuracy, MulticlassF1Score

from husformer.model import Husformer, HusformerConfig

NUM_CLASSES = 3
LOSSES = ("ce", "focal")


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: torch.Tensor | None,
               gamma: float) -> torch.Tensor:
    """Multi-class focal loss, mean over the batch: -alpha_y (1 - p_y)^gamma log p_y.

    Written here because torch and torchvision only ship the binary (sigmoid)
    form; it is three lines on top of log_softmax.
    """
    log_p = F.log_softmax(logits, dim=-1).gather(1, target[:, None]).squeeze(1)
    weight = (1.0 - log_p.exp()).pow(gamma)
    if alpha is not None:
        weight = weight * alpha[target]
    return -(weight * log_p).mean()


class HusformerModule(L.LightningModule):
    """Trains a Husformer classifier of the three CWL levels."""

    def __init__(self, config: dict[str, Any], loss: str = "ce",
                 focal_alpha: Sequence[float] | None = None, focal_gamma: float = 3.0,
                 lr: float = 1e-3, lr_factor: float = 0.5, lr_patience: int = 2):
        super().__init__()
        if loss not in LOSSES:
            raise ValueError(f"loss {loss!r}: expected one of {LOSSES}")
        if focal_alpha is not None:
            focal_alpha = [float(a) for a in focal_alpha]
            if len(focal_alpha) != NUM_CLASSES:
                raise ValueError(f"focal_alpha needs {NUM_CLASSES} values, got {len(focal_alpha)}")
        self.save_hyperparameters({"config": dict(config), "loss": loss,
                                   "focal_alpha": focal_alpha, "focal_gamma": float(focal_gamma),
                                   "lr": float(lr), "lr_factor": float(lr_factor),
                                   "lr_patience": int(lr_patience)})
        self.net = Husformer(HusformerConfig.from_dict(self.hparams.config))
        alpha = torch.tensor(focal_alpha, dtype=torch.float32) if focal_alpha else None
        # A buffer (not a plain attribute) so it follows the module to the device.
        self.register_buffer("focal_alpha", alpha, persistent=False)
        # Accuracy is the plain fraction right ("micro"; "macro" would be balanced
        # accuracy); F1 is the macro average over the three levels.
        self.metrics = torch.nn.ModuleDict()
        for stage in ("val", "test"):
            self.metrics[f"{stage}_acc"] = MulticlassAccuracy(num_classes=NUM_CLASSES,
                                                              average="micro")
            self.metrics[f"{stage}_f1"] = MulticlassF1Score(num_classes=NUM_CLASSES,
                                                            average="macro")

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.net(inputs)

    def _loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if self.hparams.loss == "focal":
            return focal_loss(logits, labels, self.focal_alpha, self.hparams.focal_gamma)
        return F.cross_entropy(logits, labels)

    def training_step(self, batch, batch_index: int) -> torch.Tensor:
        inputs, labels = batch
        loss = self._loss(self(inputs), labels)
        # sync_dist: under DDP the epoch's loss is averaged over every device's windows.
        self.log("train_loss", loss, on_step=False, on_epoch=True, batch_size=len(labels),
                 sync_dist=True)
        return loss

    def _evaluate(self, batch, stage: str) -> None:
        inputs, labels = batch
        logits = self(inputs)
        loss = self._loss(logits, labels)
        predictions = logits.argmax(dim=-1)
        # torchmetrics takes (preds, target): the original swapped them.
        for name in ("acc", "f1"):
            metric = self.metrics[f"{stage}_{name}"]
            metric.update(predictions, labels)
            self.log(f"{stage}_{name}", metric, on_step=False, on_epoch=True)
        self.log(f"{stage}_loss", loss, on_step=False, on_epoch=True, batch_size=len(labels),
                 prog_bar=stage == "val", sync_dist=True)

    def validation_step(self, batch, batch_index: int) -> None:
        self._evaluate(batch, "val")

    def test_step(self, batch, batch_index: int) -> None:
        self._evaluate(batch, "test")

    def predict_step(self, batch, batch_index: int) -> torch.Tensor:
        inputs, _ = batch
        return torch.softmax(self(inputs), dim=-1)

    def configure_optimizers(self):
        optimiser = torch.optim.Adam(self.parameters(), lr=self.hparams.lr)
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, mode="min", factor=self.hparams.lr_factor,
            patience=self.hparams.lr_patience)
        return {"optimizer": optimiser,
                "lr_scheduler": {"scheduler": scheduler, "monitor": "val_loss"}}

