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
OPTIMIZERS = ("adam", "adamw")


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
                 lr: float = 1e-3, lr_factor: float = 0.5, lr_patience: int = 2,
                 optimizer: str = "adam", weight_decay: float = 0.0,
                 label_smoothing: float = 0.0, gain_jitter: float = 0.0,
                 offset_jitter: float = 0.0, modality_dropout: float = 0.0):
        super().__init__()
        if loss not in LOSSES:
            raise ValueError(f"loss {loss!r}: expected one of {LOSSES}")
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer {optimizer!r}: expected one of {OPTIMIZERS}")
        for name, value in (("label_smoothing", label_smoothing),
                            ("modality_dropout", modality_dropout)):
            if not 0.0 <= value < 1.0:
                raise ValueError(f"{name} {value}: expected a value in [0, 1)")
        for name, value in (("weight_decay", weight_decay), ("gain_jitter", gain_jitter),
                            ("offset_jitter", offset_jitter)):
            if value < 0.0:
                raise ValueError(f"{name} {value}: must be >= 0")
        if focal_alpha is not None:
            focal_alpha = [float(a) for a in focal_alpha]
            if len(focal_alpha) != NUM_CLASSES:
                raise ValueError(f"focal_alpha needs {NUM_CLASSES} values, got {len(focal_alpha)}")
        self.save_hyperparameters({"config": dict(config), "loss": loss,
                                   "focal_alpha": focal_alpha, "focal_gamma": float(focal_gamma),
                                   "lr": float(lr), "lr_factor": float(lr_factor),
                                   "lr_patience": int(lr_patience), "optimizer": optimizer,
                                   "weight_decay": float(weight_decay),
                                   "label_smoothing": float(label_smoothing),
                                   "gain_jitter": float(gain_jitter),
                                   "offset_jitter": float(offset_jitter),
                                   "modality_dropout": float(modality_dropout)})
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

    def _training_loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        # Label smoothing only while training: validation and test losses stay the
        # plain cross entropy, so checkpoints of different settings compare.
        if self.hparams.loss == "ce" and self.hparams.label_smoothing > 0:
            return F.cross_entropy(logits, labels, label_smoothing=self.hparams.label_smoothing)
        return self._loss(logits, labels)

    def augment(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Training-time augmentation that keeps a window's label true.

        Per window and channel, a random gain (1 + N(0, gain_jitter)) and offset
        (N(0, offset_jitter) training-sds): sensors and people differ in scale
        and baseline, which is what a new participant changes. Per window and
        modality, with probability modality_dropout, the whole modality is set
        to its training mean (0 after normalisation), as a failed sensor
        would be, so the network cannot lean on one modality alone. Draws come
        from torch's global generator, which Lightning seeds per fold.
        """
        hp = self.hparams
        if not (hp.gain_jitter or hp.offset_jitter or hp.modality_dropout):
            return inputs
        augmented = {}
        for name, module in zip(self.net.names, self.net.inputs):
            x = inputs[name]
            batch, channels = x.shape[0], x.shape[1]
            mean = module.input_mean[:, None]
            std = module.input_std[:, None]
            if hp.gain_jitter:
                gain = 1.0 + hp.gain_jitter * torch.randn(batch, channels, 1, device=x.device)
                x = mean + (x - mean) * gain
            if hp.offset_jitter:
                x = x + hp.offset_jitter * std * torch.randn(batch, channels, 1, device=x.device)
            if hp.modality_dropout:
                keep = torch.rand(batch, 1, 1, device=x.device) >= hp.modality_dropout
                x = torch.where(keep, x, mean.expand_as(x))
            augmented[name] = x
        return augmented

    def training_step(self, batch, batch_index: int) -> torch.Tensor:
        inputs, labels = batch
        loss = self._training_loss(self(self.augment(inputs)), labels)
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
        if self.hparams.optimizer == "adamw":
            optimiser = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr,
                                          weight_decay=self.hparams.weight_decay)
        else:
            # Adam's weight decay is an L2 term in the gradient (0 by default, as published).
            optimiser = torch.optim.Adam(self.parameters(), lr=self.hparams.lr,
                                         weight_decay=self.hparams.weight_decay)
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, mode="min", factor=self.hparams.lr_factor,
            patience=self.hparams.lr_patience)
        return {"optimizer": optimiser,
                "lr_scheduler": {"scheduler": scheduler, "monitor": "val_loss"}}


class EpochWeights(L.Callback):
    """A Lightning callback that keeps a copy of the network's weights after
    every validation, with its score, and averages the best ones.

    Written here because Lightning's StochasticWeightAveraging averages the
    last epochs whatever their validation score, and ModelCheckpoint keeps
    files, not a mean. The network is small (tens of kB), so copies in memory
    are cheap.
    """

    def __init__(self, monitor: str, mode: str):
        self.monitor, self.mode = monitor, mode
        self.epochs: list[tuple[float, int, dict]] = []

    def on_validation_end(self, trainer, module) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        score = float(trainer.callback_metrics[self.monitor])
        state = {k: v.detach().to("cpu", copy=True) for k, v in module.net.state_dict().items()}
        self.epochs.append((score, trainer.current_epoch, state))

    def average(self, count: int) -> dict:
        """The mean of the ``count`` best epochs' weights (float tensors; other
        tensors, such as integer buffers, from the best epoch)."""
        if not self.epochs:
            raise RuntimeError("no epoch was validated")
        ranked = sorted(self.epochs, key=lambda e: (-e[0] if self.mode == "max" else e[0], e[1]))
        chosen = [state for _, _, state in ranked[:count]]
        averaged = {}
        for key, best_value in chosen[0].items():
            if torch.is_floating_point(best_value):
                averaged[key] = torch.stack([state[key] for state in chosen]).mean(dim=0)
            else:
                averaged[key] = best_value
        return averaged
