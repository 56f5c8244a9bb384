"""The stable-baselines3 policy for the score codec (allocator.codec.ScoreCodec).

The actor's last layer outputs a score s[i, j] for operator i holding
min + j cameras, and the policy is the distribution over the feasible
allocations a with P(a) proportional to exp(sum_i s[i, a_i]): a categorical
over every allocation, as the index codec's, whose logits are sums of
per-operator terms, the shape P_team' itself has. Its normaliser, sampling and
log-probability are the knapsack programme with log-sum-exp in place of max
(O(n W counts) per state, however many allocations there are), and its mode,
the deterministic action, is the knapsack maximum itself. SB3's own choice for
a Box action, a Gaussian over the n * counts scores, explores by perturbing
every score independently; docs/allocator.md compares the two.

Actions are the codec's canonical ones (1 at each operator's count, -1
elsewhere), so the environment decodes exactly the allocation drawn.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import torch as th
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

from allocator.allocations import AllocationBounds
from allocator.baselines import knapsack_oracle
from allocator.env import ObservationScaling
from allocator.networks import activation_name, build_actor

# Stands for log(0) in the programme: finite, so no inf - inf or 0 * inf turns
# a gradient into NaN, and exp() of it is exactly 0 in float32. A sum of a few
# of them stays far below any reachable total.
LOG_ZERO = -1e9


class AllocationDistribution(Distribution):
    """P(a) = exp(sum_i s[i, a_i]) / Z over the feasible allocations of `bounds`."""

    def __init__(self, bounds: AllocationBounds):
        super().__init__()
        self.bounds = bounds
        self.counts = th.arange(bounds.min_cameras, bounds.max_cameras + 1)

    def proba_distribution_net(self, latent_dim: int) -> nn.Module:
        return nn.Linear(latent_dim, self.bounds.operators * self.bounds.choices_per_operator)

    def _windows(self, prefix: th.Tensor) -> th.Tensor:
        """(batch, W + 1) -> (batch, W + 1, counts): at total c, the prefix at
        c - max .. c - min, i.e. for counts max .. min (log 0 below total 0)."""
        padding = th.full((prefix.shape[0], self.bounds.max_cameras), LOG_ZERO, dtype=prefix.dtype)
        padded = th.cat([padding, prefix], dim=1)
        return padded.unfold(1, self.bounds.choices_per_operator, 1)[:, :self.bounds.cameras + 1]

    def proba_distribution(self, scores: th.Tensor) -> AllocationDistribution:
        self.scores = scores.reshape(-1, self.bounds.operators, self.bounds.choices_per_operator)
        # Counts from max down to min, the order _windows lines the prefix up in.
        self._reversed_scores = self.scores.flip(-1)
        prefix = th.full((self.scores.shape[0], self.bounds.cameras + 1), LOG_ZERO,
                         dtype=self.scores.dtype)
        prefix[:, 0] = 0.0
        # prefixes[i][b, c]: log of the summed exp(score) of operators 0..i-1 holding c in total
        self.prefixes = [prefix]
        for operator in range(self.bounds.operators):
            prefix = th.logsumexp(self._windows(prefix) + self._reversed_scores[:, operator, None, :],
                                  dim=-1)
            self.prefixes.append(prefix)
        self.log_partition = prefix[:, self.bounds.cameras]
        return self

    def _held(self, actions: th.Tensor) -> th.Tensor:
        """Canonical actions -> (batch, operators) count indices."""
        return actions.reshape(-1, self.bounds.operators, self.bounds.choices_per_operator).argmax(dim=-1)

    def _actions(self, held: th.Tensor) -> th.Tensor:
        one_hot = nn.functional.one_hot(held, self.bounds.choices_per_operator).to(self.scores.dtype)
        return (2.0 * one_hot - 1.0).reshape(held.shape[0], -1)

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        held = self._held(actions)
        chosen = self.scores.gather(-1, held[..., None])[..., 0].sum(dim=-1)
        return chosen - self.log_partition

    def entropy(self) -> None:
        # Not needed without an entropy bonus; SB3 then uses -log_prob's mean.
        return None

    def sample(self) -> th.Tensor:
        """Backward sampling: the last operator's count given the total W, then
        each earlier one's given what is left (the forward-filtering,
        backward-sampling of a chain)."""
        batch = self.scores.shape[0]
        rows = th.arange(batch)
        remaining = th.full((batch,), self.bounds.cameras, dtype=th.long)
        held = th.empty((batch, self.bounds.operators), dtype=th.long)
        top = self.bounds.choices_per_operator - 1
        for operator in range(self.bounds.operators - 1, -1, -1):
            logits = (self._windows(self.prefixes[operator].detach())[rows, remaining]
                      + self._reversed_scores[:, operator, :].detach())
            reversed_choice = th.distributions.Categorical(logits=logits).sample()
            held[:, operator] = top - reversed_choice
            remaining = remaining - self.counts[top - reversed_choice]
        return self._actions(held)

    def mode(self) -> th.Tensor:
        """The most probable allocation: the knapsack maximum of the scores."""
        allocation = knapsack_oracle(self.scores.detach().cpu().numpy().astype(np.float64), None,
                                     self.bounds)
        return self._actions(th.as_tensor(allocation - self.bounds.min_cameras))

    def actions_from_params(self, scores: th.Tensor, deterministic: bool = False) -> th.Tensor:
        self.proba_distribution(scores)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, scores: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        actions = self.actions_from_params(scores)
        return actions, self.log_prob(actions)


class ScoreExtractor(nn.Module):
    """SB3's mlp_extractor for the per-operator actor: latent_pi is that
    network's scores themselves; the critic is SB3's MLP on the whole observation."""

    def __init__(self, actor: nn.Module, outputs: int, critic: MlpExtractor):
        super().__init__()
        self.actor, self.critic = actor, critic
        self.latent_dim_pi, self.latent_dim_vf = outputs, critic.latent_dim_vf

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.actor(features)

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.critic.forward_critic(features)


class AllocationScorePolicy(ActorCriticPolicy):
    """SB3's actor-critic with the allocation distribution as its head.
    `allocation_bounds` = (operators, cameras, min_cameras, max_cameras);
    `actor` = "mlp" (SB3's MLP and a linear score layer) or "per-operator"
    (allocator.networks); `blocks` = observation blocks per operator."""

    def __init__(self, *args, allocation_bounds: tuple[int, int, int, int], actor: str = "mlp",
                 blocks: int = len(ObservationScaling.BLOCKS), **kwargs):
        self.allocation_bounds = tuple(int(value) for value in allocation_bounds)
        self.actor_kind, self.blocks = actor, int(blocks)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "allocation_bounds": self.allocation_bounds,
                "actor": self.actor_kind, "blocks": self.blocks}

    def _build_mlp_extractor(self) -> None:
        if self.actor_kind != "per-operator":
            return super()._build_mlp_extractor()
        bounds = AllocationBounds(*self.allocation_bounds)
        outputs = bounds.operators * bounds.choices_per_operator
        hidden = self.net_arch["pi"] if isinstance(self.net_arch, dict) else list(self.net_arch)
        critic_arch = self.net_arch["vf"] if isinstance(self.net_arch, dict) else list(self.net_arch)
        activation = activation_name(self.activation_fn)
        actor = build_actor("per-operator", self.features_dim, hidden, outputs, activation,
                            bounds.operators, self.blocks)
        critic = MlpExtractor(self.features_dim, net_arch={"pi": [], "vf": critic_arch},
                              activation_fn=self.activation_fn, device=self.device)
        self.mlp_extractor = ScoreExtractor(actor, outputs, critic)

    def _build(self, lr_schedule) -> None:
        self.action_dist = AllocationDistribution(AllocationBounds(*self.allocation_bounds))
        self._build_mlp_extractor()
        per_operator = isinstance(self.mlp_extractor, ScoreExtractor)
        # The per-operator actor ends in the scores already; another layer would
        # mix operators and undo the sharing.
        self.action_net = (nn.Identity() if per_operator else
                           self.action_dist.proba_distribution_net(self.mlp_extractor.latent_dim_pi))
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            # SB3's gains: small initial scores, so training starts near the
            # uniform distribution over allocations, like the index codec's.
            score_layer = self.mlp_extractor.actor.shared[-1] if per_operator else self.action_net
            for module, gain in {self.features_extractor: np.sqrt(2), self.mlp_extractor: np.sqrt(2),
                                 score_layer: 0.01, self.value_net: 1}.items():
                module.apply(partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Distribution:
        return self.action_dist.proba_distribution(self.action_net(latent_pi))
