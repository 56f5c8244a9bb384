"""The streaming predictor against prepare, on a cohort's recordings.

Pushes each recording's samples at their native rates (as a live system
would, in chunks of --chunk-s seconds of stream time, polling after each) into
``predictor.stream()``, and compares its prediction at the tick that ends each
of prepare's windows of that trial with ``predict_proba`` on prepare's window.
Prints the agreement of the decisions, the largest and median probability
difference, and the CPU time per second of stream; the last line is
``stream_agreement=<fraction>``.

    python bench/streaming.py COHORT DATASET [--model NAME_OR_PATH] [--every N]
                              [--origin zero|first] [--chunk-s 0.05]

COHORT is a recordings folder (an `awac simulate` artifact: bags and
trials.csv), DATASET its `awac prepare` artifact (spec mocas, 1 s windows).
``--origin first`` anchors the stream's grids at each recording's first
sample instead of the clock's zero (prepare's grids, for trials that start on
a whole second), to show what grids a few ms off prepare's do.
"""

from __future__ import annotations

import argparse
import resource
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from husformer import load_pretrained  # noqa: E402
from husformer.streaming import recording_samples, replay  # noqa: E402
from mocas_tools.spec import load_spec  # noqa: E402
from mocas_tools.windows import read_windows  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cohort", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--model", default="synthetic-default-husformer")
    parser.add_argument("--every", type=int, default=1, help="every Nth recording")
    parser.add_argument("--origin", choices=("zero", "first"), default="zero")
    parser.add_argument("--chunk-s", type=float, default=0.05)
    args = parser.parse_args(argv)

    spec = load_spec("mocas")
    native_rates = {modality.name: modality.native_rate_hz for modality in spec.modalities}
    windows = read_windows(args.dataset)
    trials = pd.read_csv(args.cohort / "trials.csv").iloc[::args.every]
    predictor = load_pretrained(args.model, threads=1)
    agree, differences, stream_seconds, cpu_seconds = 0, [], 0.0, 0.0
    for row in trials.itertuples():
        samples = recording_samples(args.cohort / row.recording, spec)
        origin = 0.0 if args.origin == "zero" else min(t[0] for t, _ in samples.values())
        before = resource.getrusage(resource.RUSAGE_SELF)
        stream = predictor.stream(native_rates=native_rates, origin_s=origin)
        emitted = {round(t * 100): proba for t, proba in replay(stream, samples, args.chunk_s)}
        after = resource.getrusage(resource.RUSAGE_SELF)
        cpu_seconds += (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        stream_seconds += max(t[-1] for t, _ in samples.values()) - min(
            t[0] for t, _ in samples.values())
        mine = windows.meta.index[(windows.meta["participant"] == row.participant)
                                  & (windows.meta["trial"] == row.trial)].to_numpy()
        expected = predictor.predict_proba({name: array[mine]
                                            for name, array in windows.arrays.items()})
        for k, start_ns in enumerate(windows.meta["t_start_ns"].to_numpy()[mine]):
            # A 1 s window from t ends (its last 100 Hz sample, and its tick) at t + 0.99 s.
            tick = round((start_ns / 1e9 - origin) * 100) + 99 + round(origin * 100)
            if tick not in emitted:
                raise SystemExit(f"{row.recording}: no prediction for the window at {start_ns} ns")
            agree += int(emitted[tick].argmax() == expected[k].argmax())
            differences.append(float(np.abs(emitted[tick] - expected[k]).max()))
    differences = np.asarray(differences)
    print(f"{args.model}: {len(trials)} recordings, {len(differences)} windows, grids at "
          f"{args.origin}")
    print(f"decisions agreeing {agree}/{len(differences)}; probability difference median "
          f"{np.median(differences):.2e}, max {differences.max():.2e}")
    print(f"CPU {cpu_seconds:.1f} s for {stream_seconds:.0f} s of stream "
          f"({cpu_seconds / stream_seconds:.3f} s per stream second, one thread)")
    print(f"stream_agreement={agree / len(differences):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
