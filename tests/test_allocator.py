"""The allocator: feasible allocations, baselines and the exact oracle, the
Gymnasium environment, PPO training and its pickle-free export, evaluation and
the train-allocator / evaluate commands. Fixture: tests/data/hpm_fixture.json."""

from __future__ import annotations

import itertools
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from allocator.allocations import AllocationBounds
from allocator.baselines import (brute_force_oracle, fixed_allocation, greedy_allocation,
                                 knapsack_oracle, random_allocation)
from allocator.team import allocation_value, load_team_model
from mocas_tools.errors import ArtifactError, InputError

HPM_FIXTURE = Path(__file__).parent / "data" / "hpm_fixture.json"
METHOD_ORDER = ["ppo", "random", "fixed", "greedy", "oracle"]


@pytest.fixture(scope="module")
def team():
    return load_team_model(HPM_FIXTURE)


@pytest.fixture(autouse=True)
def loud_afterwards():
    """`main([... "--quiet"])` silences status lines process-wide; later tests
    (test_cli's summary test among them) expect them back."""
    from mocas_tools.progress import set_quiet

    yield
    set_quiet(False)


def tiny_config(**overrides):
    from allocator.train import TrainConfig

    values = dict(timesteps=512, n_envs=2, n_steps=64, batch_size=64, n_epochs=2,
                  hidden_sizes=[16, 16], eval_every=256, eval_states=64, seed=3)
    values.update(overrides)
    return TrainConfig(**values)


# --- feasible allocations -------------------------------------------------------

@pytest.mark.parametrize("operators,cameras,low,high", [(2, 6, 1, 5), (3, 7, 0, 4), (4, 12, 1, 5), (1, 3, 1, 5)])
def test_enumeration_matches_product_filter(operators, cameras, low, high):
    bounds = AllocationBounds(operators, cameras, low, high)
    expected = sorted(combo for combo in itertools.product(range(low, high + 1), repeat=operators)
                      if sum(combo) == cameras)
    enumerated = [tuple(row) for row in bounds.enumerate()]
    assert enumerated == expected
    assert bounds.count() == len(expected)


def test_sampling_is_feasible_and_uniform():
    bounds = AllocationBounds(3, 7, 1, 4)
    draws = bounds.sample(np.random.default_rng(0), size=24_000)
    assert bounds.is_feasible(draws).all()
    counts = np.array([np.sum(np.all(draws == row, axis=1)) for row in bounds.enumerate()])
    expected = len(draws) / bounds.count()
    # chi-square with 11 degrees of freedom; 35 is far beyond its 0.9999 quantile
    assert np.sum((counts - expected) ** 2 / expected) < 35


def test_counting_scales_without_enumerating():
    bounds = AllocationBounds(8, 40, 1, 10)
    assert bounds.count() == 4_303_545
    with pytest.raises(InputError, match="feasible allocations"):
        bounds.enumerate(limit=10_000)


@pytest.mark.parametrize("args", [(0, 6, 1, 5), (2, 11, 1, 5), (2, 1, 1, 5), (2, 6, 4, 3)])
def test_impossible_bounds_are_input_errors(args):
    with pytest.raises(InputError):
        AllocationBounds(*args)


def test_equal_split():
    assert AllocationBounds(2, 6).equal_split().tolist() == [3, 3]
    assert AllocationBounds(3, 8, 1, 5).equal_split().tolist() == [3, 3, 2]


# --- baselines and the oracle -----------------------------------------------------

def test_knapsack_oracle_agrees_with_brute_force_on_random_instances():
    rng = np.random.default_rng(7)
    for _ in range(60):
        operators = int(rng.integers(1, 6))
        low = int(rng.integers(0, 3))
        high = low + int(rng.integers(0, 4))
        cameras = int(rng.integers(operators * low, operators * high + 1))
        bounds = AllocationBounds(operators, cameras, low, high)
        # Arbitrary tables, not only Gaussian ones: the DP must be exact for any.
        table = rng.normal(size=(50, operators, bounds.choices_per_operator))
        current = bounds.sample(rng, size=50)
        dp = knapsack_oracle(table, current, bounds)
        brute = brute_force_oracle(table, current, bounds)
        assert bounds.is_feasible(dp).all()
        np.testing.assert_allclose(allocation_value(table, dp, bounds),
                                   allocation_value(table, brute, bounds), rtol=0, atol=1e-12)


def test_oracle_agrees_with_brute_force_on_hpm_states(team):
    rng = np.random.default_rng(1)
    for operators, cameras in [(2, 6), (3, 9), (4, 12)]:
        bounds = AllocationBounds(operators, cameras, 1, 5)
        objective = rng.uniform(*team.objective_range, (500, operators))
        subjective = rng.uniform(*team.subjective_range, (500, operators))
        current = bounds.sample(rng, size=500)
        table = team.performance_by_count(objective, subjective, current, bounds)
        np.testing.assert_allclose(
            allocation_value(table, knapsack_oracle(table, current, bounds), bounds),
            allocation_value(table, brute_force_oracle(table, current, bounds), bounds), atol=1e-12)


def test_baselines_are_feasible_and_ordered_at_n8_w40(team):
    rng = np.random.default_rng(2)
    bounds = AllocationBounds(8, 40, 1, 10)
    objective = rng.uniform(*team.objective_range, (300, 8))
    subjective = rng.uniform(*team.subjective_range, (300, 8))
    current = bounds.sample(rng, size=300)
    table = team.performance_by_count(objective, subjective, current, bounds)
    values = {}
    for name, chosen in {"oracle": knapsack_oracle(table, current, bounds),
                         "greedy": greedy_allocation(table, current, bounds),
                         "fixed": fixed_allocation(table, current, bounds),
                         "random": random_allocation(table, current, bounds, rng)}.items():
        assert bounds.is_feasible(chosen).all(), name
        values[name] = allocation_value(table, chosen, bounds)
    now = allocation_value(table, current, bounds)
    for name in ("greedy", "fixed", "random"):
        assert np.all(values["oracle"] >= values[name] - 1e-12)
    assert np.all(values["greedy"] >= now - 1e-12)  # hill climbing never loses
    assert values["random"].mean() < values["greedy"].mean()


def test_transition_follows_the_hpm_slopes(team):
    bounds = AllocationBounds(2, 6)
    table = team.performance_by_count(np.array([1.0, 0.5]), np.array([0.0, -1.0]), np.array([2, 4]), bounds)
    # Operator 0 going from 2 to 5 cameras: S' = S + k * 3 per source.
    expected = team.hpm.performance(1.0 + 3 * team.objective_per_camera, 0.0 + 3 * team.subjective_per_camera)
    assert table[0, 5 - bounds.min_cameras] == pytest.approx(float(expected))


# --- the environment --------------------------------------------------------------

@pytest.mark.slow
def test_both_check_envs_pass_without_warnings(team):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env as gymnasium_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    import allocator

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kwargs in ({}, {"reward": "dense", "transition_noise_sd": 0.1},
                       {"operators": 4, "cameras": 12}, {"operators": 8, "cameras": 40, "min_cameras": 4,
                                                          "max_cameras": 6},
                       {"codec": "scores"}, {"codec": "scores", "reward": "dense", "transition_noise_sd": 0.1},
                       {"codec": "scores", "operators": 8, "cameras": 40, "max_cameras": 10}):
            env = gym.make(allocator.ENV_ID, hpm=str(HPM_FIXTURE), **kwargs)
            gymnasium_check_env(env.unwrapped)
            sb3_check_env(allocator.WorkloadAllocationEnv(team, **kwargs), warn=True)


def test_reward_termination_and_truncation(team):
    from allocator.env import PAPER_REWARD, WorkloadAllocationEnv

    env = WorkloadAllocationEnv(team, reward="sparse")
    dense = WorkloadAllocationEnv(team, reward="dense")
    rng = np.random.default_rng(0)
    seen_improve = seen_worse = False
    for seed in range(40):
        _, info = env.reset(seed=seed)
        _, dense_info = dense.reset(seed=seed)
        assert np.array_equal(info["cameras_per_operator"], dense_info["cameras_per_operator"])
        action = int(rng.integers(env.action_space.n))
        _, reward, terminated, truncated, after = env.step(action)
        _, dense_reward, _, _, _ = dense.step(action)
        assert np.array_equal(after["cameras_per_operator"], env.codec.to_allocation(action))
        assert dense_reward == pytest.approx(after["p_team"] - info["p_team"])
        if after["p_team"] > info["p_team"]:
            seen_improve = True
            assert reward == PAPER_REWARD and not terminated
        elif after["p_team"] < info["p_team"]:
            seen_worse = True
            assert reward == 0.0 and terminated and not truncated
    assert seen_improve and seen_worse
    # Staying put keeps P_team, so the episode runs its three sets and is truncated.
    _, info = env.reset(seed=5)
    stay = int(env.codec.to_action(info["cameras_per_operator"]))
    outcomes = [env.step(stay)[2:4] for _ in range(3)]
    assert outcomes == [(False, False), (False, False), (False, True)]


@pytest.mark.parametrize("codec", ["index", "scores"])
def test_same_seed_same_episode(team, codec):
    from allocator.env import WorkloadAllocationEnv

    def rollout(seed):
        env = WorkloadAllocationEnv(team, transition_noise_sd=0.05, codec=codec)
        observation, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        trace = [observation]
        for _ in range(3):
            observation, *_ = env.step(env.action_space.sample())
            trace.append(observation)
        return np.stack(trace)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11), rollout(12))


def test_bad_environment_options(team):
    from allocator.env import WorkloadAllocationEnv

    with pytest.raises(InputError, match="reward"):
        WorkloadAllocationEnv(team, reward="shaped")
    with pytest.raises(InputError, match="cameras=40"):
        WorkloadAllocationEnv(team, operators=2, cameras=40)
    with pytest.raises(InputError, match="feasible allocations.*scores codec"):
        WorkloadAllocationEnv(team, operators=8, cameras=40, min_cameras=1, max_cameras=10)
    with pytest.raises(InputError, match="codec='knapsack'"):
        WorkloadAllocationEnv(team, codec="knapsack")


def test_bad_hpm_inputs(tmp_path):
    with pytest.raises(InputError, match="no such"):
        load_team_model(tmp_path / "missing.json")
    broken = tmp_path / "hpm.json"
    broken.write_text("{not json")
    with pytest.raises(InputError, match="hpm.json"):
        load_team_model(broken)
    with pytest.raises(ArtifactError, match="not an artifact"):
        load_team_model(tmp_path)


def test_hpm_from_a_fit_hpm_artifact_folder(tmp_path):
    import shutil

    from mocas_tools.artifacts import build, plan

    def fill(writer):
        shutil.copyfile(HPM_FIXTURE, writer.folder / "hpm.json")

    folder = build(plan(tmp_path, "hpm", "fit-hpm", 1, {"seed": 0}), fill)
    team = load_team_model(folder)
    assert team.hpm_fingerprint == json.loads((folder / "manifest.json").read_text())["fingerprint"]
    assert team.objective_per_camera == pytest.approx(0.4)
    wrong_stage = build(plan(tmp_path, "other", "prepare", 1, {"seed": 0}), fill)
    with pytest.raises(ArtifactError, match="expected 'fit-hpm'"):
        load_team_model(wrong_stage)
    (folder / "hpm.json").write_text((folder / "hpm.json").read_text().replace("0.4", "0.5"))
    with pytest.raises(ArtifactError, match="sha256"):
        load_team_model(folder)


# --- PPO, export, inference ---------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("design", [
    {"codec": "index", "actor": "mlp"}, {"codec": "scores", "actor": "mlp"},
    {"codec": "scores", "actor": "per-operator", "operators": 3, "cameras": 9, "algorithm": "a2c"},
    {"codec": "scores", "actor": "per-operator"}])
def test_same_seed_same_actions_and_export_matches_sb3(team, tmp_path, design):
    """Both codecs and actors: a seed fixes the trained policy, and the exported
    pickle-free policy allocates exactly what the SB3 model's deterministic
    action decodes to."""
    from allocator.policy import load_policy
    from allocator.train import save_training, train

    config = tiny_config(**design)
    first, curve = train(team, config, show_progress=False)
    second, _ = train(team, config, show_progress=False)
    env = first.get_env().envs[0].unwrapped
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(64)])
    first_actions, _ = first.predict(observations, deterministic=True)
    second_actions, _ = second.predict(observations, deterministic=True)
    np.testing.assert_array_equal(first_actions, second_actions)
    assert curve[0]["timesteps"] <= config.eval_every and curve[-1]["timesteps"] >= config.timesteps
    assert set(curve[0]) == {"timesteps", "ratio_to_oracle", "wall_s", "cpu_s"}

    save_training(first, curve, team, config, tmp_path)
    policy = load_policy(tmp_path, verify=False)  # a bare folder, not an artifact
    assert policy.algorithm == config.algorithm and policy.codec.name == config.codec
    assert (tmp_path / f"{config.algorithm}.zip").is_file()
    states = [env.reset(seed=seed)[1] for seed in range(64)]
    allocated = policy.allocate(np.stack([s["objective_cwl"] for s in states]),
                                np.stack([s["subjective_cwl"] for s in states]),
                                np.stack([s["cameras_per_operator"] for s in states]))
    np.testing.assert_array_equal(allocated, env.codec.to_allocation(first_actions))
    assert config.bounds().is_feasible(allocated).all()
    single = policy.allocate(states[0]["objective_cwl"], states[0]["subjective_cwl"],
                             states[0]["cameras_per_operator"])
    assert single.shape == (config.operators,) and single.sum() == config.cameras


def test_policy_loading_refuses_bad_files(team, tmp_path):
    from allocator.policy import POLICY_WEIGHTS, load_policy
    from allocator.train import save_training, train

    model, curve = train(team, tiny_config(timesteps=128, eval_every=128), show_progress=False)
    save_training(model, curve, team, tiny_config(), tmp_path)
    policy = load_policy(tmp_path, verify=False)
    with pytest.raises(InputError, match="shape"):
        policy.allocate([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [2, 2, 2])
    with pytest.raises(InputError, match="not a feasible allocation"):
        policy.allocate([1.0, 1.0], [0.0, 0.0], [1, 1])
    (tmp_path / POLICY_WEIGHTS).write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="weights-only"):
        load_policy(tmp_path, verify=False)
    with pytest.raises(InputError, match="no such allocator"):
        load_policy(tmp_path / "nowhere")


# --- evaluation --------------------------------------------------------------------

@pytest.mark.slow
def test_evaluation_document(team):
    from allocator.evaluate import evaluate_methods

    bounds = AllocationBounds(2, 6)

    def oracle_policy(objective, subjective, current):
        table = team.performance_by_count(objective, subjective, current, bounds)
        return knapsack_oracle(table, current, bounds)

    document = evaluate_methods(team, bounds, {"ppo": oracle_policy}, states=300, seed=4)
    methods = document["methods"]
    assert list(methods) == METHOD_ORDER
    assert document["ppo_ratio_to_oracle"] == pytest.approx(1.0)
    assert methods["random"]["ratio_to_oracle"] < 0.9
    assert document["ppo_beats_random"] is True
    assert document["rm_anova"]["p_unc"] < 0.01
    pairs = {frozenset((test["a"], test["b"])) for test in document["pairwise_ttests_bonferroni"]}
    assert len(pairs) == 10
    # ppo == oracle on every state: their paired test is undefined and written as null
    identical = next(test for test in document["pairwise_ttests_bonferroni"]
                     if {test["a"], test["b"]} == {"ppo", "oracle"})
    assert identical["T"] is None or not np.isfinite(identical["T"]) or identical["T"] == 0
    json.dumps(document, allow_nan=False)

    stay = evaluate_methods(team, bounds, {"ppo": lambda o, s, current: current}, states=300, seed=4)
    assert stay["methods"]["oracle"]["mean"] == pytest.approx(methods["oracle"]["mean"])
    assert stay["ppo_ratio_to_oracle"] < 1.0


# --- commands ----------------------------------------------------------------------

@pytest.mark.slow
def test_train_allocator_and_evaluate_commands(tmp_path, capsys, monkeypatch):
    from allocator import train as train_module
    from awac import stages
    from awac.cli import main

    # The CLI's defaults train for minutes; shrink the network and rollout for the smoke test.
    tiny = {key: value for key, value in tiny_config().to_params().items()
            if key in ("n_steps", "batch_size", "n_epochs", "hidden_sizes", "eval_every", "eval_states")}
    monkeypatch.setattr(train_module, "team_defaults", lambda bounds: tiny)
    code = main(["train-allocator", "--hpm", str(HPM_FIXTURE), "--root", str(tmp_path), "--timesteps", "256",
                 "--n-envs", "2", "--eval-states", "40"])
    assert code == 0
    captured = capsys.readouterr()
    allocator_path = Path(captured.out.strip().splitlines()[-1])
    assert allocator_path.parent == tmp_path / "checkpoints" / "allocator"
    for name in ("policy.pt", "policy.json", "ppo.zip", "eval.json", "training_curve.csv", "hpm.json",
                 "manifest.json"):
        assert (allocator_path / name).is_file(), name
    manifest = json.loads((allocator_path / "manifest.json").read_text())
    assert manifest["stage"] == "train-allocator" and "ppo_ratio_to_oracle" in manifest["info"]
    assert manifest["params"]["n_steps"] == tiny["n_steps"] and manifest["params"]["timesteps"] == 256
    trained = json.loads((allocator_path / "eval.json").read_text())
    assert trained["learned_methods"] == ["ppo"] and trained["states"] == 40
    # The summary shows every method's ratio as eval.json has it, and PPO's p against random.
    summary = captured.err
    for name, values in trained["methods"].items():
        assert re.search(rf"^  {name} +{values['ratio_to_oracle']:.4f}", summary, re.MULTILINE), name
    assert "p vs random" in summary and "40 random states, n = 2, W = 6" in summary
    # The Python stage with the same options is the same artifact (team-size defaults included).
    assert stages.train_allocator(hpm=HPM_FIXTURE, timesteps=256, n_envs=2, eval_states=40,
                                  root=tmp_path) == allocator_path
    assert "train-allocator: up to date, reusing" in capsys.readouterr().err

    code = main(["evaluate", "--allocator", str(allocator_path), "--root", str(tmp_path), "--states", "50"])
    assert code == 0
    captured = capsys.readouterr()
    report = Path(captured.out.strip().splitlines()[-1])
    assert report.parent == tmp_path / "reports"
    document = json.loads((report / "eval.json").read_text())
    assert document["states"] == 50 and list(document["methods"]) == METHOD_ORDER
    assert "50 random states" in captured.err and "oracle" in captured.err
    # A reused artifact shows the same summary (read from the artifact, not from the run).
    assert main(["evaluate", "--allocator", str(allocator_path), "--root", str(tmp_path),
                 "--states", "50"]) == 0
    reused = capsys.readouterr().err
    assert "up to date, reusing" in reused and reused.endswith(captured.err)
    assert stages.evaluate(allocator=allocator_path, states=50, root=tmp_path) == report
    assert stages.evaluate(allocator=str(allocator_path), states=50, seed=1,
                           root=tmp_path) != report
    capsys.readouterr()
    assert main(["evaluate", "--allocator", str(allocator_path), "--root", str(tmp_path),
                 "--states", "50", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_commands_refuse_bad_input_in_one_line(tmp_path, capsys):
    from awac.cli import main

    code = main(["train-allocator", "--hpm", str(tmp_path / "none.json"), "--root", str(tmp_path), "--quiet"])
    error = capsys.readouterr().err.strip()
    assert code == 2 and "none.json" in error and len(error.splitlines()) == 1
    code = main(["train-allocator", "--hpm", str(HPM_FIXTURE), "--root", str(tmp_path), "--cameras", "40",
                 "--quiet"])
    assert code == 2 and "cameras=40" in capsys.readouterr().err
    code = main(["evaluate", "--allocator", str(tmp_path), "--root", str(tmp_path), "--quiet"])
    assert code == 2 and "policy.json" in capsys.readouterr().err
    # State counts are checked by setting name, and named as the option was typed.
    for argv, message in ((["evaluate", "--allocator", str(tmp_path), "--states", "1"],
                           "--states 1: need 2 to 1,000,000 states"),
                          (["train-allocator", "--hpm", str(HPM_FIXTURE), "--eval-states", "0"],
                           "--eval-states 0: need 2 to 1,000,000 states")):
        assert main([*argv, "--root", str(tmp_path), "--quiet"]) == 2
        assert message in capsys.readouterr().err, argv
    assert not (tmp_path / "checkpoints").exists() and not (tmp_path / "reports").exists()


@pytest.mark.slow
def test_default_training_reaches_99_percent_of_the_oracle(team, tmp_path):
    from allocator.evaluate import evaluate_methods
    from allocator.policy import load_policy
    from allocator.train import TrainConfig, save_training, train

    config = TrainConfig.for_team()
    model, curve = train(team, config, show_progress=False)
    save_training(model, curve, team, config, tmp_path)
    policy = load_policy(tmp_path, verify=False)
    document = evaluate_methods(team, config.bounds(), {"ppo": policy.allocate}, states=10_000, seed=0)
    assert document["ppo_ratio_to_oracle"] >= 0.99
    assert document["ppo_beats_random"]


@pytest.mark.slow
def test_two_runs_of_a_seed_write_the_same_bytes(tmp_path):
    """Every file of a train-allocator artifact, its manifest included, is the
    same on a rerun in another process: the SB3 zip leaves out the model's
    clock and the memory addresses of its class listings, the curve CSV its
    seconds; what only that run found (seconds, the HPM's path) is in its run
    record, beside the artifact."""
    import hashlib
    import subprocess
    import sys
    import zipfile

    from allocator.train import CURVE_FILE, SB3_CLOCK_ATTRIBUTES, train_allocator_artifact
    from mocas_tools.artifacts import run_record

    def digests(folder):
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()
                for path in folder.iterdir()}

    first = train_allocator_artifact(HPM_FIXTURE, tiny_config(), tmp_path / "a", eval_states=40,
                                     show_progress=False)
    # Another process: other memory addresses, another clock.
    child = ("import sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]); "
             "from test_allocator import HPM_FIXTURE, tiny_config; "
             "from allocator.train import train_allocator_artifact; "
             "print(train_allocator_artifact(HPM_FIXTURE, tiny_config(), Path(sys.argv[2]), "
             "eval_states=40, show_progress=False))")
    result = subprocess.run([sys.executable, "-c", child, str(Path(__file__).parent),
                             str(tmp_path / "b")], capture_output=True, text=True, check=True)
    second = Path(result.stdout.strip().splitlines()[-1])
    assert second.name == first.name
    assert digests(first) == digests(second)
    assert (first / CURVE_FILE).read_text().splitlines()[0] == "timesteps,ratio_to_oracle"
    with zipfile.ZipFile(first / "ppo.zip") as archive:
        text = archive.read("data").decode()
    assert not set(SB3_CLOCK_ATTRIBUTES) & set(json.loads(text))
    assert " at 0x" not in text
    run = run_record(first)["info"]
    assert [row["timesteps"] for row in run["curve_seconds"]] == [
        int(line.split(",")[0]) for line in (first / CURVE_FILE).read_text().splitlines()[1:]]
    # Each row's seconds are counted from the start of training: they grow row by row,
    # up to the whole training's.
    for key, total in (("wall_s", "train_seconds"), ("cpu_s", "train_cpu_seconds")):
        seconds = [row[key] for row in run["curve_seconds"]]
        assert seconds == sorted(seconds) and seconds[-1] <= run[total] + 0.01, (key, seconds)
    assert run["hpm_source"] == str(HPM_FIXTURE) and run["train_seconds"] > 0


@pytest.mark.slow
def test_the_rewritten_sb3_zip_still_loads(tmp_path, team):
    """The SB3 zip without its class listings is still what stable-baselines3
    loads (our own file, written here: trusted), and the loaded model acts as
    the trained one."""
    import numpy as np
    from stable_baselines3 import PPO

    from allocator.train import save_training, train

    config = tiny_config()
    model, curve = train(team, config, show_progress=False)
    save_training(model, curve, team, config, tmp_path)
    loaded = PPO.load(tmp_path / "ppo.zip", device="cpu")
    observations = np.random.default_rng(0).uniform(
        -1, 1, (32, *model.observation_space.shape)).astype(np.float32)
    assert type(loaded.policy) is type(model.policy)
    assert np.array_equal(loaded.predict(observations, deterministic=True)[0],
                          model.predict(observations, deterministic=True)[0])
