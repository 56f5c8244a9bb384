"""The model zoo's allocator kind (`ALLOCATOR_KIND`): a train-allocator
artifact's policy.json + policy.pt (allocator.policy), with the setting and
HPM it was trained on and its eval.json metrics. The registry is
`mocas_tools.zoo`; nothing here imports husformer."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from allocator.policy import POLICY_CONFIG, POLICY_WEIGHTS, TRAIN_STAGE, ZOO_KIND, load_policy
from allocator.team import HPM_FILE
from mocas_tools import zoo
from mocas_tools.errors import InputError


def add_policy(name: str, allocator_artifact_folder: Path | str, *,
               root: Path | str | None = None, description: str = "",
               licence: str | None = None, overwrite: bool = False) -> dict[str, Any]:
    """Register a train-allocator artifact's policy (verified, and loaded once
    to prove it works) as a zoo model of kind "allocator" (`policy_card` says
    what it records)."""
    return zoo.add_artifact(name, ZOO_KIND, allocator_artifact_folder, root=root,
                            description=description, licence=licence, overwrite=overwrite)


def _eval_metrics(evaluation: Mapping[str, Any], learned: str) -> dict[str, Any]:
    from allocator.evaluate import p_against

    methods = evaluation["methods"]
    return {
        "algorithm": learned,
        f"{learned}_ratio_to_oracle": float(evaluation[f"{learned}_ratio_to_oracle"]),
        f"p_{learned}_vs_random": p_against(evaluation, learned),
        f"{learned}_beats_random": bool(evaluation[f"{learned}_beats_random"]),
        "states": int(evaluation["states"]), "eval_seed": int(evaluation["seed"]),
        "p_team_mean": {method: float(values["mean"]) for method, values in methods.items()},
        "ratio_to_oracle": {method: values["ratio_to_oracle"]
                            for method, values in methods.items()},
    }


def policy_card(folder: Path, manifest: Mapping[str, Any], cache: dict, scratch: Path) -> zoo.Card:
    """The card of a train-allocator artifact: its eval.json metrics (the
    learned method's ratio to the oracle and Bonferroni p against random,
    keyed by its algorithm: ppo_ratio_to_oracle, p_ppo_vs_random for PPO), the
    setting and HPM it was trained on, and, when the HPM's artifacts are in
    the same root, the data that HPM was fitted to."""
    from mocas_tools.artifacts import listed_path

    policy = load_policy(folder)
    learned = policy.algorithm
    metrics = zoo.recorded(folder, "eval.json", lambda: _eval_metrics(
        json.loads(listed_path(manifest, "eval.json").read_text()), learned))
    params = manifest["params"]
    hpm_fingerprint = manifest.get("inputs", {}).get("hpm")
    recorded = policy.config.get("hpm_fingerprint")
    if recorded is not None and recorded != hpm_fingerprint:
        raise InputError(f"{folder}: policy.json was trained on HPM {recorded}, but the "
                         f"artifact's manifest names HPM {hpm_fingerprint}")
    # Where the HPM came from, when its artifacts are in the same root (a
    # hand-written hpm.json has none); a present but corrupt one is an error.
    hpm = zoo.input_manifest(folder, "hpm", "fit-hpm", required=False, cache=cache)
    # allocator.train copies the HPM it trained on beside the policy.
    if hpm is not None and HPM_FILE in manifest["files"] and HPM_FILE in hpm["files"]:
        if manifest["files"][HPM_FILE]["sha256"] != hpm["files"][HPM_FILE]["sha256"]:
            raise InputError(f"{folder}: its hpm.json is not the hpm.json of the fit-hpm artifact "
                             f"{hpm['path']} (fingerprint {hpm_fingerprint}) it names")
    dataset = (zoo.input_manifest(hpm["path"], "dataset", "prepare", required=False,
                                  cache=cache) if hpm else None)
    setting = {key: params[key] for key in ("operators", "cameras", "min_cameras", "max_cameras")
               if key in params}
    trained_on = {"setting": setting, "hpm_fingerprint": hpm_fingerprint,
                  "timesteps": params.get("timesteps"), "n_envs": params.get("n_envs"),
                  f"{learned}_seed": params.get("seed"), "reward": params.get("reward")}
    if dataset is None:
        trained_on["data"] = "an hpm.json whose artifacts are not beside this allocator"
    return zoo.Card(
        files={"config": folder / POLICY_CONFIG, "weights": folder / POLICY_WEIGHTS},
        metrics=metrics, trained_on=trained_on,
        origin=zoo.data_origin(dataset, cache) if dataset is not None else None,
        description=(f"{learned.upper()} allocator, {setting.get('operators')} operators, "
                     f"{setting.get('cameras')} cameras ({setting.get('min_cameras')}.."
                     f"{setting.get('max_cameras')} each)"))


def _check(name: str, files: Mapping[str, Path], root: Path | str | None) -> str:
    policy = load_policy(name, zoo_root=root)
    return (f"{name}: policy loads ({policy.operators} operators, "
            f"{policy.bounds.cameras} cameras)")


def _headline(metrics: Mapping[str, Any]) -> str:
    learned = metrics.get("algorithm", "ppo")
    p_value = metrics.get(f"p_{learned}_vs_random")
    return (f"{learned}/oracle={metrics[f'{learned}_ratio_to_oracle']:.4f},p_vs_random="
            f"{'n/a' if p_value is None else format(p_value, '.2g')}")


ALLOCATOR_KIND = zoo.Kind(name=ZOO_KIND, stage=TRAIN_STAGE, roles=("config", "weights"),
                          people="an HPM fitted to recordings of people", card=policy_card,
                          check=_check, headline=_headline)
