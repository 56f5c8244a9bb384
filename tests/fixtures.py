"""Shared test fixtures, made by committed code with a fixed seed.

`make_tiny_cohort(folder, seed=1)` writes exactly what
``awac simulate --preset tiny --seed 1 --out FOLDER`` writes: a `simulate`
artifact with ``recordings/P01_T1.mcap`` ... (5 participants x 3 trials of 20 s,
every topic, clean signals), ``trials.csv``, ``truth.json`` and ``manifest.json``.
It takes a few seconds; share one per test module, e.g.

    @pytest.fixture(scope="module")
    def cohort(tmp_path_factory):
        return make_tiny_cohort(tmp_path_factory.mktemp("cohort") / "tiny")
"""

from __future__ import annotations

from pathlib import Path


def make_tiny_cohort(folder: Path | str, seed: int = 1, bag_format: str = "mcap",
                     participants: int | None = None) -> Path:
    """The tiny preset at ``folder`` (``bag_format`` "mcap" or "db3"; fewer
    ``participants`` for a faster fixture). Returns the folder."""
    from mocas_tools.synthetic.cohort import build_cohort

    return build_cohort(out=Path(folder), preset="tiny", seed=seed, bag_format=bag_format,
                        participants=participants)


def one_torch_thread():
    """Generator for an autouse fixture: tiny tensors, so extra intra-op
    threads only contend on a shared machine (60 tiny training steps took 2 s
    on one thread and 50 s on two here). Use as
    ``one_thread = pytest.fixture(autouse=True)(one_torch_thread)``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def fit_tiny_batch(model, windows, labels, lr: float, steps: int) -> list[str]:
    """Train ``model`` on one batch with Adam; returns the names of the
    parameters that got no gradient at the first step. The model is left in
    eval mode."""
    import torch

    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    silent = None
    for _ in range(steps):
        optimiser.zero_grad()
        torch.nn.functional.cross_entropy(model(windows), labels).backward()
        if silent is None:
            silent = [name for name, p in model.named_parameters()
                      if p.grad is None or not p.grad.abs().sum() > 0]
        optimiser.step()
    model.eval()
    return silent or []
