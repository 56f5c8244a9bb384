"""Action codecs, the allocation distribution of the score codec, policy.json
format versions (the shipped zoo policy among them), the method registry and
train-allocator's configuration. Fixture: tests/data/hpm_fixture.json."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from allocator.allocations import AllocationBounds
from allocator.baselines import brute_force_oracle
from allocator.codec import IndexCodec, ScoreCodec, make_codec
from allocator.team import allocation_value, load_team_model
from mocas_tools.errors import InputError

HPM_FIXTURE = Path(__file__).parent / "data" / "hpm_fixture.json"
ZOO_POLICY = "synthetic-default-allocator"


@pytest.fixture(scope="module")
def team():
    return load_team_model(HPM_FIXTURE)


def random_bounds(rng: np.random.Generator) -> AllocationBounds:
    operators = int(rng.integers(1, 7))
    low = int(rng.integers(0, 4))
    high = low + int(rng.integers(0, 5))
    return AllocationBounds(operators, int(rng.integers(operators * low, operators * high + 1)), low, high)


# --- codecs ---------------------------------------------------------------------------

@pytest.mark.slow
def test_codecs_round_trip_and_never_decode_an_infeasible_allocation():
    """Property-style over random bounds: every action of either codec's space
    decodes to a feasible allocation, and allocation -> action -> allocation
    is the identity."""
    rng = np.random.default_rng(11)
    for _ in range(60):
        bounds = random_bounds(rng)
        allocations = bounds.sample(rng, size=200)

        index = IndexCodec(bounds)
        every = np.arange(index.action_space.n)
        assert bounds.is_feasible(index.to_allocation(every)).all()
        np.testing.assert_array_equal(index.to_action(index.to_allocation(every)), every)
        np.testing.assert_array_equal(index.to_allocation(index.to_action(allocations)), allocations)
        assert index.output_size == bounds.count() == index.action_space.n

        scores = ScoreCodec(bounds)
        canonical = scores.to_action(allocations)
        assert all(scores.action_space.contains(action) for action in canonical[:20])
        np.testing.assert_array_equal(scores.to_allocation(canonical), allocations)
        # Arbitrary points of the space, large values and ties decode feasibly too,
        # and to an allocation of the highest total score.
        shape = (100, scores.output_size)
        for actions in (rng.uniform(-1, 1, shape), rng.normal(0, 100, shape), np.zeros(shape),
                        rng.integers(-1, 2, shape).astype(float)):
            decoded = scores.to_allocation(actions)
            assert bounds.is_feasible(decoded).all()
            table = actions.reshape(-1, *scores.score_shape)
            np.testing.assert_allclose(allocation_value(table, decoded, bounds),
                                       allocation_value(table, brute_force_oracle(table, None, bounds),
                                                        bounds), atol=1e-9)


def test_score_codec_scales_to_eight_operators_and_forty_cameras():
    bounds = AllocationBounds(8, 40, 1, 10)  # 4.3 million allocations
    codec = make_codec("scores", bounds)
    rng = np.random.default_rng(3)
    assert codec.action_space.shape == (80,)
    assert bounds.is_feasible(codec.to_allocation(rng.uniform(-1, 1, (500, 80)))).all()
    allocations = bounds.sample(rng, size=500)
    np.testing.assert_array_equal(codec.to_allocation(codec.to_action(allocations)), allocations)
    with pytest.raises(InputError, match="scores codec"):
        make_codec("index", bounds)


def test_codecs_refuse_what_is_not_an_action():
    bounds = AllocationBounds(2, 6)
    with pytest.raises(ValueError, match="not in"):
        IndexCodec(bounds).to_allocation(5)
    with pytest.raises(ValueError, match="shape"):
        ScoreCodec(bounds).to_allocation(np.zeros(9))
    with pytest.raises(ValueError, match="finite"):
        ScoreCodec(bounds).to_allocation(np.full(10, np.nan))
    for codec in (IndexCodec(bounds), ScoreCodec(bounds)):
        with pytest.raises(ValueError, match="not a feasible"):
            codec.to_action([1, 1])
    with pytest.raises(InputError, match="choose one of"):
        make_codec("knapsack", bounds)


# --- the allocation distribution ---------------------------------------------------------

@pytest.mark.slow
def test_allocation_distribution_is_the_exact_categorical_over_allocations():
    """log P(a) = sum_i s[i, a_i] - log sum over every feasible allocation, its
    samples follow it, and its mode is the best-scoring allocation."""
    import torch

    from allocator.score_policy import AllocationDistribution

    bounds = AllocationBounds(3, 7, 1, 4)
    codec = ScoreCodec(bounds)
    allocations = bounds.enumerate()
    torch.manual_seed(0)
    scores = torch.randn(1, codec.output_size, dtype=torch.float64, requires_grad=True)
    # The same state once per allocation, as SB3 pairs states and actions.
    distribution = AllocationDistribution(bounds).proba_distribution(scores.expand(len(allocations), -1))
    table = scores.detach().numpy().reshape(*codec.score_shape)
    totals = np.array([table[np.arange(3), row - 1].sum() for row in allocations])
    expected = totals - np.log(np.exp(totals).sum())
    actions = torch.as_tensor(codec.to_action(allocations), dtype=torch.float64)
    log_prob = distribution.log_prob(actions)
    np.testing.assert_allclose(log_prob.detach().numpy(), expected, atol=1e-10)
    log_prob.sum().backward()
    assert torch.isfinite(scores.grad).all()

    distribution.proba_distribution(scores.detach().expand(30_000, -1))
    drawn = codec.to_allocation(distribution.sample().numpy())
    assert bounds.is_feasible(drawn).all()
    counts = np.array([np.all(drawn == row, axis=1).sum() for row in allocations])
    probabilities = np.exp(expected)
    chi_square = np.sum((counts - 30_000 * probabilities) ** 2 / (30_000 * probabilities))
    assert chi_square < 40  # 11 degrees of freedom; far beyond the 0.9999 quantile
    mode = codec.to_allocation(distribution.mode()[:1].numpy())
    np.testing.assert_array_equal(mode[0], allocations[totals.argmax()])


def test_allocation_distribution_samples_feasibly_at_scale():
    import torch

    from allocator.score_policy import AllocationDistribution

    bounds = AllocationBounds(8, 40, 1, 10)
    torch.manual_seed(1)
    distribution = AllocationDistribution(bounds).proba_distribution(torch.randn(256, 80) * 3)
    drawn = ScoreCodec(bounds).to_allocation(distribution.sample().numpy())
    assert bounds.is_feasible(drawn).all()
    assert len({tuple(row) for row in drawn}) > 200  # spread over the 4.3 million, not stuck


# --- policy.json format versions -----------------------------------------------------------

def _v1_allocate(config: dict, weights, objective, subjective, current) -> np.ndarray:
    """Inference as format version 1 defined it: the MLP's logits, their
    argmax, that row of the enumerated allocations."""
    import torch

    from allocator.env import ObservationScaling
    from allocator.networks import build_network

    network = build_network(config["observation_size"], config["hidden_sizes"], config["action_count"],
                            config["activation"])
    network.load_state_dict(weights)
    observation = ObservationScaling.from_dict(config["scaling"]).observe(objective, subjective, current)
    with torch.no_grad():
        index = network(torch.as_tensor(observation)).argmax(dim=-1).numpy()
    bounds = AllocationBounds(config["operators"], config["cameras"], config["min_cameras"],
                              config["max_cameras"])
    return bounds.enumerate()[index]


def test_the_shipped_zoo_policy_loads_and_allocates_as_before():
    import torch

    from allocator import load_policy
    from mocas_tools import zoo

    files = zoo.fetch(ZOO_POLICY, kind="allocator")
    config = json.loads(files["config"].read_text())
    assert config["format_version"] == 1 and "codec" not in config
    policy = load_policy(ZOO_POLICY)
    assert policy.codec.name == "index" and policy.algorithm == "ppo"
    rng = np.random.default_rng(0)
    objective, subjective = rng.uniform(-1, 3, (500, 2)), rng.uniform(-3, 3, (500, 2))
    current = policy.bounds.sample(rng, size=500)
    weights = torch.load(files["weights"], map_location="cpu", weights_only=True)
    np.testing.assert_array_equal(policy.allocate(objective, subjective, current),
                                  _v1_allocate(config, weights, objective, subjective, current))
    # What the version 1 code answered for the documented example (docs/allocator.md).
    assert policy.allocate([1.2, 0.4], [0.5, -1.0], [3, 3]).tolist() == [1, 5]


def test_format_versions_and_codec_checks(team, tmp_path):
    import torch

    from allocator.env import ObservationScaling
    from allocator.networks import build_network
    from allocator.policy import POLICY_FORMAT_VERSION, load_policy

    bounds = AllocationBounds(2, 6)
    scaling = ObservationScaling.for_team(team, bounds)
    v1 = {"format": "awac-allocator-policy", "format_version": 1, "operators": 2, "cameras": 6,
          "min_cameras": 1, "max_cameras": 5, "observation_size": 10, "action_count": 5,
          "scaling": scaling.to_dict(), "hidden_sizes": [8], "activation": "tanh"}
    torch.manual_seed(4)
    weights = build_network(10, [8], 5, "tanh").state_dict()
    torch.save(weights, tmp_path / "policy.pt")

    def write(config):
        (tmp_path / "policy.json").write_text(json.dumps(config))

    write(v1)
    rng = np.random.default_rng(5)
    objective, subjective = rng.uniform(0, 2, (200, 2)), rng.uniform(-2, 2, (200, 2))
    current = bounds.sample(rng, size=200)
    np.testing.assert_array_equal(load_policy(tmp_path, verify=False).allocate(objective, subjective, current),
                                  _v1_allocate(v1, weights, objective, subjective, current))
    write({**v1, "format_version": POLICY_FORMAT_VERSION + 1})
    with pytest.raises(InputError, match="format_version"):
        load_policy(tmp_path, verify=False)
    write({**v1, "action_count": 6})
    with pytest.raises(InputError, match="does not match"):
        load_policy(tmp_path, verify=False)
    write({**v1, "format_version": 2, "codec": {"name": "scores", "score_shape": [2, 5]}})
    with pytest.raises(InputError, match="do not fit"):  # 5 logits are not 10 scores
        load_policy(tmp_path, verify=False)


# --- the method registry -------------------------------------------------------------------

@pytest.mark.slow
def test_registered_methods_share_one_signature_and_a_new_one_is_one_function(team, monkeypatch):
    from allocator import methods
    from allocator.evaluate import evaluate_methods

    assert list(methods.METHODS) == ["random", "fixed", "greedy", "oracle"]
    bounds = AllocationBounds(4, 12)
    states = methods.make_states(team, bounds, 200, seed=2)
    for name, method in methods.METHODS.items():
        chosen = method(states, bounds, np.random.default_rng(0))
        assert chosen.shape == (200, 4) and bounds.is_feasible(chosen).all(), name

    monkeypatch.setitem(methods.METHODS, "stay", lambda states, bounds, rng: states.current.copy())
    document = evaluate_methods(team, bounds, {"a2c": lambda o, s, current: current}, states=200, seed=2)
    assert list(document["methods"]) == ["a2c", "random", "fixed", "greedy", "oracle", "stay"]
    assert document["methods"]["stay"]["mean"] == pytest.approx(document["initial_p_team_mean"])
    assert document["learned_methods"] == ["a2c"] and "a2c_ratio_to_oracle" in document
    pairs = {frozenset((test["a"], test["b"])) for test in document["pairwise_ttests_bonferroni"]}
    assert frozenset(("stay", "oracle")) in pairs and len(pairs) == 15
    with pytest.raises(ValueError, match="already registered"):
        methods.register_method("random")(lambda states, bounds, rng: states.current)
    with pytest.raises(ValueError, match="oracle"):
        evaluate_methods(team, bounds, None, states=50, methods={"fixed": methods.METHODS["fixed"]})
    with pytest.raises(AssertionError, match="infeasible"):
        evaluate_methods(team, bounds, {"ppo": lambda o, s, current: current + 1}, states=50)


def test_summary_lines_show_every_ratio_and_p_against_random(team):
    from allocator.evaluate import evaluate_methods, summary_lines

    bounds = AllocationBounds(2, 6)
    document = evaluate_methods(team, bounds, {"ppo": lambda o, s, current: current}, states=100, seed=1)
    lines = summary_lines(document)
    assert lines[0] == "100 random states, n = 2, W = 6 (1..5 each), 5 allocations"
    assert all(len(line) < 80 for line in lines)
    document.update(operators=8, cameras=40, max_cameras=10, feasible_allocations=4_303_545,
                    states=10_000)
    assert all(len(line) < 80 for line in summary_lines(document))
    for name, values in document["methods"].items():
        assert any(line.split()[:2] == [name, f"{values['ratio_to_oracle']:.4f}"] for line in lines), name
    ppo_line = next(line for line in lines if line.split()[0] == "ppo")
    assert "p vs random" in ppo_line and "p vs" not in next(line for line in lines
                                                            if line.split()[0] == "greedy")


# --- train-allocator's configuration ---------------------------------------------------------

def test_defaults_depend_on_the_team_size_and_bad_combinations_are_refused():
    from allocator.train import TrainConfig, TrainSettings

    small, large = TrainConfig.for_team(), TrainConfig.for_team(8, 40, 1, 10)
    assert (small.operators, large.operators) == (2, 8)
    assert (small.timesteps, large.timesteps) == (100_000, 200_000)
    assert TrainConfig() == small  # the class defaults are the smallest team's
    assert TrainConfig.for_team(8, 40, 1, 10, timesteps=7).timesteps == 7
    assert TrainConfig.for_team(codec="index").actor == "mlp"
    # The stage's settings leave the actor and the steps to the codec and the team size.
    chosen = TrainSettings(operators=8, cameras=40, max_cameras=10, codec="index")
    assert (chosen.actor, chosen.timesteps) == (None, None)
    config = TrainConfig.from_settings(chosen)
    assert (config.actor, config.timesteps, config.operators) == ("mlp", 200_000, 8)
    assert (TrainConfig.for_team(algorithm="a2c").n_steps, TrainConfig.for_team().n_steps) == (16, 256)
    with pytest.raises(InputError, match="needs codec=scores"):
        TrainConfig(codec="index", actor="per-operator")
    with pytest.raises(InputError, match="algorithm 'dqn': expected one of ppo, a2c"):
        TrainConfig(algorithm="dqn")


def test_train_allocator_help_lists_the_choices(capsys):
    from awac.cli import main

    with pytest.raises(SystemExit) as stopped:
        main(["train-allocator", "--help"])
    assert stopped.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for choices in ("{sparse,dense}", "{index,scores}", "{ppo,a2c}", "{mlp,per-operator}"):
        assert choices in text, choices
    assert "(default: by team size)" in text and "(default: None)" not in text
    with pytest.raises(SystemExit) as stopped:
        main(["train-allocator", "--hpm", str(HPM_FIXTURE), "--reward", "shaped"])
    assert stopped.value.code == 2
    assert "invalid choice: 'shaped'" in capsys.readouterr().err


def test_every_feasible_allocation_is_an_index_action():
    """The index codec's order is AllocationBounds.enumerate's, which lists
    exactly the bounded compositions (so policies of format version 1 keep
    their meaning)."""
    bounds = AllocationBounds(3, 8, 1, 4)
    expected = [combo for combo in itertools.product(range(1, 5), repeat=3) if sum(combo) == 8]
    assert [tuple(row) for row in IndexCodec(bounds).allocations] == sorted(expected)
