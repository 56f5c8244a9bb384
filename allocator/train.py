"""Training (stable-baselines3 on CPU) on the allocation environment, with an
evaluation callback that tracks the policy's ratio to the exact oracle and a
progress bar on stderr.

`TrainConfig.for_team` gives the defaults for a team size, the settings
measured to reach >= 0.99 of the oracle at n = 2, 4 and 8 within a few CPU
minutes (docs/allocator.md has the measurements).
"""

from __future__ import annotations

import csv
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from allocator.allocations import AllocationBounds
from allocator.baselines import oracle_allocation
from allocator.codec import CODECS
from allocator.env import REWARDS, WorkloadAllocationEnv
from allocator.evaluate import STATES, make_states, oracle_ratio
from allocator.networks import ACTIVATIONS, ACTORS, activation_class
from allocator.team import TeamModel, allocation_value
from mocas_tools.progress import make_progress
from mocas_tools.settings import SettingError, check_settings, setting

CURVE_FILE = "training_curve.csv"
# What training_curve.csv holds: the same bytes on every run of a seed. The
# seconds each row took (wall_s, cpu_s) differ run to run and go to the
# run record (mocas_tools.artifacts.run_record: info["curve_seconds"]).
CURVE_COLUMNS = ("timesteps", "ratio_to_oracle")
CURVE_SECONDS = ("wall_s", "cpu_s")
# Attributes of the SB3 model that differ between runs of one seed: its clock
# (the start time, each episode's time since it) and the pickled learning-rate
# schedule (its closure pickles differently in each process). Left out of the
# saved zip; learn() sets the clock anew and loading rebuilds the schedule from
# learning_rate.
SB3_CLOCK_ATTRIBUTES = ("start_time", "ep_info_buffer", "ep_success_buffer", "lr_schedule")
# A zip member's date and time when the zip is rewritten: the earliest a zip can hold.
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
TARGET_RATIO = 0.99
# Stable-baselines3 algorithms: name (as eval.json names the learned method) ->
# class name in stable_baselines3. Both take the same actor-critic policies.
ALGORITHMS = {"ppo": "PPO", "a2c": "A2C"}
# Settings an algorithm needs other than PPO's: A2C takes one gradient step
# per rollout, so it wants short rollouts (and a gentler learning rate).
ALGORITHM_DEFAULTS = {"a2c": {"n_steps": 16, "learning_rate": 1e-3}}


@dataclass(kw_only=True)
class TrainSettings:
    """What a user chooses of a trained allocator: train-allocator's options
    (awac.cli derives them from these `mocas_tools.settings.setting` fields)
    and the parameters of ``awac.stages.train_allocator``. `TrainConfig`
    adds the training internals and fills in the defaults given as None."""

    operators: int = setting(2, "human operators n", minimum=1)
    cameras: int = setting(6, "cameras W shared by the team", minimum=1)
    min_cameras: int = setting(1, "fewest cameras per operator", minimum=0)
    max_cameras: int = setting(5, "most cameras per operator", minimum=1)
    reward: str = setting("dense", "dense: the change in P_team; sparse: the paper's 0.33 when "
                          "P_team rises", choices=REWARDS)
    algorithm: str = setting("ppo", "stable-baselines3 algorithm", choices=tuple(ALGORITHMS),
                             flag="algo")
    codec: str = setting("scores", "action codec: index (one action per feasible allocation) or "
                         "scores (per-operator scores decoded by the knapsack programme)",
                         choices=tuple(CODECS))
    # None: by the codec (default_actor).
    actor: str | None = setting(None, "actor network: per-operator (one MLP shared by the "
                                "operators; scores codec only) or mlp (the whole observation) "
                                "(default: per-operator, mlp with --codec index)",
                                choices=ACTORS, nullable=True)
    transition_noise_sd: float = setting(0.0, "sd of Gaussian noise added to CWL transitions",
                                         minimum=0, flag="noise-sd")
    # None: by team size (team_defaults).
    timesteps: int | None = setting(None, "environment steps of training (default: by team "
                                    "size)", minimum=1, nullable=True)
    n_envs: int = setting(8, "vectorised environments", minimum=1)
    seed: int = setting(0, "random seed")

    def __post_init__(self) -> None:
        check_settings(self, "TrainConfig")


@dataclass(kw_only=True)
class TrainConfig(TrainSettings):
    """Everything that shapes a trained allocator: the `TrainSettings` a
    user chooses, with their by-team-size and by-codec defaults filled in,
    and the training internals below (their values measured in
    docs/allocator.md)."""

    max_sets: int = 3
    learning_rate: float = 3e-3
    learning_rate_final: float = 1e-4
    n_steps: int = 256
    batch_size: int = 256
    n_epochs: int = 10
    gamma: float = 0.0
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    clip_range: float = 0.2
    hidden_sizes: list[int] = field(default_factory=lambda: [128, 128])
    activation: str = setting("tanh", "the networks' activation", choices=ACTIVATIONS, cli=False)
    eval_every: int = 10_000
    eval_states: int = 2_000
    # The networks are tiny: extra torch threads only add synchronisation, and
    # on a shared machine they oversubscribe the cores.
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.actor is None:
            self.actor = default_actor(self.codec)
        if self.timesteps is None:
            self.timesteps = team_defaults(self.bounds())["timesteps"]
        check_settings(self, "TrainConfig")
        if self.actor == "per-operator" and self.codec != "scores":
            # A SettingError, so that the CLI names the option (--actor) as typed.
            raise SettingError("actor", self.actor, "outputs scores per operator; it needs "
                               f"codec=scores (--codec scores), not {self.codec!r}", "TrainConfig")

    @classmethod
    def for_team(cls, operators: int = 2, cameras: int = 6, min_cameras: int = 1,
                 max_cameras: int = 5, **overrides: Any) -> TrainConfig:
        """The defaults for this team size (team_defaults) and algorithm, then
        `overrides` (one given as None keeps its default)."""
        bounds = AllocationBounds(operators, cameras, min_cameras, max_cameras)
        overrides = {name: value for name, value in overrides.items() if value is not None}
        algorithm = overrides.get("algorithm", cls.algorithm)
        return cls(operators=operators, cameras=cameras, min_cameras=min_cameras,
                   max_cameras=max_cameras, **{**team_defaults(bounds),
                                               **ALGORITHM_DEFAULTS.get(algorithm, {}), **overrides})

    @classmethod
    def from_settings(cls, settings: TrainSettings) -> TrainConfig:
        """The config a train-allocator run trains with: its settings with the
        defaults for its team size (`for_team`)."""
        return cls.for_team(**asdict(settings))

    def bounds(self) -> AllocationBounds:
        return AllocationBounds(self.operators, self.cameras, self.min_cameras, self.max_cameras)

    def env_kwargs(self) -> dict[str, Any]:
        return {"operators": self.operators, "cameras": self.cameras,
                "min_cameras": self.min_cameras, "max_cameras": self.max_cameras,
                "reward": self.reward, "max_sets": self.max_sets,
                "transition_noise_sd": self.transition_noise_sd, "codec": self.codec}

    def to_params(self) -> dict[str, Any]:
        return asdict(self)


def default_actor(codec: str) -> str:
    """The actor network when none is chosen: per-operator scores need the
    score codec, so the index codec's is the MLP."""
    return "per-operator" if codec == "scores" else "mlp"


def team_defaults(bounds: AllocationBounds) -> dict[str, Any]:
    """The training settings that depend on the team size (measured in
    docs/allocator.md): 100,000 steps up to four operators, 25,000 per
    operator beyond (the per-operator actor learns from every operator's
    samples, but a larger team's allocation has more ways to miss)."""
    return {"timesteps": max(100_000, 25_000 * bounds.operators)}


def _linear_schedule(start: float, end: float):
    # SB3 passes the remaining progress, 1 -> 0.
    return lambda remaining: end + (start - end) * remaining


def make_callbacks(team: TeamModel, config: TrainConfig, show_progress: bool,
                   log_evaluations: bool = False):
    from stable_baselines3.common.callbacks import BaseCallback

    class OracleRatioCallback(BaseCallback):
        """Every `eval_every` steps: the deterministic policy's mean P_team' on a
        fixed set of held-out states, over the oracle's (the training curve),
        with the wall and process CPU seconds since training started."""

        def __init__(self):
            super().__init__()
            bounds = config.bounds()
            # A seed apart from training's so the curve is measured on unseen states.
            self.states = make_states(team, bounds, config.eval_states, seed=config.seed + 10_007)
            self.oracle_value = allocation_value(
                self.states.table, oracle_allocation(self.states.table, self.states.current, bounds),
                bounds)
            self.bounds = bounds
            self.rows: list[dict[str, float]] = []
            self.next_eval = 0
            self.started = (time.perf_counter(), time.process_time())

        def ratio_now(self) -> float:
            env = self.training_env.envs[0].unwrapped
            observation = env.scaling.observe(self.states.objective, self.states.subjective,
                                              self.states.current)
            action, _ = self.model.predict(observation, deterministic=True)
            return oracle_ratio(self.states, self.bounds, env.codec.to_allocation(action),
                                self.oracle_value)

        def record(self) -> None:
            ratio = self.ratio_now()
            self.rows.append({"timesteps": int(self.num_timesteps), "ratio_to_oracle": ratio,
                              "wall_s": round(time.perf_counter() - self.started[0], 2),
                              "cpu_s": round(time.process_time() - self.started[1], 2)})
            if log_evaluations:
                print(" ".join(f"{key}={value:.4f}" if key == "ratio_to_oracle" else f"{key}={value}"
                               for key, value in self.rows[-1].items()), file=sys.stderr, flush=True)

        def _on_training_start(self) -> None:
            self.started = (time.perf_counter(), time.process_time())

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.record()
                self.next_eval = self.num_timesteps + config.eval_every
            return True

        def _on_training_end(self) -> None:
            if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
                self.record()

    class ProgressCallback(BaseCallback):
        def _on_training_start(self) -> None:
            self.progress = make_progress()
            self.progress.start()
            self.task = self.progress.add_task(
                f"train-allocator: {config.algorithm.upper()} steps", total=config.timesteps)

        def _on_step(self) -> bool:
            self.progress.update(self.task, completed=min(self.num_timesteps, config.timesteps))
            return True

        def _on_training_end(self) -> None:
            self.progress.stop()

    evaluation = OracleRatioCallback()
    callbacks = [evaluation] + ([ProgressCallback()] if show_progress else [])
    return evaluation, callbacks


def algorithm_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The algorithm's own settings from the config (PPO's clipping and epochs
    have no A2C counterpart)."""
    common = {"learning_rate": _linear_schedule(config.learning_rate, config.learning_rate_final),
              "n_steps": config.n_steps, "gamma": config.gamma, "gae_lambda": config.gae_lambda,
              "ent_coef": config.ent_coef}
    if config.algorithm == "ppo":
        return {**common, "batch_size": config.batch_size, "n_epochs": config.n_epochs,
                "clip_range": config.clip_range}
    return common


def policy_for(config: TrainConfig) -> tuple[Any, dict[str, Any]]:
    """The SB3 policy for the codec and its own keyword arguments: SB3's MLP
    policy (a categorical over the allocations) for the index codec, the
    allocation distribution (allocator.score_policy) for the score codec."""
    if config.codec == "index":
        return "MlpPolicy", {}
    from allocator.score_policy import AllocationScorePolicy

    return AllocationScorePolicy, {"allocation_bounds": (config.operators, config.cameras,
                                                         config.min_cameras, config.max_cameras),
                                   "actor": config.actor}


def build_model(team: TeamModel, config: TrainConfig):
    import stable_baselines3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    # The env steps in microseconds; subprocesses would cost more in IPC than
    # they save, so the vectorised envs share one process.
    vec_env = make_vec_env(WorkloadAllocationEnv, n_envs=config.n_envs, seed=config.seed,
                           vec_env_cls=DummyVecEnv, env_kwargs={"hpm": team, **config.env_kwargs()})
    activation = activation_class(config.activation)
    policy, policy_kwargs = policy_for(config)
    policy_kwargs.update(net_arch={"pi": list(config.hidden_sizes), "vf": list(config.hidden_sizes)},
                         activation_fn=activation)
    algorithm = getattr(stable_baselines3, ALGORITHMS[config.algorithm])
    model = algorithm(policy, vec_env, seed=config.seed, device="cpu", verbose=0,
                      policy_kwargs=policy_kwargs, **algorithm_kwargs(config))
    # Without a logger of its own, SB3 creates an empty /tmp/SB3-<date> folder on
    # every learn(); the training curve is kept by our callback instead.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def train(team: TeamModel, config: TrainConfig, show_progress: bool = True,
          log_evaluations: bool = False):
    """Train and return (model, training curve rows)."""
    import torch

    threads_before = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    try:
        model = build_model(team, config)
        evaluation, callbacks = make_callbacks(team, config, show_progress, log_evaluations)
        model.learn(total_timesteps=config.timesteps, callback=callbacks)
    finally:
        torch.set_num_threads(threads_before)
    return model, evaluation.rows


def reached_at(curve: list[dict[str, float]], target: float = TARGET_RATIO) -> dict[str, Any] | None:
    """The first curve row from which the ratio stays >= target (None if it never does)."""
    reached = None
    for row in curve:
        if row["ratio_to_oracle"] < target:
            reached = None
        elif reached is None:
            reached = row
    return reached


def policy_config(team: TeamModel, config: TrainConfig) -> dict[str, Any]:
    from allocator.codec import make_codec
    from allocator.env import ObservationScaling

    bounds = config.bounds()
    scaling = ObservationScaling.for_team(team, bounds)
    codec = make_codec(config.codec, bounds)
    return {"operators": config.operators, "cameras": config.cameras,
            "min_cameras": config.min_cameras, "max_cameras": config.max_cameras,
            "observation_size": scaling.observation_size(config.operators),
            "codec": codec.to_dict(), "actor": config.actor, "output_size": codec.output_size,
            "algorithm": config.algorithm,
            "scaling": scaling.to_dict(), "hidden_sizes": list(config.hidden_sizes),
            "activation": config.activation, "hpm_fingerprint": team.hpm_fingerprint}


def sb3_file(config: TrainConfig) -> str:
    """The stable-baselines3 zip, named by its algorithm (ppo.zip as before)."""
    return f"{config.algorithm}.zip"


def save_training(model, curve: list[dict[str, float]], team: TeamModel, config: TrainConfig,
                  folder: Path) -> None:
    """policy.pt + policy.json (pickle-free inference), the SB3 zip, the curve CSV."""
    from allocator.policy import export_sb3_policy

    export_sb3_policy(model, folder, policy_config(team, config))
    model.save(folder / sb3_file(config), exclude=list(SB3_CLOCK_ATTRIBUTES))
    _deterministic_zip(folder / sb3_file(config))
    with open(folder / CURVE_FILE, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(CURVE_COLUMNS), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(curve)


def _deterministic_zip(path: Path) -> None:
    """Rewrite SB3's zip so that two runs of a seed write the same bytes:
    every member dated ZIP_EPOCH (zipfile stamps a member written from bytes
    with the time of writing), and in its ``data`` member each serialized
    class without the readable listing SB3 writes beside it (the reprs of the
    class's attributes, which hold memory addresses, ``<function ... at
    0x7f...>``); loading restores a class from its ``:serialized:`` entry alone."""
    import json
    import zipfile

    with zipfile.ZipFile(path) as archive:
        members = [(info, archive.read(info)) for info in archive.infolist()]
    with zipfile.ZipFile(path, "w") as archive:
        for info, content in members:
            if info.filename == "data":
                content = _without_class_listings(json.loads(content)).encode()
            dated = zipfile.ZipInfo(info.filename, date_time=ZIP_EPOCH)
            dated.compress_type, dated.external_attr = info.compress_type, info.external_attr
            archive.writestr(dated, content)


def _without_class_listings(data: dict) -> str:
    import json

    kept = {key: ({part: item[part] for part in (":type:", ":serialized:") if part in item}
                  if isinstance(item, dict) and ":serialized:" in item else item)
            for key, item in data.items()}
    return json.dumps(kept, indent=4)


ALLOCATOR_STAGE = "train-allocator"
# Bump when the artifact's meaning changes (observation layout, files).
# 2: action codecs and policy.json format_version 2, algorithm-named files and keys.
ALLOCATOR_STAGE_VERSION = 2
EVAL_FILE = "eval.json"
HPM_COPY = "hpm.json"


def train_allocator_artifact(hpm: Path | str | TeamModel, config: TrainConfig,
                             root: Path | str, eval_states: int = STATES, force: bool = False,
                             show_progress: bool = True) -> Path:
    """The train-allocator stage: training, export, and the final evaluation,
    written as ROOT/checkpoints/allocator/allocator-<fingerprint>/. ``hpm``: an
    hpm.json or fit-hpm artifact, or the `TeamModel` already loaded from one."""
    import json
    import shutil

    from allocator.evaluate import check_states, evaluate_methods
    from allocator.policy import load_policy
    from allocator.team import load_team_model
    from mocas_tools.artifacts import build, plan

    team = hpm if isinstance(hpm, TeamModel) else load_team_model(hpm)
    check_states(eval_states, "eval_states")
    # Building one env checks the bounds and the action count before anything is written.
    WorkloadAllocationEnv(team, **config.env_kwargs())
    artifact = plan(Path(root) / "checkpoints" / "allocator", "allocator", ALLOCATOR_STAGE,
                    ALLOCATOR_STAGE_VERSION, {**config.to_params(), "eval_states": eval_states},
                    {"hpm": team.hpm_fingerprint})

    def fill(writer) -> None:
        started = time.perf_counter(), time.process_time()
        model, curve = train(team, config, show_progress=show_progress)
        train_seconds, train_cpu_seconds = (time.perf_counter() - started[0],
                                            time.process_time() - started[1])
        save_training(model, curve, team, config, writer.folder)
        shutil.copyfile(team.hpm_path, writer.folder / HPM_COPY)
        # Evaluate the exported, pickle-free policy: what users load is what is measured.
        policy = load_policy(writer.folder, verify=False)  # just written, not yet an artifact
        name = config.algorithm
        document = evaluate_methods(team, config.bounds(), {name: policy.allocate}, eval_states,
                                    seed=config.seed)
        (writer.folder / EVAL_FILE).write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
        reached = reached_at(curve)
        writer.info.update({
            "algorithm": name, "codec": config.codec, "actor": config.actor,
            "feasible_allocations": config.bounds().count(),
            "steps_to_99_percent_of_oracle": reached["timesteps"] if reached else None,
            "final_curve_ratio_to_oracle": curve[-1]["ratio_to_oracle"] if curve else None,
            f"{name}_ratio_to_oracle": document[f"{name}_ratio_to_oracle"],
            f"{name}_beats_random": document[f"{name}_beats_random"],
        })
        # What another run of the same seed would not repeat: the run record's.
        writer.run_info.update({
            "train_seconds": round(train_seconds, 2),
            "train_cpu_seconds": round(train_cpu_seconds, 2),
            "seconds_to_99_percent_of_oracle": reached["wall_s"] if reached else None,
            "curve_seconds": [{key: row[key] for key in ("timesteps", *CURVE_SECONDS)}
                              for row in curve],
            "hpm_source": team.hpm_path,
        })

    return build(artifact, fill, force=force)
