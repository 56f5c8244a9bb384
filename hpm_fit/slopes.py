"""Workload -> CWL: the slope of a source's CWL against the camera count.

The paper's transition S' = S + delta_w assumes one CWL unit per camera on
both scales. Here the slope is estimated from the data with a per-participant
intercept (people differ in their baseline CWL, not, to first order, in how
much one more camera adds):

    cwl_ij = a_i + k * cameras_ij + e_ij.

By the Frisch-Waugh-Lovell theorem, least squares with participant dummies
gives the same k as the regression through the origin of within-participant
deviations, which is what is computed: it needs no (n x participants) design
matrix and is exact.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from mocas_tools.errors import InputError


def cwl_per_camera(cameras, cwl, participant, source: str = "source") -> float:
    """k in cwl = a_participant + k * cameras, by least squares."""
    frame = pd.DataFrame({"participant": np.asarray(participant),
                          "cameras": np.asarray(cameras, dtype=np.float64),
                          "cwl": np.asarray(cwl, dtype=np.float64)})
    if not np.isfinite(frame[["cameras", "cwl"]].to_numpy()).all():
        raise InputError(f"{source}: non-finite cameras or CWL in the slope regression")
    centred = frame[["cameras", "cwl"]] - frame.groupby("participant")[["cameras", "cwl"]].transform("mean")
    camera_variation = float(np.dot(centred["cameras"], centred["cameras"]))
    if camera_variation == 0:
        raise InputError(f"{source}: the camera count never varies within a participant; "
                         "the CWL-per-camera slope is undetermined (use --slope-rule unit)")
    return float(np.dot(centred["cameras"], centred["cwl"]) / camera_variation)
