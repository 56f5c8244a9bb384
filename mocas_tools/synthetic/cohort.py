"""A whole synthetic cohort into a recordings folder (docs/interfaces.md):
``recordings/P01_T1.mcap`` (or ``recordings/P01_T1/`` for db3), ``trials.csv``
and ``truth.json``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mocas_tools import artifacts
from mocas_tools.synthetic.params import CohortParams, check_bag_format, preset_params

STAGE = "simulate"
# Bump when the same parameters and seed would give different recordings.
STAGE_VERSION = 1
TRIALS_COLUMNS = ("participant", "trial", "cameras", "robot_speed", "isa", "tlx_mental",
                  "tlx_physical", "tlx_temporal", "tlx_performance", "tlx_effort", "tlx_frustration",
                  "sam_valence", "sam_arousal", "score", "workload", "recording", "start_ns", "end_ns")


def generate_cohort(folder: Path | str, params: CohortParams, seed: int, bag_format: str = "mcap",
                    preset: str = "custom") -> dict[str, Any]:
    """Write the cohort into ``folder`` (created if missing; meant to be empty).
    Returns facts for the artifact's manifest: participants, trials, messages, format."""
    # Imported here so that reusing an existing cohort needs no scipy or neurokit2.
    import pandas as pd

    from mocas_tools.progress import track
    from mocas_tools.synthetic import model, write
    from mocas_tools.synthetic.signals import RATES_HZ, TOPICS, trial_streams

    check_bag_format(bag_format)
    folder = Path(folder)
    recordings = folder / "recordings"
    recordings.mkdir(parents=True, exist_ok=True)
    people = model.make_participants(params, seed)
    plans = model.plan_trials(params, seed, people)
    rows, trial_truth = [], []
    message_count = 0
    for plan in track(plans, "simulate: trials"):
        trace = model.latent_trace(params, seed, plan)
        streams, events = trial_streams(params, seed, plan, trace)
        bag = write.encode_streams(streams)
        message_count += bag.message_count
        if bag_format == "mcap":
            relative = f"recordings/{plan.recording_name}.mcap"
            write.mcap_write(folder / relative, bag)
        else:
            relative = f"recordings/{plan.recording_name}"
            write.db3_write(folder / relative, bag)
        outcome = model.mission_score(params, seed, plan, trace)
        rows.append({
            "participant": plan.participant.participant, "trial": plan.trial,
            "cameras": plan.cameras, "robot_speed": plan.robot_speed,
            **model.answers(params, seed, plan, trace),
            "score": outcome["score"], "workload": plan.workload, "recording": relative,
            "start_ns": plan.start_ns, "end_ns": plan.end_ns,
        })
        trial_truth.append({
            "participant": plan.participant.participant, "trial": plan.trial, "recording": relative,
            "condition_latent": params.condition_latent(plan.cameras, plan.robot_speed),
            "trial_mean_latent": trace.trial_mean_latent,
            "detection_probability": model.detection_probability(
                params, plan.participant, trace.trial_mean_latent),
            **{key: outcome[key] for key in ("objects", "hits", "false_clicks")},
            "message_counts": bag.counts, **events,
        })
    trials = pd.DataFrame(rows, columns=list(TRIALS_COLUMNS))
    trials.to_csv(folder / "trials.csv", index=False, lineterminator="\n")
    truth = {
        "preset": preset, "seed": seed, "format": bag_format,
        "generator": params.to_json(),
        "workload_rule": (f"load s = 2 (L_cond - L_min) / (L_max - L_min) with L_cond = "
                          f"{params.latent_per_camera} cameras + {params.latent_per_100mm_s} speed/100; "
                          f"low if s < {params.class_low_below}, high if s >= {params.class_high_from}, "
                          "else medium"),
        "participants": [person.to_json() for person in people],
        **model.truth_summary(params, people),
        "topics": {topic: {"type": msg_type, "rate_hz": RATES_HZ.get(topic)}
                   for topic, (msg_type, _) in TOPICS.items()},
        "trials": trial_truth,
    }
    (folder / "truth.json").write_text(json.dumps(truth, indent=1, allow_nan=False) + "\n")
    return {"participants": params.participants, "trials": len(plans), "messages": message_count,
            "format": bag_format}


def build_cohort(out: Path | str | None = None, root: Path | str = ".", preset: str = "default",
                 seed: int = 0, bag_format: str = "mcap", participants: int | None = None,
                 false_isa_share: float | None = None, force: bool = False) -> Path:
    """The `simulate` artifact: at ``out`` exactly, or at
    ``root/datasets/cohort-<preset>-<fingerprint>``; reused when present and
    verified (unless ``force``). Written atomically. Returns its path."""
    params = preset_params(preset, participants=participants, false_isa_share=false_isa_share)
    check_bag_format(bag_format)
    stage_params = {"preset": preset, "seed": seed, "format": bag_format, "generator": params.to_json()}
    if out is None:
        artifact = artifacts.plan(Path(root) / "datasets", f"cohort-{preset}", STAGE, STAGE_VERSION,
                                  stage_params)
    else:
        artifacts.refuse_foreign_folder(Path(out), STAGE)
        artifact = artifacts.Artifact(Path(out), STAGE, STAGE_VERSION, stage_params)

    def fill(writer: artifacts.ArtifactWriter) -> None:
        writer.info.update(generate_cohort(writer.folder, params, seed, bag_format, preset))

    return artifacts.build(artifact, fill, force=force)
