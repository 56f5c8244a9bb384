"""Pickle-free policy inference: `load_policy(path).allocate(objective, subjective, current)`.

A trained allocator is stored as `policy.json` (the network's shape, the
observation scaling and the allocation bounds) and `policy.pt` (a plain torch
state_dict, loaded with weights_only=True) of the actor network exported from
the stable-baselines3 model. Inference rebuilds the MLP from the config, so it
needs neither the SB3 zip nor anything unpickled.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from allocator.allocations import AllocationBounds
from allocator.env import ObservationScaling
from mocas_tools.errors import InputError

POLICY_CONFIG = "policy.json"
POLICY_WEIGHTS = "policy.pt"
POLICY_FORMAT = "awac-allocator-policy"
POLICY_FORMAT_VERSION = 1
TRAIN_STAGE = "train-allocator"
ACTIVATIONS = ("tanh", "relu")


def build_network(observation_size: int, hidden_sizes: list[int], action_count: int,
                  activation: str):
    """The actor as nn.Sequential: Linear/activation pairs, then the logits layer."""
    import torch.nn as nn

    if activation not in ACTIVATIONS:
        raise InputError(f"activation={activation!r}: choose one of {', '.join(ACTIVATIONS)}")
    layers: list[nn.Module] = []
    width = observation_size
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), nn.Tanh() if activation == "tanh" else nn.ReLU()]
        width = hidden
    layers.append(nn.Linear(width, action_count))
    return nn.Sequential(*layers)


def export_sb3_policy(model, folder: Path, config: dict[str, Any]) -> None:
    """Write the SB3 PPO actor (MlpPolicy, Discrete actions) as policy.pt + policy.json."""
    import torch
    import torch.nn as nn

    actor_layers = [layer for layer in model.policy.mlp_extractor.policy_net
                    if isinstance(layer, nn.Linear)] + [model.policy.action_net]
    network = build_network(config["observation_size"], config["hidden_sizes"],
                            config["action_count"], config["activation"])
    targets = [layer for layer in network if isinstance(layer, nn.Linear)]
    if len(targets) != len(actor_layers):
        raise ValueError("the SB3 actor does not match hidden_sizes in the policy config")
    with torch.no_grad():
        for target, source in zip(targets, actor_layers):
            target.weight.copy_(source.weight)
            target.bias.copy_(source.bias)
    torch.save(network.state_dict(), folder / POLICY_WEIGHTS)
    document = {"format": POLICY_FORMAT, "format_version": POLICY_FORMAT_VERSION, **config}
    (folder / POLICY_CONFIG).write_text(json.dumps(document, indent=2) + "\n")


class AllocatorPolicy:
    """A trained allocator: maps operators' CWL and current cameras to the next
    cameras per operator (the highest-probability feasible allocation)."""

    def __init__(self, config: dict[str, Any], state_dict: dict[str, Any]):
        import torch

        self.config = config
        try:
            self.bounds = AllocationBounds(int(config["operators"]), int(config["cameras"]),
                                           int(config["min_cameras"]), int(config["max_cameras"]))
            self.scaling = ObservationScaling.from_dict(config["scaling"])
            self.network = build_network(int(config["observation_size"]),
                                         [int(width) for width in config["hidden_sizes"]],
                                         int(config["action_count"]), str(config["activation"]))
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"policy config is incomplete or malformed ({type(err).__name__}: {err})") from err
        self.allocations = self.bounds.enumerate(limit=max(int(config["action_count"]), 1))
        if len(self.allocations) != int(config["action_count"]):
            raise InputError(f"policy config: action_count {config['action_count']} does not match "
                             f"the {len(self.allocations)} feasible allocations of its bounds")
        try:
            self.network.load_state_dict(state_dict)
        except (RuntimeError, KeyError) as err:
            raise InputError(f"policy weights do not fit the network in the config ({err})") from err
        self.network.eval()
        self._torch = torch

    @property
    def operators(self) -> int:
        return self.bounds.operators

    def action_index(self, observation: np.ndarray) -> np.ndarray:
        with self._torch.no_grad():
            logits = self.network(self._torch.as_tensor(np.asarray(observation, dtype=np.float32)))
        return logits.argmax(dim=-1).numpy()

    def allocate(self, objective, subjective, current) -> np.ndarray:
        """Cameras per operator next, shape (operators,) for one team or
        (batch, operators) for a batch of teams."""
        objective_cwl = np.asarray(objective, dtype=np.float64)
        subjective_cwl = np.asarray(subjective, dtype=np.float64)
        cameras = np.asarray(current)
        for name, values in (("objective", objective_cwl), ("subjective", subjective_cwl),
                             ("current", cameras)):
            if values.ndim not in (1, 2) or values.shape[-1] != self.operators:
                raise InputError(f"{name}: expected shape ({self.operators},) or (batch, "
                                 f"{self.operators}), got {values.shape}")
            if not np.all(np.isfinite(values)):
                raise InputError(f"{name}: contains non-finite values")
        if not (objective_cwl.shape == subjective_cwl.shape == cameras.shape):
            raise InputError(f"objective {objective_cwl.shape}, subjective {subjective_cwl.shape} and "
                             f"current {cameras.shape} must have the same shape")
        if np.any(cameras.astype(np.int64) != cameras) or not np.all(self.bounds.is_feasible(cameras)):
            raise InputError(f"current={cameras.tolist()}: not a feasible allocation of "
                             f"{self.bounds.cameras} cameras, {self.bounds.min_cameras}.."
                             f"{self.bounds.max_cameras} per operator")
        observation = self.scaling.observe(objective_cwl, subjective_cwl, cameras)
        return self.allocations[self.action_index(observation)].copy()


def load_policy(name_or_path: str | Path) -> AllocatorPolicy:
    """Load a policy from a train-allocator artifact folder (verified) or a folder
    holding policy.json + policy.pt. Names in the model zoo are not served yet."""
    import torch

    folder = Path(name_or_path)
    if not folder.is_dir():
        raise InputError(f"{name_or_path}: no such allocator folder (model-zoo names are not "
                         "supported yet; pass a train-allocator artifact path)")
    if (folder / "manifest.json").is_file():
        from mocas_tools.artifacts import verify
        verify(folder, TRAIN_STAGE)
    config_path, weights_path = folder / POLICY_CONFIG, folder / POLICY_WEIGHTS
    for required in (config_path, weights_path):
        if not required.is_file():
            raise InputError(f"{folder}: missing {required.name}")
    try:
        config = json.loads(config_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"{config_path}: unreadable policy config ({err})") from err
    if not isinstance(config, dict) or config.get("format") != POLICY_FORMAT:
        raise InputError(f"{config_path}: not an awac allocator policy config")
    if config.get("format_version") != POLICY_FORMAT_VERSION:
        raise InputError(f"{config_path}: format_version {config.get('format_version')} is not "
                         f"supported (expected {POLICY_FORMAT_VERSION})")
    try:
        state_dict = torch.load(weights_path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for a corrupt or hostile file
        raise InputError(f"{weights_path}: not a loadable weights-only state_dict ({err})") from err
    try:
        return AllocatorPolicy(config, state_dict)
    except InputError as err:
        raise InputError(f"{folder}: {err}") from err
