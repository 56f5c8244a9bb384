"""Benchmark of the APMs (Husformer, LF-LSTM) on one CPU thread.

Measures, in one run and interleaved (so that load from other processes hits
every implementation alike), on random inputs of the raw-MOCAS shapes:

- single-window latency (p50, p99) of our predictor (ONNX Runtime and eager
  torch backends) and of the faithful reference of the original computation
  (bench/husformer_reference.py);
- batch throughput (windows/s, batches of 256);
- training throughput (windows/s; batch 64, forward + backward + Adam step);

for Husformer of the original size with channel-as-token (the original) and
time-as-token, and for LF-LSTM at fit-apm's default size. Prints the ratios;
the last line is ``apm_single_window_p50_ms=<x>`` for Husformer's default
configuration through ``husformer.load_pretrained``'s default backend.

    python bench/apm.py            # about a minute on an idle core
    python bench/apm.py --quick    # fewer repetitions
    python bench/apm.py --training-only  # the training loops alone
    python bench/apm.py --adam loop      # one Adam for both sides: loop, foreach or fused
    python bench/apm.py --training-only --clock cpu  # training timed by this thread's CPU time

By default each side trains with its own code's optimiser: ours with
fit-apm's (`husformer.lightning_module.make_optimiser`: Adam, foreach), the
reference with the original's (torch's default Adam, a loop over parameters
on CPU).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from husformer_reference import ReferenceHusformer  # noqa: E402

from husformer import LFLSTM, Husformer, HusformerConfig, LFLSTMConfig  # noqa: E402
from husformer import architectures  # noqa: E402
from husformer.inference import Predictor  # noqa: E402
from husformer.lightning_module import make_optimiser  # noqa: E402
from husformer.model import RAW_MOCAS_MODALITIES, count_parameters  # noqa: E402
from husformer.settings import FitSettings  # noqa: E402

TRAIN_BATCH = 64
THROUGHPUT_BATCH = 256


def _windows(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {m["name"]: rng.standard_normal((batch, m["channels"], m["samples"])).astype(np.float32)
            for m in RAW_MOCAS_MODALITIES}


def _timed_rounds(calls: dict[str, Callable[[], object]], rounds: int, per_round: int,
                  warmup: int, clock: Callable[[], float] = time.perf_counter
                  ) -> dict[str, list[float]]:
    """Seconds per call of each function, interleaved round by round, by
    ``clock`` (wall time, or time.thread_time: on a shared machine the CPU
    time of this one-threaded process leaves out the time others run)."""
    for call in calls.values():
        for _ in range(warmup):
            call()
    timings: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            for _ in range(per_round):
                start = clock()
                call()
                timings[name].append(clock() - start)
    return timings


def _percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def _training_step(model: torch.nn.Module, optimiser: torch.optim.Optimizer,
                   forward: Callable[[], torch.Tensor], labels: torch.Tensor) -> Callable[[], None]:
    def step() -> None:
        optimiser.zero_grad(set_to_none=True)
        loss = torch.nn.functional.cross_entropy(forward(), labels)
        loss.backward()
        optimiser.step()
    return step


def _inference(models: dict[str, torch.nn.Module], reference: torch.nn.Module,
               lflstm: torch.nn.Module, rounds: int, per_round: int) -> float:
    """Measures and prints latency and batch throughput of every predictor and
    of the reference; returns the p50 ms of the default configuration."""
    predictors = {}
    for mode, model in models.items():
        predictors[f"ours-{mode}-onnx"] = Predictor(model, backend="onnx", threads=1)
        predictors[f"ours-{mode}-torch"] = Predictor(model, backend="torch")
    predictors["lflstm-onnx"] = Predictor(lflstm, backend="onnx", threads=1)
    predictors["lflstm-torch"] = Predictor(lflstm, backend="torch")

    one = _windows(1)
    single = {name: {k: v[0] for k, v in one.items()} for name in predictors}
    one_tensors = [torch.from_numpy(one[m["name"]]) for m in RAW_MOCAS_MODALITIES]

    def reference_call(tensors):
        def call():
            with torch.inference_mode():
                return torch.softmax(reference(*tensors), dim=-1)
        return call

    latency_calls = {name: (lambda p=predictor, w=single[name]: p.predict_proba(w))
                     for name, predictor in predictors.items()}
    latency_calls["reference"] = reference_call(one_tensors)
    latency = _timed_rounds(latency_calls, rounds, per_round, warmup=20)

    big = _windows(THROUGHPUT_BATCH, seed=1)
    big_tensors = [torch.from_numpy(big[m["name"]]) for m in RAW_MOCAS_MODALITIES]
    batch_calls = {name: (lambda p=predictor: p.predict_proba(big))
                   for name, predictor in predictors.items()}
    batch_calls["reference"] = reference_call(big_tensors)
    batch = _timed_rounds(batch_calls, rounds, 2, warmup=1)

    print()
    print(f"{'implementation':<22}{'p50 ms':>9}{'p99 ms':>9}{'batch win/s':>13}")
    for name in latency_calls:
        throughput = THROUGHPUT_BATCH / statistics.median(batch[name])
        print(f"{name:<22}{_percentile_ms(latency[name], 50):>9.3f}"
              f"{_percentile_ms(latency[name], 99):>9.3f}{throughput:>13.0f}")
    reference_p50 = _percentile_ms(latency["reference"], 50)
    reference_batch = THROUGHPUT_BATCH / statistics.median(batch["reference"])
    print()
    for name in predictors:
        p50 = _percentile_ms(latency[name], 50)
        rate = THROUGHPUT_BATCH / statistics.median(batch[name])
        print(f"ratio {name} vs reference: single-window {reference_p50 / p50:.1f}x faster, "
              f"batch {rate / reference_batch:.1f}x")
    default = Predictor(models["channel"]).backend  # what load_pretrained picks by default
    return _percentile_ms(latency[f"ours-channel-{default}"], 50)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--adam", choices=("as-run", "loop", "foreach", "fused"),
                        default="as-run",
                        help="Adam for the training loops: each side's own (as-run), or one "
                             "implementation for both sides")
    parser.add_argument("--training-only", action="store_true",
                        help="measure the training loops only")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time the training loops by wall time or by this thread's CPU "
                             "time (steadier on a loaded machine)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rounds, per_round = (3, 30) if args.quick else (5, 100)
    train_rounds, train_per_round = (3, 2) if args.quick else (5, 4)

    shapes = [(m["channels"], m["samples"]) for m in RAW_MOCAS_MODALITIES]
    models = {mode: Husformer(HusformerConfig(modalities=list(RAW_MOCAS_MODALITIES),
                                              token_mode=mode)).eval()
              for mode in ("channel", "time")}
    reference = ReferenceHusformer(shapes).eval()
    lflstm = LFLSTM(LFLSTMConfig(modalities=list(RAW_MOCAS_MODALITIES),
                                 **architectures.get("lflstm").fit_defaults)).eval()
    print(f"parameters: ours channel {count_parameters(models['channel'])}, ours time "
          f"{count_parameters(models['time'])}, reference {count_parameters(reference)}, "
          f"lflstm {count_parameters(lflstm)} ({lflstm.config.hidden_size} hidden)")
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")

    default_p50 = None
    if not args.training_only:
        default_p50 = _inference(models, reference, lflstm, rounds, per_round)

    train_inputs = _windows(TRAIN_BATCH, seed=2)
    train_tensors = {k: torch.from_numpy(v) for k, v in train_inputs.items()}
    labels = torch.arange(TRAIN_BATCH) % 3
    one_adam = {"loop": {"foreach": False}, "foreach": {"foreach": True},
                "fused": {"fused": True}}.get(args.adam)

    def ours_optimiser(model: torch.nn.Module) -> torch.optim.Optimizer:
        if one_adam is None:
            return make_optimiser(model.parameters(), FitSettings())
        return torch.optim.Adam(model.parameters(), lr=1e-3, **one_adam)

    train_calls = {}
    for mode in ("channel", "time"):
        model = Husformer(models[mode].config).train()
        train_calls[f"ours-{mode}"] = _training_step(
            model, ours_optimiser(model), lambda m=model: m(train_tensors), labels)
    lflstm_train = LFLSTM(lflstm.config).train()
    train_calls["lflstm"] = _training_step(
        lflstm_train, ours_optimiser(lflstm_train), lambda: lflstm_train(train_tensors), labels)
    reference_train = ReferenceHusformer(shapes).train()
    ordered = [train_tensors[m["name"]] for m in RAW_MOCAS_MODALITIES]
    train_calls["reference"] = _training_step(
        reference_train,
        torch.optim.Adam(reference_train.parameters(), lr=1e-3, **(one_adam or {})),
        lambda: reference_train(*ordered), labels)
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    training = _timed_rounds(train_calls, train_rounds, train_per_round, warmup=2, clock=clock)

    print()
    print(f"{'training (batch 64)':<22}{'win/s':>9}   (Adam: {args.adam}, clock: {args.clock})")
    train_rate = {name: TRAIN_BATCH / statistics.median(values) for name, values in training.items()}
    for name, rate in train_rate.items():
        print(f"{name:<22}{rate:>9.0f}")

    print()
    for name in ("ours-channel", "ours-time", "lflstm"):
        print(f"ratio {name} vs reference: training "
              f"{train_rate[name] / train_rate['reference']:.1f}x")
    if not args.training_only:
        print(f"apm_single_window_p50_ms={default_p50:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
