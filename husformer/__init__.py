"""The APM stage of awac: affective-state models of any registered architecture.

- `husformer.architectures`: the registry (``"husformer"``, ``"lflstm"``, or
  one you register); every model takes a dict of (B, C, T) windows and gives
  class logits (`husformer.base.WindowModel`).
- `Husformer`/`HusformerConfig` (`husformer.model`) and `LFLSTM`/`LFLSTMConfig`
  (`husformer.lflstm`): the built-in networks.
- `load_pretrained(name_or_path)`: a predictor for a saved model, a fit-apm
  artifact (its final model), a fold folder or a model-zoo name
  (`husformer.inference`).

Names are imported on first use, so that ``import husformer.configs`` (what
the command line needs) does not load torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"Husformer": "husformer.model", "HusformerConfig": "husformer.configs",
         "LFLSTM": "husformer.lflstm", "LFLSTMConfig": "husformer.configs"}


def load_pretrained(name_or_path, **options):
    """A `husformer.inference.Predictor` for a model.pt, a fit-apm artifact
    (its final model), a fold folder or a zoo name (see
    `husformer.inference.load_pretrained`)."""
    from husformer.inference import load_pretrained as _load_pretrained

    return _load_pretrained(name_or_path, **options)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'husformer' has no attribute {name!r}")


__all__ = ["Husformer", "HusformerConfig", "LFLSTM", "LFLSTMConfig", "load_pretrained"]
