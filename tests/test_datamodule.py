"""The training loaders' batches: one read per batch (WindowRows.__getitems__)
gives exactly the batches of per-window indexing and torch's default collation."""

import numpy as np
import pandas as pd
import torch
from torch.utils.data import DataLoader

from husformer.datamodule import WindowRows, batch_as_is
from mocas_tools.windows import ModalityShape, WindowSet


class PerWindow(WindowRows):
    __getitems__ = None  # the DataLoader's fetcher then indexes window by window


def test_gathered_batches_equal_per_window_collation():
    generator = torch.Generator().manual_seed(0)
    inputs = {"bvp": torch.randn(50, 1, 64, generator=generator),
              "eeg": torch.randn(50, 5, 32, generator=generator)}
    labels = torch.randint(0, 3, (50,), generator=generator)
    windows = WindowSet(pd.DataFrame({"label": labels.numpy()}),
                        {name: tensor.numpy() for name, tensor in inputs.items()},
                        {"bvp": ModalityShape(1, 64, 64.0, []),
                         "eeg": ModalityShape(5, 32, 32.0, [])},
                        {})
    everything = np.arange(50)

    def batches(dataset, **options):
        return list(DataLoader(dataset, batch_size=16, shuffle=True,
                               generator=torch.Generator().manual_seed(3), **options))

    gathered = batches(WindowRows(windows, everything, labels.numpy()), collate_fn=batch_as_is)
    collated = batches(PerWindow(windows, everything, labels.numpy()))
    assert len(gathered) == len(collated) == 4
    for (gathered_inputs, gathered_labels), (collated_inputs, collated_labels) in zip(
            gathered, collated):
        assert torch.equal(gathered_labels, collated_labels)
        assert gathered_inputs.keys() == collated_inputs.keys()
        for name in inputs:
            assert torch.equal(gathered_inputs[name], collated_inputs[name])
    # The order is the seeded shuffle's, not the stored one.
    assert not torch.equal(gathered[0][1], labels[:16])
