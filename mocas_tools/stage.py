"""A stage: one command that builds one artifact, declared once.

A stage's parameters are the fields of its settings dataclasses (its
``parts``): the inputs it reads, the options that decide its result, and
where its artifact goes (`Output`, `Seed`). Each field is declared once, with
`mocas_tools.settings.setting`. From those declarations come both
``awac CMD``'s arguments (`awac.cli.add_stage`) and the Python function
``awac.stages.CMD(**values)``, with the same names and defaults; the command
line calls that same function with the options it was given, so both write
the same artifact.

    @dataclass(kw_only=True)
    class FitHpmSettings:
        dataset: Path = setting(help="a prepare artifact folder")
        alpha: float = setting(0.5, "weight of the objective source", minimum=0)

    STAGE = Stage("fit-hpm", (FitHpmSettings, Seed, Output), build=fit_hpm,
                  help="fit the human performance model")

``build`` takes one instance of each part, in order, and returns the
artifact's path (None for a stage step that writes no artifact).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mocas_tools.settings import SettingError, default_of, field_types, setting


@dataclasses.dataclass(kw_only=True)
class Output:
    """Where a stage's artifact goes, and whether an existing one is redone."""

    root: Path = setting(Path("."), "artifacts go under ROOT/datasets, ROOT/checkpoints, "
                         "ROOT/reports", metavar="ROOT")
    force: bool = setting(False, "redo the stage even if its artifact exists")


@dataclasses.dataclass(kw_only=True)
class Seed:
    """The seed of a stage that draws random numbers."""

    seed: int = setting(0, "random seed")


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: its name (the command's), its settings parts, the function
    that builds its artifact from one instance of each part, what it prints
    before the artifact's path (``summarize(path)``: a few lines read from the
    artifact), and its help texts."""

    name: str
    parts: tuple[type, ...]
    build: Callable[..., Path | None]
    help: str
    description: str = ""
    summarize: Callable[[Path], list[str]] | None = None

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for part in self.parts:
            for field in dataclasses.fields(part):
                if field.name in seen:
                    raise TypeError(f"stage {self.name}: {field.name} is declared by both "
                                    f"{seen[field.name]} and {part.__name__}")
                seen[field.name] = part.__name__

    @property
    def function_name(self) -> str:
        return self.name.replace("-", "_")

    def parameters(self) -> list[inspect.Parameter]:
        """The stage's Python parameters: every field of every part that a
        caller sets (a field filled by code, ``init=False``, is not one), as
        keyword-only parameters with the fields' defaults and types."""
        parameters = []
        for part in self.parts:
            types = field_types(part)
            for field in dataclasses.fields(part):
                if not field.init:
                    continue
                default = default_of(field)
                parameters.append(inspect.Parameter(
                    field.name, inspect.Parameter.KEYWORD_ONLY,
                    default=inspect.Parameter.empty if default is dataclasses.MISSING else default,
                    annotation=types[field.name]))
        return parameters

    def settings(self, values: Mapping[str, Any]) -> list[Any]:
        """One instance of each part from ``values`` (by field name), the
        rest their defaults; a SettingError names a missing or unknown one."""
        known = {parameter.name for parameter in self.parameters()}
        unknown = sorted(set(values) - known)
        if unknown:
            raise SettingError(unknown[0], values[unknown[0]],
                               f"no such setting of {self.name} (known: {', '.join(sorted(known))})",
                               self.name)
        instances = []
        for part in self.parts:
            given = {}
            for field in dataclasses.fields(part):
                if not field.init:
                    continue
                if field.name in values:
                    given[field.name] = values[field.name]
                elif default_of(field) is dataclasses.MISSING:
                    raise SettingError(field.name, None, "needs a value", self.name)
            instances.append(part(**given))
        return instances

    def __call__(self, **values: Any) -> Path | None:
        return self.build(*self.settings(values))

    def function(self) -> Callable[..., Path | None]:
        """``self(**values)`` as a plain function whose signature lists the
        stage's parameters (what `inspect.signature` and `help()` show)."""
        stage = self

        def run_stage(**values: Any) -> Path | None:
            return stage(**values)

        run_stage.__name__ = run_stage.__qualname__ = self.function_name
        run_stage.__doc__ = (f"awac {self.name}: {self.help}.\n\n{self.description}\n\n"
                             "Returns the artifact's path, as the command prints it.")
        run_stage.__signature__ = inspect.Signature(self.parameters())  # type: ignore[attr-defined]
        return run_stage

