"""Husformer: the affective-state model (APM) of awac.

`Husformer` and `HusformerConfig` are the network (`husformer.model`);
`load_pretrained(name_or_path)` returns a predictor for a saved model, a
fit-apm fold folder or a model-zoo name (`husformer.inference`).
"""

from husformer.model import Husformer, HusformerConfig


def load_pretrained(name_or_path, **options):
    """A `husformer.inference.Predictor` for a model.pt, a fit-apm fold folder
    or a zoo name (see `husformer.inference.load_pretrained`)."""
    from husformer.inference import load_pretrained as _load_pretrained

    return _load_pretrained(name_or_path, **options)


__all__ = ["Husformer", "HusformerConfig", "load_pretrained"]
