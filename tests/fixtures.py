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
