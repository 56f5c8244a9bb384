"""An HPM fitted the paper's way on simulated operators: a MOCAS-style session
(every operator alone through the nine MOCAS conditions, cameras {1, 3, 5} x
speeds {100, 200, 300} mm/s, one 100 s trial each) scored, answered and
predicted by the study's own operator model, then fitted by hpm_fit exactly as
`awac fit-hpm` fits real trials (score / participant mean against ISA and the
APM's objective CWL).

The default HPM (`controllers.truth_hpm`) is the truth's detection curve,
which ignores that a score is summed over cameras; this one is what the
pipeline would learn from such people, so the sensitivity table can show how
much the study's verdict depends on that choice.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from awac.study.operators import Operators, StudyParams, draw_operators
from awac.study.tasks import stream
from mocas_tools.synthetic.params import MOCAS_CONDITIONS

STREAM_CALIBRATION = 20  # beside tasks.py's streams 1-8


def simulated_mocas_trials(params: StudyParams, seed: int, pairs: int = 11) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(trials with participant, trial, cameras, robot_speed, isa, score;
    objective CWL per trial) for 2 x `pairs` simulated operators."""
    operators = draw_operators(params, pairs, stream(seed, STREAM_CALIBRATION, 0))
    rng = stream(seed, STREAM_CALIBRATION, 1)
    people = [f"P{index + 1:02d}" for index in range(operators.offset.size)]
    no_practice = np.zeros((pairs, 1))
    trials, objective = [], []
    for trial, (cameras, speed) in enumerate(MOCAS_CONDITIONS, start=1):
        at_speed = Operators(**{**operators.__dict__, "params": params.replace(robot_speed=speed)})
        held = np.full(operators.shape, cameras)
        latent = at_speed.latent(held, rng.normal(0.0, params.state_sd, size=operators.shape))
        score = at_speed.set_score(held, latent, no_practice, rng).ravel()
        isa = at_speed.isa_answer(latent, rng).ravel()
        predicted, _ = at_speed.apm_prediction(latent, rng)
        for index, person in enumerate(people):
            trials.append({"participant": person, "trial": trial, "cameras": cameras,
                           "robot_speed": speed, "isa": float(isa[index]), "score": float(score[index])})
            objective.append({"participant": person, "trial": trial,
                              "objective_cwl": float(predicted.ravel()[index])})
    return pd.DataFrame(trials), pd.DataFrame(objective)


def simulated_mocas_hpm(params: StudyParams, seed: int, alpha: float = 0.5, beta: float = 0.5):
    """hpm_fit's HPM for the simulated MOCAS session (no bootstrap)."""
    from hpm_fit.estimate import fit_hpm_detailed

    trials, objective = simulated_mocas_trials(params, seed)
    fit = fit_hpm_detailed(trials, objective, alpha=alpha, beta=beta, n_bootstrap=0,
                           inputs={"source": "simulated-mocas"}, where="simulated MOCAS trials")
    return fit.model
