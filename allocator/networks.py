"""The actor networks a policy is exported as, built the same way for training
(inside the stable-baselines3 policy) and for inference (allocator.policy).

- ``mlp``: the whole observation -> hidden layers -> one output per action
  output (SB3's MlpPolicy actor).
- ``per-operator``: one MLP shared by every operator, from that operator's
  observation blocks to its scores for each count it could hold. It is only a
  head for the score codec: P_team' is a sum of per-operator terms, each a
  function of that operator's own state, so one small network learns the term
  from every operator's samples at once and a team of any size uses it.
"""

from __future__ import annotations

from mocas_tools.errors import InputError

# The activations a policy may use, by the name policy.json and TrainConfig give
# them; torch.nn's class of each is `activation_class(name)`.
ACTIVATIONS = ("tanh", "relu")
_ACTIVATION_CLASSES = {"tanh": "Tanh", "relu": "ReLU"}
ACTORS = ("mlp", "per-operator")


def activation_class(name: str):
    """torch.nn's module class of a named activation (SB3 takes the class)."""
    import torch.nn as nn

    if name not in ACTIVATIONS:
        raise InputError(f"activation={name!r}: choose one of {', '.join(ACTIVATIONS)}")
    return getattr(nn, _ACTIVATION_CLASSES[name])


def activation_name(module_class) -> str:
    """The name of an activation given as torch.nn's class (as SB3 holds it)."""
    return next(name for name, class_name in _ACTIVATION_CLASSES.items()
                if module_class.__name__ == class_name)


def build_network(observation_size: int, hidden_sizes: list[int], action_count: int,
                  activation: str):
    """An MLP as nn.Sequential: Linear/activation pairs, then the output layer."""
    import torch.nn as nn

    layers: list[nn.Module] = []
    width = observation_size
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), activation_class(activation)()]
        width = hidden
    layers.append(nn.Linear(width, action_count))
    return nn.Sequential(*layers)


def operator_network(operators: int, blocks: int, hidden_sizes: list[int], outputs_per_operator: int,
                     activation: str):
    """The per-operator actor: observations (..., blocks * operators), laid out
    block by block as ObservationScaling.observe writes them, -> (..., operators
    * outputs_per_operator), operator by operator."""
    import torch.nn as nn

    class OperatorNetwork(nn.Module):
        def __init__(self):
            super().__init__()
            self.operators, self.blocks = operators, blocks
            self.shared = build_network(blocks, hidden_sizes, outputs_per_operator, activation)

        def forward(self, observation):
            per_operator = observation.reshape(*observation.shape[:-1], self.blocks, self.operators)
            return self.shared(per_operator.transpose(-1, -2)).flatten(-2)

    return OperatorNetwork()


def build_actor(kind: str, observation_size: int, hidden_sizes: list[int], outputs: int,
                activation: str, operators: int, blocks: int):
    """The actor of kind `kind` ("mlp" or "per-operator") with `outputs` outputs in all."""
    if kind == "mlp":
        return build_network(observation_size, hidden_sizes, outputs, activation)
    if kind == "per-operator":
        if outputs % operators or observation_size != blocks * operators:
            raise InputError(f"per-operator actor: {outputs} outputs and {observation_size} inputs do "
                             f"not split over {operators} operators of {blocks} blocks")
        return operator_network(operators, blocks, hidden_sizes, outputs // operators, activation)
    raise InputError(f"actor={kind!r}: choose one of {', '.join(ACTORS)}")
