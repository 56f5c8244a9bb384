"""Is a synthetic cohort learnable but not trivial? A quick, independent check.

Reads the MCAP bags with the plain mcap reader and mcap_ros2's decoder (no
project code on the reading side, so the check also exercises what a third
party sees), computes a few per-window features and scores a logistic
regression with participant-grouped folds and with window-level folds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import f1_score
from sklearn.model_selection import GroupKFold, StratifiedKFold, cross_val_predict
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from mocas_tools.errors import InputError

FEATURE_TOPICS = {
    "hr": "biosensors/empatica_e4/hr",
    "gsr": "biosensors/empatica_e4/gsr",
    "acc": "biosensors/empatica_e4/acc",
    "pow": "biosensors/emotiv_insight/pow",
    "met": "biosensors/emotiv_insight/met",
    "ear": "biosensors/webcam/ear",
}
LABELS = {"low": 0, "medium": 1, "high": 2}
BLINK_EAR_BELOW = 0.18


def _read_topics(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """topic key -> (log times ns, values (N, k))."""
    collected: dict[str, tuple[list[int], list[list[float]]]] = {key: ([], []) for key in FEATURE_TOPICS}
    by_topic = {topic: key for key, topic in FEATURE_TOPICS.items()}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=list(FEATURE_TOPICS.values())):
            times, values = collected[by_topic[channel.topic]]
            times.append(message.log_time)
            data = decoded.data
            values.append(list(data) if isinstance(data, (list, tuple, np.ndarray)) else [data])
    return {key: (np.asarray(times, dtype=np.int64), np.asarray(values, dtype=np.float64))
            for key, (times, values) in collected.items()}


def _window_features(data: dict[str, tuple[np.ndarray, np.ndarray]], start: int, end: int) -> list[float] | None:
    def part(key: str) -> np.ndarray:
        times, values = data[key]
        return values[(times >= start) & (times < end)]

    hr, gsr, acc, power, met, ear = (part(key) for key in FEATURE_TOPICS)
    if min(len(hr), len(gsr), len(acc), len(power), len(met), len(ear)) < 2:
        return None  # a dropout took a device's whole window
    mean_ear = ear[:, 2]
    closed = mean_ear < BLINK_EAR_BELOW
    blinks = int(np.count_nonzero(closed[1:] & ~closed[:-1]))
    return [
        float(hr.mean()),
        float(np.log(gsr.mean())),
        float(np.abs(np.diff(gsr[:, 0])).mean()),
        float(np.linalg.norm(acc, axis=1).std()),
        *np.log(power.mean(axis=0)).tolist(),
        *met.mean(axis=0).tolist(),
        float(np.median(mean_ear)),
        float(blinks),
    ]


def window_features(cohort_dir: Path | str, window_s: float = 10.0) -> pd.DataFrame:
    """One row per non-overlapping window inside each trial: participant, label, features."""
    cohort_dir = Path(cohort_dir)
    trials_path = cohort_dir / "trials.csv"
    if not trials_path.is_file():
        raise InputError(f"{cohort_dir}: no trials.csv (not a recordings folder)")
    trials = pd.read_csv(trials_path)
    rows = []
    step = int(window_s * 1e9)
    for trial in trials.itertuples(index=False):
        path = cohort_dir / trial.recording
        if path.suffix != ".mcap":
            raise InputError(f"{path}: the quick check reads .mcap bags only")
        data = _read_topics(path)
        for start in range(int(trial.start_ns), int(trial.end_ns) - step + 1, step):
            features = _window_features(data, start, start + step)
            if features is not None:
                rows.append([trial.participant, LABELS[trial.workload], *features])
    columns = ["participant", "label"] + [f"f{i}" for i in range(len(rows[0]) - 2)]
    return pd.DataFrame(rows, columns=columns)


def quick_classifier_check(cohort_dir: Path | str, window_s: float = 10.0, seed: int = 0) -> dict[str, float]:
    """Macro-F1 of a logistic regression on per-window features, out of fold:
    participant-grouped (the honest number) and window-level (as published
    MOCAS numbers were split), plus chance (the majority class's share)."""
    table = window_features(cohort_dir, window_s)
    features = table.drop(columns=["participant", "label"]).to_numpy()
    labels = table["label"].to_numpy()
    groups = table["participant"].to_numpy()
    model = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    grouped_folds = GroupKFold(n_splits=min(5, len(np.unique(groups))))
    grouped = cross_val_predict(model, features, labels, groups=groups, cv=grouped_folds)
    window_folds = StratifiedKFold(n_splits=5, shuffle=True, random_state=seed)
    windowed = cross_val_predict(model, features, labels, cv=window_folds)
    return {
        "windows": int(len(labels)),
        "participants": int(len(np.unique(groups))),
        "macro_f1_participant_grouped": float(f1_score(labels, grouped, average="macro")),
        "macro_f1_window_level": float(f1_score(labels, windowed, average="macro")),
        "chance_accuracy": float(np.bincount(labels).max() / len(labels)),
    }


if __name__ == "__main__":  # python -m mocas_tools.synthetic.check COHORT_DIR [WINDOW_S]
    import json
    import sys

    print(json.dumps(quick_classifier_check(sys.argv[1], *(float(v) for v in sys.argv[2:3])), indent=1))
