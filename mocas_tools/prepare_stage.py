"""The prepare stage: a recordings folder (or a Husformer windowed CSV) to
ROOT/datasets/<name>-windows-<fingerprint>/. Its settings are `PrepareInputs`
(what it reads, and with how many processes) and
`mocas_tools.prepare.PrepareOptions` (what decides the windows and labels);
``awac prepare`` and ``awac.stages.prepare`` are derived from them
(`mocas_tools.stage`)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mocas_tools.prepare import STAGE as NAME
from mocas_tools.prepare import PrepareOptions
from mocas_tools.settings import SettingError, check_settings, setting
from mocas_tools.stage import Output, Stage

DESCRIPTION = """\
Read a recordings folder (trials.csv and the recordings it names inside the
folder: rosbag2 bag folders as ros2 bag record leaves them, split or
compressed, one file of such a bag, bare .mcap or .db3 files, per-session
CSVs), decode the spec's topics, resample each modality to its target rate,
cut every trial into windows and write ROOT/datasets/<name>-<fingerprint>/
(hive-partitioned Parquet, trials.parquet, manifest.json). Windows with a gap
longer than the tolerance or with NaN/inf are dropped and counted. A truncated
or damaged recording is refused unless --recover. With --spec husformer_csv (or a spec with
layout = "husformer-csv") SRC is a Husformer windowed CSV or a folder of them:
its rows are validated and written as the same window dataset. See
docs/prepare.md."""


@dataclass(kw_only=True)
class PrepareInputs:
    """What prepare reads (none of it but the spec is in the dataset's params;
    the recordings are its input fingerprint) and how many processes read it."""

    source: Path = setting(help="recordings folder (bags plus trials.csv), or with a "
                           "husformer-csv spec a windowed CSV file or folder of them",
                           positional=True, metavar="SRC")
    spec: str = setting("mocas", "modality spec: a shipped name (mocas) or a .toml file")
    workers: int = setting(1, "recordings processed in parallel (processes)", minimum=1)
    allow_outside: tuple[Path, ...] | None = setting(
        None, "also read recordings that resolve inside DIR (repeatable); by default every "
        "recording must lie inside SRC", nullable=True, metavar="DIR")
    participant_column: str | None = setting(
        None, "windowed CSV (--spec husformer_csv): the column naming each window's "
        "participant (default: the spec's; absent from the CSV: P<number> in the file name)",
        nullable=True, metavar="COLUMN")

    def __post_init__(self) -> None:
        check_settings(self, NAME)


def build_dataset(inputs: PrepareInputs, options: PrepareOptions, output: Output) -> Path:
    """Build (or reuse) the window dataset of these settings; its path."""
    from mocas_tools.prepare import prepare, prepare_windowed_csv
    from mocas_tools.spec import WindowedCsvSpec, load_spec

    spec = load_spec(inputs.spec)
    if isinstance(spec, WindowedCsvSpec):
        given = (("labels", ",".join(options.labels)) if options.labels else
                 ("label_from", options.label_from) if options.label_from else None)
        if given is not None:
            raise SettingError(*given,
                               f"spec {spec.name} reads windowed CSVs, whose rows carry their "
                               "own label (low, medium, high)", NAME)
        # Rows are windows already: the window, rate and label options do not apply.
        return prepare_windowed_csv(inputs.source, spec, output.root, force=output.force,
                                    participant_column=inputs.participant_column)
    if inputs.participant_column is not None:
        raise SettingError("participant_column", inputs.participant_column,
                           f"only for a windowed CSV spec (husformer_csv); spec {spec.name} "
                           "reads recordings whose trials.csv names participants", NAME)
    return prepare(inputs.source, spec, options, output.root, workers=inputs.workers,
                   force=output.force, allow_outside=inputs.allow_outside or ())


def summary_lines(artifact: Path) -> list[str]:
    """What prepare kept, dropped and read, from the manifest's info."""
    info = json.loads((artifact / "manifest.json").read_text())["info"]
    dropped = info.get("windows_dropped", {})
    reasons = ", ".join(f"{name} {count:,}" for name, count in dropped.items() if count)
    lines = [f"prepare: {info['windows_kept']:,} windows kept, {sum(dropped.values()):,} dropped"
             + (f" ({reasons})" if reasons else "")]
    extra = []
    if info.get("bad_recordings"):
        extra.append(f"{len(info['bad_recordings'])} bad, skipped")
    if info.get("recovered_recordings"):
        extra.append(f"{len(info['recovered_recordings'])} recovered")
    lines.append(f"prepare: {info.get('recordings', 0)} recordings"
                 + (f" ({'; '.join(extra)})" if extra else ""))
    lines += skipped_lines(info.get("skipped_trials", []))
    if info.get("trial_hours") is not None:
        lines.append(f"prepare: {info['trial_hours']:.2f} hours of trials, "
                     f"{info.get('messages_read', 0):,} messages")
    lines += [f"prepare: modality {entry['modality']} dropped ({entry['reason']})"
              for entry in info.get("dropped_modalities", [])]
    constant = info.get("constant_channels", [])
    if constant:
        shown = ", ".join(f"{e['modality']}/{e['channel']} in {e['recording']}"
                          for e in constant[:3])
        lines.append(f"prepare: warning: {len(constant)} channel(s) constant over a whole "
                     f"recording ({shown}{', ...' if len(constant) > 3 else ''}): check the "
                     "spec's fields or elements (manifest info.constant_channels)")
    return lines


# How many participants the summary names; the manifest lists every trial.
SHOWN_PARTICIPANTS = 10


def skipped_lines(skipped: list[dict]) -> list[str]:
    """"prepare: left out with bad recordings: P02 trial 2; P03 trials 1, 2", bounded."""
    if not skipped:
        return []
    trials: dict[str, list[int]] = {}
    for entry in skipped:
        trials.setdefault(entry["participant"], []).append(entry["trial"])
    named = [f"{participant} trial{'s' if len(numbers) > 1 else ''} "
             f"{', '.join(map(str, sorted(numbers)))}"
             for participant, numbers in sorted(trials.items())]
    more = len(named) - SHOWN_PARTICIPANTS
    return [f"prepare: left out with bad recordings ({len(skipped)} trial(s) of {len(trials)} "
            f"participant(s)): {'; '.join(named[:SHOWN_PARTICIPANTS])}"
            + (f"; and {more} more participant(s) (manifest info.skipped_trials)" if more > 0
               else "")]


STAGE = Stage(NAME, (PrepareInputs, PrepareOptions, Output), build=build_dataset,
              help="recordings (MCAP / db3 bags) into Parquet windows", description=DESCRIPTION,
              summarize=summary_lines)
