"""Any registered APM architecture as a LightningModule: loss, optimiser,
schedule, augmentation and metrics, all read from the run's `FitSettings`.

Only plain values go into ``save_hyperparameters`` (the architecture's name,
its config as a dict, the run's settings as a dict, the focal weights), and
the network is built from ``self.hparams``, so a Lightning checkpoint loads
with ``weights_only=True``. Settings are the published ones by default: Adam
at lr 1e-3, ReduceLROnPlateau on the validation loss, gradient clipping at 0.8
(the Trainer's ``gradient_clip_val``, set by ``husformer.training``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torchmetrics.classification import MulticlassAccuracy, MulticlassF1Score

from husformer import architectures
from husformer.settings import FitSettings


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


def make_optimiser(parameters, run: FitSettings) -> torch.optim.Optimizer:
    """The optimiser of ``run`` (Adam or AdamW at its lr and weight decay).

    Adam's weight decay is an L2 term in the gradient (0 by default, as
    published), AdamW's decoupled. Both with ``foreach=True``: torch picks
    the multi-tensor kernels by itself only on CUDA, and on CPU its default
    loops over the parameters (a few hundred small tensors in Husformer)
    with a dozen ops each. The foreach update computes the same values bit
    for bit (tests/test_fit_apm.py); the fused kernel does not.
    """
    optimiser_class = torch.optim.AdamW if run.optimizer == "adamw" else torch.optim.Adam
    return optimiser_class(parameters, lr=run.lr, weight_decay=run.weight_decay, foreach=True)


class APMModule(L.LightningModule):
    """Trains a network of any registered architecture as a classifier of its
    config's classes.

    ``config`` is the network's config as plain values, ``settings`` the
    run's `FitSettings` as plain values (`FitSettings.to_params`),
    ``focal_alpha`` the per-class focal-loss weights (with ``loss="focal"``),
    ``class_weights`` the cross entropy's (with ``class_weight="balanced"``).
    ``validated=False`` (the final model, trained on every window) leaves the
    learning rate constant, as there is no validation loss to schedule on.
    """

    def __init__(self, architecture: str, config: dict[str, Any], settings: dict[str, Any],
                 focal_alpha: Sequence[float] | None = None, validated: bool = True,
                 class_weights: Sequence[float] | None = None):
        super().__init__()
        run = FitSettings.from_params(dict(settings))
        network = architectures.build(architecture, config)
        classes = network.config.n_classes
        if focal_alpha is not None:
            focal_alpha = [float(a) for a in focal_alpha]
            if len(focal_alpha) != classes:
                raise ValueError(f"focal_alpha needs {classes} values, got {len(focal_alpha)}")
        hyperparameters = {"architecture": architecture, "config": dict(config),
                           "settings": run.to_params(), "focal_alpha": focal_alpha,
                           "validated": bool(validated)}
        if class_weights is not None:
            class_weights = [float(w) for w in class_weights]
            if len(class_weights) != classes:
                raise ValueError(f"class_weights needs {classes} values, got {len(class_weights)}")
            # Only when given, so that a default run's hyperparameters are what they were.
            hyperparameters["class_weights"] = class_weights
        self.save_hyperparameters(hyperparameters)
        self.fit_settings = run
        self.net = network
        alpha = torch.tensor(focal_alpha, dtype=torch.float32) if focal_alpha else None
        # A buffer (not a plain attribute) so it follows the module to the device.
        self.register_buffer("focal_alpha", alpha, persistent=False)
        weights = torch.tensor(class_weights, dtype=torch.float32) if class_weights else None
        self.register_buffer("class_weights", weights, persistent=False)
        # Accuracy is the plain fraction right ("micro"; "macro" would be balanced
        # accuracy); F1 is the macro average over the classes.
        self.val_acc = MulticlassAccuracy(num_classes=classes, average="micro")
        self.val_f1 = MulticlassF1Score(num_classes=classes, average="macro")

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.net(inputs)

    def _loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if self.fit_settings.loss == "focal":
            return focal_loss(logits, labels, self.focal_alpha, self.fit_settings.focal_gamma)
        return F.cross_entropy(logits, labels, weight=self.class_weights)

    def _training_loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        # Label smoothing only while training: the validation loss stays the
        # plain cross entropy, so checkpoints of different settings compare.
        if self.fit_settings.loss == "ce" and self.fit_settings.label_smoothing > 0:
            return F.cross_entropy(logits, labels, weight=self.class_weights,
                                   label_smoothing=self.fit_settings.label_smoothing)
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
        hp = self.fit_settings
        if not (hp.gain_jitter or hp.offset_jitter or hp.modality_dropout):
            return inputs
        augmented = {}
        for name, (mean, std) in self.net.input_statistics().items():
            x = inputs[name]
            batch, channels = x.shape[0], x.shape[1]
            mean, std = mean[:, None], std[:, None]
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

    def validation_step(self, batch, batch_index: int) -> None:
        inputs, labels = batch
        logits = self(inputs)
        predictions = logits.argmax(dim=-1)
        # torchmetrics takes (preds, target): the original swapped them.
        for name, metric in (("val_acc", self.val_acc), ("val_f1", self.val_f1)):
            metric.update(predictions, labels)
            self.log(name, metric, on_step=False, on_epoch=True)
        self.log("val_loss", self._loss(logits, labels), on_step=False, on_epoch=True,
                 batch_size=len(labels), prog_bar=True, sync_dist=True)

    def configure_optimizers(self):
        run = self.fit_settings
        optimiser = make_optimiser(self.parameters(), run)
        if not self.hparams.validated:
            return optimiser
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, mode="min", factor=run.lr_factor, patience=run.lr_patience)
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
