"""`awac fit-apm`: the fit-apm stage (husformer.stage) on the command line.
Its options are the stage's fields (`husformer.stage.FitApmSteps`,
`husformer.settings.FitSettings`, `Hardware`), and each architecture's config
fields as ``--<architecture>.<field>`` (e.g. ``--lflstm.hidden-size``), which
make the stage's ``model_options``."""

from __future__ import annotations

import argparse
from typing import Any

from awac.cli import add_settings_options, add_stage, option_errors, settings_values


def register(subparsers, common: argparse.ArgumentParser) -> None:
    from husformer import architectures
    from husformer.settings import DATA_FIELDS, FitSettings, Hardware
    from husformer.stage import STAGE, FitApmSteps

    parser = add_stage(subparsers, common, STAGE, choices={"model": architectures.names()},
                       extra_values=model_options,
                       titles={FitApmSteps: "the dataset, and the steps (for folds as separate "
                                            "jobs)",
                               FitSettings: "the run", Hardware: "Lightning (training hardware)"})
    for name in architectures.names():
        entry = architectures.get(name)
        group = parser.add_argument_group(f"--model {name}", entry.description)
        add_settings_options(group, entry.config_class, prefix=f"{name}.",
                             exclude=DATA_FIELDS, defaults=entry.fit_defaults)


def model_options(args: argparse.Namespace) -> dict[str, Any]:
    """The chosen architecture's ``--<model>.<field>`` options given, as the
    stage's ``model_options``; another architecture's is refused."""
    from husformer import architectures
    from husformer.settings import FitSettings
    from mocas_tools.errors import InputError
    from mocas_tools.settings import check_values

    # --model's choices are the registered names; absent unless given.
    model = getattr(args, "model", FitSettings.model)
    options = {}
    for name in architectures.names():
        given = settings_values(architectures.get(name).config_class, args, prefix=f"{name}.")
        if given and name != model:
            option = next(iter(given)).replace("_", "-")
            raise InputError(f"--{name}.{option}: a setting of --model {name}, not of "
                             f"--model {model}")
        if name == model:
            options = given
    config_class = architectures.get(model).config_class
    # Checked here too, so that a bad value is named as typed (--lflstm.hidden-size).
    with option_errors(config_class, prefix=f"{model}."):
        check_values(config_class, options, owner=f"{model} option")
    return {"model_options": options}
