"""The Husformer network (Wang et al., IEEE TCDS 2024) for any set of modalities.

One class, built from a `HusformerConfig` of plain values that travels with
the weights (see `husformer.export`). The computation is the original's
(docs/husformer.md):

- every modality's window (C channels x T samples) becomes tokens: one token
  per channel embedded from its samples ("channel" mode, the original), or one
  token per patch of `patch_samples` samples holding all channels of that
  patch ("time" mode);
- a bias-free linear projection per modality to `width`;
- one cross-modal encoder per modality: the query is the modality's tokens,
  key/value the concatenation of all modalities' tokens; pre-LayerNorm blocks,
  sinusoidal positions, embeddings scaled by sqrt(width), FFN x4 with ReLU;
- a self-attention encoder over the concatenated cross-modal outputs;
- a learned weighted sum over tokens, a residual two-layer projection and a
  logit per class.

How it is made fast without changing the function (each is exact algebra, not
an approximation; tests compare against a plain implementation):

- Positions are precomputed buffers; nothing is allocated per call besides
  activations.
- Modalities with the same token count keep their weights *stacked* on a
  modality axis, so one batched matmul serves every modality of a group for
  the query, FFN and output maps (5 cross-modal encoders of raw MOCAS: 3
  groups, 2 in time mode).
- Key and value of a cross-modal encoder are the encoder's *input* at every
  layer (as in the original), the same tokens for every modality. Their
  LayerNorm statistics are therefore the same for every layer and modality,
  and keys and values are linear in the normalised tokens. So they are never
  computed (in the original they are the largest tensors: layers x modalities
  x 2 x width features per token): each layer maps its queries into the
  normalised token space (the query map, the key map and both LayerNorm
  affines fold into one W x H*W matrix per modality; the bias of the key
  cancels in the softmax), one bmm scores the queries of every modality,
  group and head against the shared tokens, one softmax and one dropout serve
  them all, one bmm takes the weighted token sums (plus the weights' sum, for
  the value bias), and the value and output maps, folded into one matrix,
  follow (`cross_modal_encoders`). The folded matrices are computed from the
  stored parameters in forward (so the state dict is the original's layout)
  and cached while gradients are off and no parameter changed.
- Dropout draws its masks from 16 random bits per element (`dropout`), a few
  times cheaper on CPU than F.dropout's bernoulli_, which was the largest cost
  of a training step; the attention of the final encoder uses SDPA at
  inference and plain ops in training (SDPA's CPU dropout path is slower).

Differences from the original code, on purpose: a 3-logit classifier (the
original fell back to one output), the embedded key/value tokens and their
embedding-dropout mask are shared by every cross-modal encoder and by key and
value (the original embedded them per encoder and drew separate masks for key
and value of the same tensor; this only changes which units dropout removes
together in training, not the function at inference), dropout rates are
rounded to a multiple of 2**-16 (0.1 -> 0.100006; survivors are scaled by the
realised keep rate, so expectations are exact), positions count
1..L regardless of the input's values (the original's fairseq positions gave
position 0, a zero vector, to a token whose first feature was exactly 0.0), and
per-modality input normalisation lives inside the model as buffers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from husformer.base import InputNormaliser, WindowModel, count_parameters  # noqa: F401
from husformer.configs import HusformerConfig  # noqa: F401

# The shapes the original code feeds Husformer for MOCAS (channels x samples).
# The names are ours; only the shapes matter for parameter counts and speed.
RAW_MOCAS_MODALITIES: tuple[dict[str, Any], ...] = (
    {"name": "eda", "channels": 1, "samples": 6},
    {"name": "bvp", "channels": 1, "samples": 128},
    {"name": "eeg", "channels": 5, "samples": 128},
    {"name": "pow", "channels": 25, "samples": 8},
    {"name": "hr", "channels": 1, "samples": 1},
)

# Dropout masks from 16 random bits per element: torch's CPU bernoulli_ (what
# F.dropout uses) draws each element through a float distribution, the largest
# single cost of a training step (docs/husformer.md, Dropout masks); int64
# words from the same generator, split into int16 and compared with a
# threshold, give the same masks' distribution faster. The drop
# rate is p rounded to a multiple of 2**-16 (0.1 -> 0.100006) and survivors
# are scaled by the inverse of the realised keep rate, so the expectation is
# exact; torch.manual_seed still fixes every mask.
_MASK_LEVELS = 1 << 16


def _keep_mask(shape: torch.Size, p: float, like: Tensor) -> Tensor:
    """A (shape) tensor of 0 and 1/(1-p'), zeros with probability p' ~ p."""
    count = math.prod(shape)
    words = torch.empty((count + 3) // 4, dtype=torch.int64, device=like.device)
    words.random_(-(1 << 63), None)  # the full 64-bit range: every int16 uniform
    bits = words.view(torch.int16)[:count].view(shape)
    # At least one level kept, so that p just below 1 cannot divide by zero.
    dropped_levels = min(round(p * _MASK_LEVELS), _MASK_LEVELS - 1)
    # Converted first, compared in place: bool tensors and bool->float casts
    # take torch's slow scalar path on CPU, int16->float and float >= are
    # vectorised. float32 holds every int16 exactly (bf16/fp16 would round
    # values near the threshold).
    keep = bits.to(torch.float32).ge_(dropped_levels - _MASK_LEVELS // 2)
    keep = keep.mul_(_MASK_LEVELS / (_MASK_LEVELS - dropped_levels))
    return keep if like.dtype == torch.float32 else keep.to(like.dtype)


def dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """Inverted dropout as F.dropout, with the cheaper masks of `_keep_mask`."""
    if not training or p <= 0.0:
        return x
    return x * _keep_mask(x.shape, p, x)


def attention(q: Tensor, k: Tensor, v: Tensor, p: float, training: bool) -> Tensor:
    """softmax(q k^T / sqrt(d)) v with dropout p on the weights in training.

    At inference this is scaled_dot_product_attention (and what ONNX export
    traces). In training SDPA's CPU path with dropout is its math fallback,
    whose NaN-safe softmax adds isneginf/all/where passes over the scores; the
    plain three ops with our dropout are faster here.
    """
    if not training or p <= 0.0:
        return F.scaled_dot_product_attention(q, k, v)
    # The scale goes on q (L x hw per head), smaller than the scores (L x L).
    scores = torch.matmul(q * (1.0 / math.sqrt(q.shape[-1])), k.transpose(-2, -1))
    weights = torch.softmax(scores, dim=-1)
    return torch.matmul(dropout(weights, p, True), v)


def sinusoidal_positions(count: int, width: int) -> Tensor:
    """fairseq/MulT sinusoidal table for positions 1..count: (count, width).

    The original indexes a table built with padding index 0 by positions
    starting at 1, half sines then half cosines, a zero column for odd widths.
    """
    half = width // 2
    step = math.log(10000) / max(half - 1, 1)
    frequencies = torch.exp(torch.arange(half, dtype=torch.float64) * -step)
    angles = torch.arange(1, count + 1, dtype=torch.float64)[:, None] * frequencies[None, :]
    table = torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)
    if width % 2:
        table = torch.cat([table, torch.zeros(count, 1, dtype=torch.float64)], dim=1)
    return table.float()


def _uniform_(tensor: Tensor, fan_in: int) -> Tensor:
    """nn.Linear's default initialisation, for stacked weights."""
    bound = 1.0 / math.sqrt(fan_in)
    return nn.init.uniform_(tensor, -bound, bound)


def _xavier_(tensor: Tensor, fan_in: int, fan_out: int) -> Tensor:
    """Xavier-uniform as the original's in_proj_weight (fans of one matrix)."""
    bound = math.sqrt(6.0 / (fan_in + fan_out))
    return nn.init.uniform_(tensor, -bound, bound)


class ModalityInput(InputNormaliser):
    """Normalise one modality's (B, C, T) window and project it to tokens."""

    def __init__(self, config: HusformerConfig, modality: Mapping[str, Any]) -> None:
        channels, samples = int(modality["channels"]), int(modality["samples"])
        super().__init__(channels)
        self.samples = samples
        self.channel_mode = config.token_mode == "channel"
        self.patch = config.patch_length(modality)
        self.tokens = config.tokens(modality)
        self.padding = self.tokens * self.patch - samples if not self.channel_mode else 0
        # The original's 1x1 Conv1d without bias is this linear map.
        self.projection = nn.Linear(config.token_features(modality), config.width, bias=False)

    def forward(self, window: Tensor) -> Tensor:
        x = self.normalise(window)
        if not self.channel_mode:
            if self.padding:
                x = F.pad(x, (0, self.padding))
            batch = x.shape[0]
            # (B, C, L*p) -> (B, L, C*p): a token holds every channel of one patch.
            x = x.reshape(batch, self.channels, self.tokens, self.patch).transpose(1, 2)
            x = x.reshape(batch, self.tokens, self.channels * self.patch)
        return self.projection(x)


class CrossModalLayer(nn.Module):
    """One pre-LayerNorm cross-modal block for ``modalities`` modalities at
    once: each parameter has a leading modality axis and is stored (in, out),
    so that ``bmm(x, weight)`` is every modality's linear map."""

    def __init__(self, modalities: int, width: int) -> None:
        super().__init__()
        self.attn_norm_weight = nn.Parameter(torch.ones(modalities, width))
        self.attn_norm_bias = nn.Parameter(torch.zeros(modalities, width))
        self.query_weight = nn.Parameter(torch.empty(modalities, width, width))
        self.query_bias = nn.Parameter(torch.zeros(modalities, width))
        self.key_value_weight = nn.Parameter(torch.empty(modalities, width, 2 * width))
        self.key_value_bias = nn.Parameter(torch.zeros(modalities, 2 * width))
        self.out_weight = nn.Parameter(torch.empty(modalities, width, width))
        self.out_bias = nn.Parameter(torch.zeros(modalities, width))
        self.ffn_norm_weight = nn.Parameter(torch.ones(modalities, width))
        self.ffn_norm_bias = nn.Parameter(torch.zeros(modalities, width))
        self.fc1_weight = nn.Parameter(torch.empty(modalities, width, 4 * width))
        self.fc1_bias = nn.Parameter(torch.empty(modalities, 4 * width))
        self.fc2_weight = nn.Parameter(torch.empty(modalities, 4 * width, width))
        self.fc2_bias = nn.Parameter(torch.empty(modalities, width))
        # The original's in_proj is one (3W, W) matrix initialised as a whole.
        for weight in (self.query_weight, self.key_value_weight):
            _xavier_(weight, width, 3 * width)
        _uniform_(self.out_weight, width)
        _uniform_(self.fc1_weight, width)
        _uniform_(self.fc1_bias, width)
        _uniform_(self.fc2_weight, 4 * width)
        _uniform_(self.fc2_bias, 4 * width)


class CrossModalStack(nn.Module):
    """The parameters of the cross-modal encoders of ``modalities``
    modalities with the same token count (stacked on a modality axis), and
    the per-group steps of their computation; `cross_modal_encoders` runs
    every group's layer together."""

    def __init__(self, modalities: int, tokens: int, config: HusformerConfig) -> None:
        super().__init__()
        width, heads = config.width, config.heads
        self.modalities, self.tokens, self.width, self.heads = modalities, tokens, width, heads
        self.scale = math.sqrt(width)
        self.relu_dropout = config.relu_dropout
        self.res_dropout, self.embed_dropout = config.res_dropout, config.embed_dropout
        # Parameters per layer (not one tensor over layers): indexing a
        # layer out of a stacked parameter costs a full-size zero gradient
        # per index in backward.
        self.blocks = nn.ModuleList(CrossModalLayer(modalities, width)
                                    for _ in range(config.layers))
        self.final_norm_weight = nn.Parameter(torch.ones(modalities, width))
        self.final_norm_bias = nn.Parameter(torch.zeros(modalities, width))
        self.register_buffer("query_positions", sinusoidal_positions(tokens, width))

    def embed(self, queries: Tensor) -> Tensor:
        """(M, B, L, W) projected tokens -> (M, B*L, W) scaled, positioned,
        dropped out: the encoder's input."""
        mods, batch, length, width = queries.shape
        x = (queries * self.scale + self.query_positions).reshape(mods, batch * length, width)
        return dropout(x, self.embed_dropout, self.training)

    def folded_maps(self) -> list[tuple[Tensor, Tensor, Tensor]]:
        """Per layer, the attention maps folded from the stored weights
        (`score_queries`, `attend_out`): (score weight (M, W, H*W), score
        bias (M, 1, H*W), output map (M, H*(W+1), W)).

        Computed for all layers at once (a few ops on stacked weights instead
        of a dozen per layer), and kept between calls while gradients are off
        and no parameter has changed (every in-place update, load_state_dict
        included, bumps a tensor's version), so inference pays nothing."""
        blocks = self.blocks
        parameters = [p for block in blocks for p in (
            block.attn_norm_weight, block.attn_norm_bias, block.query_weight, block.query_bias,
            block.key_value_weight, block.key_value_bias, block.out_weight)]
        # The modes change the maps' kind (inference tensors, autocast dtype).
        key = tuple((id(p), p.data_ptr(), p._version) for p in parameters) + (
            torch.is_inference_mode_enabled(), torch.is_autocast_enabled("cpu"),
            torch.is_autocast_enabled("cuda"))
        cached = getattr(self, "_folded_cache", None)
        if not torch.is_grad_enabled() and cached is not None and cached[0] == key:
            return cached[1]
        layers, mods, width, heads = len(blocks), self.modalities, self.width, self.heads
        head_width = width // heads
        score_scale = 1.0 / math.sqrt(head_width)
        gain = torch.stack([block.attn_norm_weight for block in blocks])[..., None]  # (l, M, W, 1)
        shift = torch.stack([block.attn_norm_bias for block in blocks])[..., None, :]
        query_weight = torch.stack([block.query_weight for block in blocks])   # (l, M, W, W)
        query_bias = torch.stack([block.query_bias for block in blocks])[..., None, :]
        kv_weight = torch.stack([block.key_value_weight for block in blocks])  # (l, M, W, 2W)
        kv_bias = torch.stack([block.key_value_bias for block in blocks])[..., None, :]
        out_weight = torch.stack([block.out_weight for block in blocks])
        # score_h(x_i, y_j) = s q_h(x_i) . k_h(y_j) with q = LN_g,b(x) Wq + bq and
        # k = (y_hat g + b) Wk + bk; the terms constant in j cancel in the
        # softmax, so score_h = (LN(x_i) A_h + c_h) . y_hat_j with
        # A_h = s (g Wq_h)(g Wk_h)^T and c_h = s (b Wq_h + bq_h)(g Wk_h)^T.
        folded_query = (gain * query_weight).view(layers, mods, width, heads, head_width)
        folded_query_bias = (shift @ query_weight + query_bias).view(
            layers, mods, heads, head_width)
        folded_key = (gain * kv_weight[..., :width]).view(layers, mods, width, heads, head_width)
        score_weight = torch.einsum("lmahd,lmchd->lmahc", folded_query, folded_key) * score_scale
        score_bias = torch.einsum("lmhd,lmchd->lmhc", folded_query_bias, folded_key) * score_scale
        # A head's output sum_j p_j v_h(y_j), v = (y_hat g + b) Wv + bv, is
        # [sum_j p_j y_hat_j, sum_j p_j] [g Wv_h; b Wv_h + bv_h]; the output
        # map Wo follows, and the two fold into one (H*(W+1), W) matrix.
        value_weight = gain * kv_weight[..., width:]
        value_bias = shift @ kv_weight[..., width:] + kv_bias[..., width:]
        value_map = torch.cat([value_weight, value_bias], dim=-2).view(
            layers, mods, width + 1, heads, head_width)
        out_map = torch.einsum("lmchd,lmhdo->lmhco", value_map,
                               out_weight.view(layers, mods, heads, head_width, width))
        maps = list(zip(score_weight.reshape(layers, mods, width, heads * width).unbind(0),
                        score_bias.reshape(layers, mods, 1, heads * width).unbind(0),
                        out_map.reshape(layers, mods, heads * (width + 1), width).unbind(0)))
        if not torch.is_grad_enabled():
            self._folded_cache = (key, maps)
        return maps

    def score_queries(self, maps: tuple[Tensor, Tensor, Tensor], x: Tensor) -> Tensor:
        """A layer's queries mapped into key-token space: (B, M*L*H, W), rows
        in (modality, token, head) order, whose dot product with an affine-free
        LayerNorm-ed key/value token is the attention score (`folded_maps`)."""
        score_weight, score_bias, _ = maps
        mods, width, heads = self.modalities, self.width, self.heads
        q = torch.baddbmm(score_bias, F.layer_norm(x, (width,)), score_weight)
        batch = x.shape[1] // self.tokens
        return q.view(mods, batch, self.tokens * heads, width).transpose(0, 1).reshape(
            batch, mods * self.tokens * heads, width)

    def attend_out(self, maps: tuple[Tensor, Tensor, Tensor], index: int,
                   mixed: Tensor) -> Tensor:
        """From ``mixed`` (B, M*L*H, W+1): each query row's attention-weighted
        sum of the affine-free key/value tokens and of 1 (the weights' sum,
        not 1 under dropout), to the attention block's output (M, B*L, W)."""
        mods, width, heads = self.modalities, self.width, self.heads
        batch = mixed.shape[0]
        mixed = mixed.view(batch, mods, self.tokens * heads * (width + 1)).transpose(0, 1)
        mixed = mixed.reshape(mods, batch * self.tokens, heads * (width + 1))
        return torch.baddbmm(self.blocks[index].out_bias[:, None], mixed, maps[2])

    def feed_forward(self, index: int, x: Tensor, attended: Tensor) -> Tensor:
        """The residual attention update and the residual FFN of layer ``index``."""
        block, width = self.blocks[index], self.width
        x = x + dropout(attended, self.res_dropout, self.training)
        h = F.layer_norm(x, (width,))
        h = torch.addcmul(block.ffn_norm_bias[:, None], h, block.ffn_norm_weight[:, None])
        h = F.relu(torch.baddbmm(block.fc1_bias[:, None], h, block.fc1_weight))
        h = dropout(h, self.relu_dropout, self.training)
        h = torch.baddbmm(block.fc2_bias[:, None], h, block.fc2_weight)
        return x + dropout(h, self.res_dropout, self.training)

    def finish(self, x: Tensor) -> Tensor:
        """Final LayerNorm; (M, B*L, W) -> (M, B, L, W)."""
        x = F.layer_norm(x, (self.width,))
        x = torch.addcmul(self.final_norm_bias[:, None], x, self.final_norm_weight[:, None])
        return x.view(self.modalities, -1, self.tokens, self.width)


def cross_modal_encoders(stacks: Sequence[CrossModalStack], queries: Sequence[Tensor],
                         key_value_normed: Tensor, attn_dropout: float,
                         training: bool) -> list[Tensor]:
    """Every cross-modal encoder at once.

    ``queries[g]``: (M_g, B, L_g, W) projected tokens of group g;
    ``key_value_normed``: (B, N, W), the embedded (scaled, positioned,
    dropped-out) key/value tokens after a LayerNorm without affine.
    Returns (M_g, B, L_g, W) per group.

    Every modality attends to the same key/value tokens, and keys and values
    are linear in them, so keys and values are never computed: the queries
    are mapped into key-token space (`score_queries`), one bmm per layer gives
    the scores of every modality, group and head against the shared tokens,
    one softmax and one dropout serve them all, one bmm gives the weighted
    token sums, and the value and output maps are applied after
    (`attend_out`). Exact algebra: the original's per-layer, per-modality
    key/value projections of all N tokens are the largest tensors it makes.
    """
    batch, tokens_kv, _ = key_value_normed.shape
    ones = key_value_normed.new_ones(batch, tokens_kv, 1)
    values_and_one = torch.cat([key_value_normed, ones], dim=-1)   # (B, N, W+1)
    keys_t = key_value_normed.transpose(1, 2)                       # (B, W, N), a view
    xs = [stack.embed(q) for stack, q in zip(stacks, queries)]
    rows = [stack.modalities * stack.tokens * stack.heads for stack in stacks]
    maps = [stack.folded_maps() for stack in stacks]
    for index in range(len(stacks[0].blocks)):
        score_rows = [stack.score_queries(m[index], x) for stack, m, x in zip(stacks, maps, xs)]
        score_rows = score_rows[0] if len(score_rows) == 1 else torch.cat(score_rows, dim=1)
        weights = torch.softmax(torch.bmm(score_rows, keys_t), dim=-1)
        weights = dropout(weights, attn_dropout, training)
        mixed = torch.bmm(weights, values_and_one)                   # (B, R, W+1)
        parts = mixed.split(rows, dim=1) if len(rows) > 1 else (mixed,)
        xs = [stack.feed_forward(index, x, stack.attend_out(m[index], index, part))
              for stack, m, x, part in zip(stacks, maps, xs, parts)]
    return [stack.finish(x) for stack, x in zip(stacks, xs)]


class SelfAttentionBlock(nn.Module):
    """One pre-LayerNorm self-attention block of the final encoder."""

    def __init__(self, config: HusformerConfig) -> None:
        super().__init__()
        width = config.width
        self.heads = config.heads
        self.attn_dropout, self.relu_dropout = config.attn_dropout, config.relu_dropout
        self.res_dropout = config.res_dropout
        self.attn_norm = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)
        self.ffn_norm = nn.LayerNorm(width)
        self.fc1 = nn.Linear(width, 4 * width)
        self.fc2 = nn.Linear(4 * width, width)
        nn.init.xavier_uniform_(self.qkv.weight)
        nn.init.zeros_(self.qkv.bias)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor) -> Tensor:
        batch, length, width = x.shape
        heads = self.heads
        qkv = self.qkv(self.attn_norm(x)).view(batch, length, 3, heads, width // heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
        attended = attention(q, k, v, self.attn_dropout, self.training)
        attended = self.out(attended.transpose(1, 2).reshape(batch, length, width))
        x = x + dropout(attended, self.res_dropout, self.training)
        h = F.relu(self.fc1(self.ffn_norm(x)))
        h = self.fc2(dropout(h, self.relu_dropout, self.training))
        return x + dropout(h, self.res_dropout, self.training)


class Husformer(WindowModel):
    """Husformer for the modalities of ``config``.

    ``forward({name: (B, C, T) float tensor}) -> (B, n_classes)`` logits;
    ``forward_features`` gives the (B, width) embedding the head classifies.
    Inputs are raw values: the per-modality, per-channel normalisation set by
    `set_normalisation` is applied inside, so a saved model needs nothing else.
    """

    def __init__(self, config: HusformerConfig) -> None:
        super().__init__(config)
        width = self.width = config.width
        self.scale = math.sqrt(width)
        self.embed_dropout, self.out_dropout = config.embed_dropout, config.out_dropout
        self.inputs = nn.ModuleList(ModalityInput(config, m) for m in config.modalities)
        token_counts = [config.tokens(m) for m in config.modalities]
        # Modalities with equal token counts share a stacked encoder; groups in
        # order of first appearance, so the layout follows the config alone.
        groups: dict[int, list[int]] = {}
        for index, count in enumerate(token_counts):
            groups.setdefault(count, []).append(index)
        self.groups = [members for members in groups.values()]
        self.cross = nn.ModuleList(
            CrossModalStack(len(members), token_counts[members[0]], config)
            for members in self.groups)
        # Where each modality's cross-modal output sits: (group, slot in group).
        self._slots = [next((g, members.index(i)) for g, members in enumerate(self.groups)
                            if i in members) for i in range(len(token_counts))]
        total = sum(token_counts)
        self.register_buffer("key_value_positions", sinusoidal_positions(total, width))
        self.register_buffer("fused_positions", sinusoidal_positions(total, width))
        self.fusion = nn.ModuleList(SelfAttentionBlock(config) for _ in range(config.layers))
        self.fusion_norm = nn.LayerNorm(width)
        # The original pools with a Conv1d(tokens -> 1, kernel 1): a learned
        # weighted sum over tokens plus a bias.
        self.pool_weight = nn.Parameter(torch.empty(total))
        self.pool_bias = nn.Parameter(torch.empty(1))
        _uniform_(self.pool_weight, total)
        _uniform_(self.pool_bias, total)
        self.proj1 = nn.Linear(width, width)
        self.proj2 = nn.Linear(width, width)
        self.head = nn.Linear(width, config.n_classes)

    def normalisers(self) -> list[InputNormaliser]:
        return list(self.inputs)

    # -- forward ----------------------------------------------------------
    def forward_features_tensors(self, *windows: Tensor) -> Tensor:
        """`forward_features` with windows as positional tensors in model order
        (what ONNX export traces)."""
        tokens = [module(window) for module, window in zip(self.inputs, windows)]
        key_value = torch.cat(tokens, dim=1) * self.scale + self.key_value_positions
        key_value = dropout(key_value, self.embed_dropout, self.training)
        key_value = F.layer_norm(key_value, (self.width,))
        queries = [tokens[members[0]][None] if len(members) == 1 else
                   torch.stack([tokens[i] for i in members], dim=0) for members in self.groups]
        outputs = cross_modal_encoders(self.cross, queries, key_value,
                                       self.config.attn_dropout, self.training)
        fused = torch.cat([outputs[group][slot] for group, slot in self._slots], dim=1)
        x = dropout(fused * self.scale + self.fused_positions, self.embed_dropout, self.training)
        for block in self.fusion:
            x = block(x)
        x = self.fusion_norm(x)
        pooled = torch.matmul(self.pool_weight, x) + self.pool_bias
        hidden = dropout(F.relu(self.proj1(pooled)), self.out_dropout, self.training)
        return self.proj2(hidden) + pooled

    def forward_tensors(self, *windows: Tensor) -> Tensor:
        return self.head(self.forward_features_tensors(*windows))

    def forward_features(self, inputs: Mapping[str, Tensor]) -> Tensor:
        return self.forward_features_tensors(*self.check_inputs(inputs))

