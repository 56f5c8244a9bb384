"""Every stage as a Python function, with the names and defaults of its
command's options (both come from the stage's settings dataclasses, see
`mocas_tools.stage`). Each returns the artifact's path, exactly what
``awac CMD`` would have written and printed:

    from awac import stages

    cohort = stages.simulate(preset="tiny", root="runs")
    dataset = stages.prepare(source=cohort, root="runs")
    hpm = stages.fit_hpm(dataset=dataset, alpha=0.0, beta=1.0, root="runs")

A stage's module is imported when its function is first used, so that
``from awac import stages`` costs nothing.
"""

from __future__ import annotations

import importlib
from typing import Any

# Command name -> "module:attribute" of its mocas_tools.stage.Stage, in pipeline order.
STAGES = {
    "simulate": "mocas_tools.synthetic.stage:STAGE",
    "prepare": "mocas_tools.prepare_stage:STAGE",
    "fit-apm": "husformer.stage:STAGE",
    "fit-hpm": "hpm_fit.stage:STAGE",
    "train-allocator": "allocator.stage:TRAIN_ALLOCATOR",
    "evaluate": "allocator.stage:EVALUATE",
    "reproduce": "awac.reproduce.stage:STAGE",
    "study": "awac.study.stage:STAGE",
    "demo": "awac.demo.stage:STAGE",
}

# Commands that are tools around the artifacts (listing, checking, converting
# files), not stages of the pipeline.
TOOLS = ("inspect", "zoo", "datasets")

__all__ = [name.replace("-", "_") for name in STAGES]


def stage(name: str):
    """The `mocas_tools.stage.Stage` of command ``name`` (``fit-hpm``)."""
    module, attribute = STAGES[name].split(":")
    return getattr(importlib.import_module(module), attribute)


def __getattr__(attribute: str) -> Any:
    name = attribute.replace("_", "-")
    if name not in STAGES:
        raise AttributeError(f"module {__name__!r} has no attribute {attribute!r}")
    function = stage(name).function()
    globals()[attribute] = function
    return function


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
