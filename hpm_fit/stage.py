"""The fit-hpm stage: a prepare artifact's trials (performance, the
subjective scale) and a fit-apm artifact's out-of-fold predictions (the
objective CWL) to ROOT/checkpoints/hpm/hpm-<fingerprint>/ with hpm.json and
hpm.png. Its settings are `FitHpmSettings`; ``awac fit-hpm`` and
``awac.stages.fit_hpm`` are derived from them (`mocas_tools.stage`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from hpm_fit.fit import AREA_RULES
from hpm_fit.model import SLOPE_RULES
from mocas_tools.settings import SettingError, check_settings, setting
from mocas_tools.stage import Output, Seed, Stage

NAME = "fit-hpm"
# Bump when hpm.json's meaning changes. 2: one-source models, bounded heights
# and sigma floors, degenerate flags.
STAGE_VERSION = 2
# The intervals' coverage (not an option).
CONFIDENCE = 0.95

DESCRIPTION = """\
Fit the human performance model (paper section III-B): one Yerkes-Dodson
Gaussian per CWL source (objective: the mean out-of-fold expected CWL of a
trial's windows; subjective: the trial's ISA rating, or another --subjective
scale) to per-trial performance
(score / the participant's mean score; --performance-column COL names
another column, --lower-is-better for a response time: mean / value), each
source's CWL-per-camera slope, and participant-bootstrap intervals. Writes
hpm.json and hpm.png. A trial without a performance value is left out. A study
without a cameras column fits only with --slope-rule unit: the paper's one CWL
unit per camera, recorded as assumed (hpm.json: cameras_in_data false).

A source whose weight is 0 is not fitted: --beta 0 fits the objective source
alone (no isa column needed), --alpha 0 the subjective one (no --apm needed).
The subjective source is the isa column (-2..2) unless --subjective nasa-tlx
(the mean of the six tlx_* columns, 0..100) or --subjective-column COL
--subjective-range LO,HI; a value outside the scale's range is refused, and
the HPM's subjective axis is in the scale's own units.
A fit that says more than its data (a peak in a gap, a spike narrower than
the data's spacing, an implausible height) is flagged degenerate in hpm.json;
train-allocator and study refuse it unless given --allow-degenerate."""


@dataclass(kw_only=True)
class FitHpmSettings:
    """The inputs and options of one fit-hpm run."""

    dataset: Path = setting(help="a prepare artifact folder")
    apm: Path | None = setting(None, "a fit-apm artifact folder (needed unless --alpha 0)",
                               nullable=True)
    alpha: float = setting(0.5, "weight of the objective source", minimum=0)
    beta: float = setting(0.5, "weight of the subjective source", minimum=0)
    slope_rule: str = setting("fitted", "CWL per camera: fitted per source, or 1.0 as the "
                              "paper assumes", choices=SLOPE_RULES)
    area: str = setting("fitted", "the Gaussian's area A: a free parameter, or the "
                        "trapezoidal rule over the data's range (the paper)", choices=AREA_RULES)
    subjective: str = setting("isa", "the subjective source's scale: isa, the isa column "
                              "(-2..2), or nasa-tlx, raw NASA-TLX, the mean of the six tlx_* "
                              "columns (0..100)", metavar="SCALE")
    subjective_column: str | None = setting(None, "another trials column as the subjective "
                                            "source (needs --subjective-range)", nullable=True,
                                            metavar="COL")
    subjective_range: str | tuple[float, float] | None = setting(
        None, "the subjective scale's range LO,HI (a value outside it is refused); re-declares "
        "--subjective's", nullable=True, parse=str, metavar="LO,HI")
    performance_column: str = setting("score", "the trials column that measures performance; "
                                      "a trial without a value is left out", metavar="COL")
    lower_is_better: bool = setting(False, "the performance column is better when lower (a "
                                    "response time): performance is the participant's mean / "
                                    "the trial's value")
    bootstrap: int = setting(200, "participant-bootstrap resamples for the intervals (0: none)",
                             minimum=0)

    def __post_init__(self) -> None:
        from hpm_fit.estimate import check_options

        check_settings(self, NAME)
        check_options(self.alpha, self.beta, self.slope_rule, self.area, self.bootstrap,
                      CONFIDENCE)


def build_hpm(settings: FitHpmSettings, seed: Seed, output: Output) -> Path:
    """Build (or reuse) the fit-hpm artifact of these settings; its path."""
    from hpm_fit.estimate import fitted_sources
    from hpm_fit.points import SCORE, Performance
    from hpm_fit.subjective import ISA, subjective_scale
    from mocas_tools.artifacts import build, plan, require_made_from, verify
    from mocas_tools.errors import InputError
    from mocas_tools.progress import status

    sources = fitted_sources(settings.alpha, settings.beta)
    # With --beta 0 the scale is not read, nor checked; and the fingerprint stays that of --beta 0.
    subjective = (subjective_scale(settings.subjective, settings.subjective_column,
                                   settings.subjective_range)
                  if "subjective" in sources else ISA)
    if "objective" in sources and settings.apm is None:
        raise SettingError("apm", None, f"needed for the objective source (alpha "
                           f"{settings.alpha:g}); give a fit-apm artifact, or alpha 0 for an "
                           f"HPM from the subjective source alone ({subjective.what})")
    if "objective" not in sources and settings.apm is not None:
        status("fit-hpm: --alpha 0: the objective source is not fitted, so --apm is not read")
    dataset = verify(settings.dataset, "prepare")
    apm = verify(settings.apm, "fit-apm") if "objective" in sources else None
    if apm is not None:
        require_made_from(apm, "dataset", dataset)  # the APM's predictions are of these windows
    params = {"alpha": settings.alpha, "beta": settings.beta, "slope_rule": settings.slope_rule,
              "area_rule": settings.area, "bootstrap": settings.bootstrap, "seed": seed.seed}
    if subjective != ISA:   # only then, so that ISA fits keep their fingerprints
        params["subjective"] = subjective.to_json()
    performance = Performance(settings.performance_column, settings.lower_is_better)
    if performance != SCORE:   # likewise for fits of the score
        params["performance"] = performance.to_json()
    inputs = {"dataset": dataset["fingerprint"]}
    if apm is not None:
        inputs["apm"] = apm["fingerprint"]
    artifact = plan(Path(output.root) / "checkpoints" / "hpm", "hpm", NAME, STAGE_VERSION,
                    params, inputs)
    fill = _filler(settings, seed.seed, dataset, apm, inputs, subjective, performance)
    return build(artifact, fill, force=output.force)


def _filler(settings: FitHpmSettings, seed: int, dataset, apm, inputs, subjective, performance):
    """What writes the artifact's files: read the tables, fit, plot."""
    from hpm_fit.estimate import fit_hpm_detailed
    from hpm_fit.plot import plot_hpm
    from hpm_fit.points import objective_cwl_per_trial
    from husformer.config import cwl_levels
    from mocas_tools.artifacts import listed_path
    from mocas_tools.windows import dataset_labels

    trials_path = listed_path(dataset, "trials.parquet")
    oof_path = listed_path(apm, "oof.parquet") if apm is not None else None

    def fill(writer) -> None:
        trials = _read_parquet(trials_path, "the prepare artifact's trials table")
        objective = None
        if apm is not None:
            oof = _read_parquet(oof_path, "the fit-apm artifact's out-of-fold predictions")
            objective = objective_cwl_per_trial(oof, where=str(oof_path))
        fit = fit_hpm_detailed(trials, objective, alpha=settings.alpha, beta=settings.beta,
                               slope_rule=settings.slope_rule, area_rule=settings.area,
                               n_bootstrap=settings.bootstrap, seed=seed, inputs=inputs,
                               where=str(trials_path), subjective=subjective,
                               performance=performance, confidence=CONFIDENCE)
        fit.model.to_json(writer.folder / "hpm.json")
        plot_hpm(fit, writer.folder / "hpm.png")
        writer.info.update(fit.info)
        writer.info["sources"] = {name: {"mu": source.mu, "sigma": source.sigma, "A": source.A,
                                         "r2": source.r2, "n_points": source.n_points}
                                  for name, source in fit.model.sources.items()}
        if apm is not None:
            # The objective CWL's scale: where each of the dataset's classes sits (docs/hpm.md).
            labels = dataset_labels(dataset)
            writer.info["objective_scale"] = {"labels": labels,
                                              "cwl": cwl_levels(len(labels)).tolist()}

    return fill


def _read_parquet(path: Path, what: str):
    import pyarrow
    import pyarrow.parquet as pq

    from mocas_tools.errors import InputError

    if not path.is_file():
        raise InputError(f"{path}: missing ({what})")
    try:
        return pq.read_table(path).to_pandas()
    except (pyarrow.ArrowInvalid, OSError) as err:
        raise InputError(f"{path}: unreadable Parquet ({err})") from err


def _interval(values) -> str:
    return "" if values is None else f" [{values[0]:.3g}, {values[1]:.3g}]"


def summary_lines(path: Path) -> list[str]:
    """mu, sigma and R^2 per source and the flags, from hpm.json and the manifest."""
    from hpm_fit.degenerate import reason_codes
    from mocas_tools.artifacts import MANIFEST

    hpm = json.loads((path / "hpm.json").read_text())
    info = json.loads((path / MANIFEST).read_text()).get("info", {})
    dropped = info.get("dropped_participants") or []
    without = info.get("trials_without_performance")
    lines = [f"fit-hpm: {info.get('n_trials', '?')} trials of {info.get('n_participants', '?')} "
             "participants" + (f" ({len(dropped)} dropped: mean score <= 0)" if dropped else "")
             + (f" ({without} without a performance, left out)" if without else "")
             + f", alpha {hpm['alpha']:g}, beta {hpm['beta']:g}"]
    if hpm.get("cameras_in_data") is False:
        lines.append("  CWL per camera: 1, assumed (no cameras column), not fitted")
    flag_lines = []
    for name, source in hpm["sources"].items():
        r2 = "n/a" if source.get("r2") is None else f"{source['r2']:.3f}"
        lines.append(f"  {name:<10} mu {source['mu']:.3g}{_interval(source.get('mu_ci'))}  "
                     f"sigma {source['sigma']:.3g}{_interval(source.get('sigma_ci'))}  R² {r2}")
        flags = []
        if source.get("degenerate"):
            flags.append(f"DEGENERATE ({reason_codes(source.get('degenerate_reasons', []))})")
        if not source.get("peak_in_range", True):
            flags.append("peak outside the data's range")
        if source.get("sigma_at_bound"):
            flags.append("sigma at its bound")
        if flags:
            flag_lines.append(f"  {name} flags: {', '.join(flags)}")
    lines += flag_lines or ["  flags: none"]
    if any(source.get("degenerate") for source in hpm["sources"].values()):
        lines.append("  a degenerate HPM is refused by train-allocator and study unless given "
                     "--allow-degenerate (hpm.json: degenerate_reasons)")
    return lines


STAGE = Stage(NAME, (FitHpmSettings, Seed, Output), build=build_hpm,
              help="fit the human performance model (HPM)", description=DESCRIPTION,
              summarize=summary_lines)
