"""Pickle-free policy inference: `load_policy(name_or_path).allocate(objective, subjective, current)`;
`allocator.zoo.add_policy` puts a trained policy into the model zoo.

A trained allocator is stored as `policy.json` (the network's shape, the
observation scaling, the allocation bounds and the action codec) and
`policy.pt` (a plain torch state_dict, loaded with weights_only=True) of the
actor network exported from the stable-baselines3 model. Inference rebuilds
the network from the config (allocator.networks) and decodes its output with
the codec (allocator.codec), so it needs neither the SB3 zip nor anything
unpickled.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from allocator.allocations import AllocationBounds
from allocator.codec import codec_from_config
from allocator.env import ObservationScaling
from allocator.networks import build_actor, build_network  # noqa: F401 - build_network re-exported for older callers
from mocas_tools.errors import InputError
from mocas_tools.limits import read_json
from mocas_tools.weights import load_weights

POLICY_CONFIG = "policy.json"
POLICY_WEIGHTS = "policy.pt"
POLICY_FORMAT = "awac-allocator-policy"
# 1: index actions only (top-level action_count), an MLP actor.
# 2: adds "codec" (allocator.codec), "actor" (allocator.networks) and "algorithm".
POLICY_FORMAT_VERSION = 2
READABLE_FORMAT_VERSIONS = (1, 2)
TRAIN_STAGE = "train-allocator"


def export_sb3_policy(model, folder: Path, config: dict[str, Any]) -> None:
    """Write the SB3 actor as policy.pt (a state_dict of the network that
    `build_actor` makes from `config`) + policy.json (`config` and the format)."""
    import torch
    import torch.nn as nn

    network = build_actor(config["actor"], config["observation_size"], config["hidden_sizes"],
                          config["output_size"], config["activation"], config["operators"],
                          len(ObservationScaling.BLOCKS))
    extractor = model.policy.mlp_extractor
    if config["actor"] == "per-operator":
        network.load_state_dict(extractor.actor.state_dict())
    else:
        actor_layers = [layer for layer in extractor.policy_net
                        if isinstance(layer, nn.Linear)] + [model.policy.action_net]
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
    cameras per operator (the deterministic policy's action, decoded by its codec)."""

    def __init__(self, config: dict[str, Any], state_dict: dict[str, Any]):
        import torch

        self.config = config
        try:
            self.bounds = AllocationBounds(int(config["operators"]), int(config["cameras"]),
                                           int(config["min_cameras"]), int(config["max_cameras"]))
            self.scaling = ObservationScaling.from_dict(config["scaling"])
            self.codec = codec_from_config(config, self.bounds)
            actor = (str(config.get("actor", "mlp")), int(config["observation_size"]),
                     [int(width) for width in config["hidden_sizes"]], self.codec.output_size,
                     str(config["activation"]), self.bounds.operators,
                     len(ObservationScaling.BLOCKS))
            # Built first without memory ("meta" tensors): the config's shape must
            # match the weights' before it may allocate anything.
            with torch.device("meta"):
                shape = build_actor(*actor)
            declared = sum(parameter.numel() for parameter in shape.parameters())
            stored = sum(tensor.numel() for tensor in state_dict.values()
                         if isinstance(tensor, torch.Tensor))
            if declared != stored:
                raise InputError(f"policy weights do not fit the network in the config: it "
                                 f"declares a network of {declared} parameters, its weights "
                                 f"hold {stored}")
            self.network = build_actor(*actor)
        except InputError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, OverflowError) as err:
            raise InputError(f"policy config is incomplete or malformed ({type(err).__name__}: {err})") from err
        try:
            self.network.load_state_dict(state_dict)
        except (RuntimeError, KeyError) as err:
            raise InputError(f"policy weights do not fit the network in the config ({err})") from err
        self.network.eval()
        self._torch = torch

    def fingerprint(self) -> str:
        """A hash of the config and weights: identifies the policy wherever it
        was loaded from (an artifact folder or the zoo)."""
        import hashlib
        import json

        digest = hashlib.sha256(json.dumps(self.config, sort_keys=True).encode())
        for key, tensor in sorted(self.network.state_dict().items()):
            digest.update(key.encode())
            digest.update(tensor.detach().contiguous().numpy().tobytes())
        return digest.hexdigest()[:12]

    @property
    def operators(self) -> int:
        return self.bounds.operators

    @property
    def algorithm(self) -> str:
        """The training algorithm, the name evaluations give this policy (format
        version 1 policies were all PPO)."""
        return str(self.config.get("algorithm", "ppo"))

    @property
    def allocations(self) -> np.ndarray:
        """Every feasible allocation of the policy's bounds (for small teams)."""
        return self.bounds.enumerate()

    def actions(self, observation: np.ndarray) -> np.ndarray:
        """The deterministic policy's actions (in its codec) for observations."""
        with self._torch.no_grad():
            outputs = self.network(self._torch.as_tensor(np.asarray(observation, dtype=np.float32)))
        return self.codec.greedy_action(outputs.numpy())

    def ignores(self, source: str) -> bool:
        """Whether the policy's observation of a source ('objective' or 'subjective') is
        constant: its HPM had no such source (fit-hpm --beta 0 or --alpha 0)."""
        low, high = getattr(self.scaling, f"{source}_range")
        return low == high and getattr(self.scaling, f"{source}_per_camera") == 0

    def allocate(self, objective, subjective, current) -> np.ndarray:
        """Cameras per operator next, shape (operators,) for one team or
        (batch, operators) for a batch of teams. A source the policy ignores
        (`ignores`) may be None."""
        cameras = np.asarray(current)
        given = {}
        for name, values in (("objective", objective), ("subjective", subjective)):
            if values is None and not self.ignores(name):
                raise InputError(f"{name}: None, but this policy's HPM has that source; give "
                                 f"each operator's {name} CWL")
            given[name] = (np.zeros(np.shape(cameras)) if values is None
                           else np.asarray(values, dtype=np.float64))
        objective_cwl, subjective_cwl = given["objective"], given["subjective"]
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
        return self.codec.to_allocation(self.actions(observation))


ZOO_KIND = "allocator"


def load_policy(name_or_path: str | Path, zoo_root: Path | str | None = None,
                verify: bool = True) -> AllocatorPolicy:
    """Load a policy from a train-allocator artifact folder (verified), a folder
    holding policy.json + policy.pt, or a model-zoo name of kind "allocator"
    (its files' sha256 checked against the registry). ``zoo_root``: look names
    up in this zoo folder (default: $AWAC_ZOO_DIR, else the installed zoo).

    Files inside an artifact are checked against its manifest; a folder in no
    artifact loads only with ``verify=False``. A string that is both a zoo
    name and a folder here is refused (mocas_tools.zoo.resolve_name_or_path)."""
    from mocas_tools import zoo
    from mocas_tools.artifacts import MANIFEST, verify_file
    from mocas_tools.artifacts import verify as verify_artifact

    kind, target = zoo.resolve_name_or_path(name_or_path, root=zoo_root)
    if kind == "path" and Path(target).is_dir():
        folder = Path(target)
        config_path, weights_path = folder / POLICY_CONFIG, folder / POLICY_WEIGHTS
        if (folder / MANIFEST).is_file():
            verify_artifact(folder, TRAIN_STAGE)
        else:
            for required in (config_path, weights_path):
                if required.is_file():
                    verify_file(required, required=verify)
        source = str(folder)
    elif kind == "zoo":
        files = zoo.fetch(str(name_or_path), kind=ZOO_KIND, root=zoo_root)
        config_path, weights_path = files["config"], files["weights"]
        source = f"zoo model {name_or_path!r}"
    else:
        known = ", ".join(zoo.model_names(kind=ZOO_KIND, root=zoo_root)) or "none"
        raise InputError(f"{name_or_path}: no such allocator folder or zoo allocator name "
                         f"(zoo allocators: {known})")
    return _load_files(config_path, weights_path, source)


def _load_files(config_path: Path, weights_path: Path, source: str) -> AllocatorPolicy:
    for required in (config_path, weights_path):
        if not required.is_file():
            raise InputError(f"{source}: missing {required.name}")
    config = read_json(config_path, "the policy config")
    if not isinstance(config, dict) or config.get("format") != POLICY_FORMAT:
        raise InputError(f"{config_path}: not an awac allocator policy config")
    if config.get("format_version") not in READABLE_FORMAT_VERSIONS:
        raise InputError(f"{config_path}: format_version {config.get('format_version')} is not "
                         f"supported (this awac reads {', '.join(map(str, READABLE_FORMAT_VERSIONS))})")
    state_dict = load_weights(weights_path, "weights-only state_dict")
    if not isinstance(state_dict, dict):
        raise InputError(f"{weights_path}: not a state_dict (a {type(state_dict).__name__})")
    try:
        return AllocatorPolicy(config, state_dict)
    except InputError as err:
        raise InputError(f"{source}: {err}") from err

