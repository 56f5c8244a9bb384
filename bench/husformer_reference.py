"""A faithful plain-PyTorch reference of the original Husformer computation.

For the benchmark (bench/apm.py) and for the equivalence test of
husformer.model only; not part of the package. Written from
docs/husformer.md and the MulT modules the original code copies,
keeping the original's per-call work on purpose:

- sequence-first tensors (tokens, batch, width) as MulT;
- sinusoidal positions rebuilt on every call from the input (fairseq's
  make_positions: a position per token whose first feature is non-zero);
- nn.MultiheadAttention (which also returns head-averaged attention weights,
  as the original's attention did);
- one separate cross-modal encoder per modality, each embedding and
  LayerNorm-ing the same key/value tokens again in every layer, with separate
  dropout masks for key and value;
- a Conv1d(tokens -> 1) pooling, proj1/proj2 residual and an output layer
  (here with 3 logits, so that the parameter count matches ours).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def make_positions(tokens: Tensor, padding_idx: int = 0) -> Tensor:
    """fairseq: positions padding_idx+1.. for non-padding entries, per call."""
    mask = tokens.ne(padding_idx).int()
    return (torch.cumsum(mask, dim=1).type_as(mask) * mask).long() + padding_idx


class SinusoidalPositionalEmbedding(nn.Module):
    def __init__(self, width: int, padding_idx: int = 0) -> None:
        super().__init__()
        self.width, self.padding_idx = width, padding_idx

    def table(self, count: int) -> Tensor:
        half = self.width // 2
        step = math.log(10000) / (half - 1)
        frequencies = torch.exp(torch.arange(half, dtype=torch.float) * -step)
        angles = torch.arange(count, dtype=torch.float)[:, None] * frequencies[None, :]
        table = torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)
        if self.width % 2:
            table = torch.cat([table, torch.zeros(count, 1)], dim=1)
        table[self.padding_idx, :] = 0
        return table

    def forward(self, tokens: Tensor) -> Tensor:
        """tokens: (batch, length) -> (batch, length, width)."""
        batch, length = tokens.shape
        # Rebuilt every call, as the original (its cache was keyed per device
        # and rebuilt whenever a longer input came).
        table = self.table(self.padding_idx + 1 + length).to(tokens.device)
        positions = make_positions(tokens, self.padding_idx)
        return table.index_select(0, positions.reshape(-1)).view(batch, length, -1).detach()


class EncoderLayer(nn.Module):
    def __init__(self, width, heads, attn_dropout, relu_dropout, res_dropout) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(width, heads, dropout=attn_dropout)
        self.relu_dropout, self.res_dropout = relu_dropout, res_dropout
        self.fc1 = nn.Linear(width, 4 * width)
        self.fc2 = nn.Linear(4 * width, width)
        self.layer_norms = nn.ModuleList([nn.LayerNorm(width) for _ in range(2)])

    def forward(self, x, x_k=None, x_v=None):
        residual = x
        x = self.layer_norms[0](x)
        if x_k is None:
            x, _ = self.self_attn(x, x, x)
        else:
            x_k = self.layer_norms[0](x_k)
            x_v = self.layer_norms[0](x_v)
            x, _ = self.self_attn(x, x_k, x_v)
        x = F.dropout(x, p=self.res_dropout, training=self.training)
        x = residual + x
        residual = x
        x = self.layer_norms[1](x)
        x = F.relu(self.fc1(x))
        x = F.dropout(x, p=self.relu_dropout, training=self.training)
        x = self.fc2(x)
        x = F.dropout(x, p=self.res_dropout, training=self.training)
        return residual + x


class TransformerEncoder(nn.Module):
    def __init__(self, width, heads, layers, attn_dropout=0.1, relu_dropout=0.1,
                 res_dropout=0.1, embed_dropout=0.1) -> None:
        super().__init__()
        self.dropout = embed_dropout
        self.embed_scale = math.sqrt(width)
        self.embed_positions = SinusoidalPositionalEmbedding(width)
        self.layers = nn.ModuleList(
            EncoderLayer(width, heads, attn_dropout, relu_dropout, res_dropout)
            for _ in range(layers))
        self.layer_norm = nn.LayerNorm(width)

    def forward(self, x_in, x_in_k=None, x_in_v=None):
        """x_in: (length, batch, width), as MulT."""
        x = self.embed_scale * x_in
        x = x + self.embed_positions(x_in.transpose(0, 1)[:, :, 0]).transpose(0, 1)
        x = F.dropout(x, p=self.dropout, training=self.training)
        if x_in_k is not None:
            x_k = self.embed_scale * x_in_k
            x_v = self.embed_scale * x_in_v
            x_k = x_k + self.embed_positions(x_in_k.transpose(0, 1)[:, :, 0]).transpose(0, 1)
            x_v = x_v + self.embed_positions(x_in_v.transpose(0, 1)[:, :, 0]).transpose(0, 1)
            x_k = F.dropout(x_k, p=self.dropout, training=self.training)
            x_v = F.dropout(x_v, p=self.dropout, training=self.training)
        for layer in self.layers:
            x = layer(x, x_k, x_v) if x_in_k is not None else layer(x)
        return self.layer_norm(x)


class ReferenceHusformer(nn.Module):
    """``shapes``: [(channels, samples)] per modality, in model order (each
    channel a token, as the original)."""

    def __init__(self, shapes, width=30, heads=5, layers=5, attn_dropout=0.1,
                 relu_dropout=0.1, res_dropout=0.1, embed_dropout=0.1, out_dropout=0.0,
                 n_classes=3) -> None:
        super().__init__()
        self.shapes = [tuple(shape) for shape in shapes]
        self.out_dropout = out_dropout
        self.projections = nn.ModuleList(
            nn.Conv1d(samples, width, kernel_size=1, padding=0, bias=False)
            for _, samples in self.shapes)
        kwargs = dict(attn_dropout=attn_dropout, relu_dropout=relu_dropout,
                      res_dropout=res_dropout, embed_dropout=embed_dropout)
        self.cross = nn.ModuleList(TransformerEncoder(width, heads, layers, **kwargs)
                                   for _ in self.shapes)
        self.final = TransformerEncoder(width, heads, layers, **kwargs)
        total = sum(channels for channels, _ in self.shapes)
        self.final_conv = nn.Conv1d(total, 1, kernel_size=1, padding=0)
        self.proj1 = nn.Linear(width, width)
        self.proj2 = nn.Linear(width, width)
        self.out_layer = nn.Linear(width, n_classes)

    def forward_features(self, *windows: Tensor) -> Tensor:
        """windows: (batch, channels, samples) per modality."""
        projected = []
        for window, projection in zip(windows, self.projections):
            x = window.transpose(1, 2)                  # (B, samples, channels)
            x = projection(x)                           # (B, width, channels)
            projected.append(x.permute(2, 0, 1))        # (channels, B, width)
        key_value = torch.cat(projected, dim=0)
        crossed = [encoder(tokens, key_value, key_value)
                   for encoder, tokens in zip(self.cross, projected)]
        fused = self.final(torch.cat(crossed, dim=0))   # (N, B, width)
        pooled = self.final_conv(fused.permute(1, 0, 2)).squeeze(1)   # (B, width)
        hidden = F.dropout(F.relu(self.proj1(pooled)), p=self.out_dropout, training=self.training)
        return self.proj2(hidden) + pooled

    def forward(self, *windows: Tensor) -> Tensor:
        return self.out_layer(self.forward_features(*windows))


def copy_reference_into(reference: ReferenceHusformer, model) -> None:
    """Load a ReferenceHusformer's weights into a channel-mode
    husformer.model.Husformer of the same shapes (for the equivalence test)."""
    width = reference.proj1.in_features
    with torch.no_grad():
        for projection, module in zip(reference.projections, model.inputs):
            module.projection.weight.copy_(projection.weight[:, :, 0])
        for members, stack in zip(model.groups, model.cross):
            for slot, index in enumerate(members):
                encoder = reference.cross[index]
                for layer, block in zip(encoder.layers, stack.blocks):
                    attn = layer.self_attn
                    wq, wk, wv = attn.in_proj_weight.split(width)
                    bq, bk, bv = attn.in_proj_bias.split(width)
                    block.query_weight[slot].copy_(wq.T)
                    block.query_bias[slot].copy_(bq)
                    block.key_value_weight[slot].copy_(torch.cat([wk.T, wv.T], dim=1))
                    block.key_value_bias[slot].copy_(torch.cat([bk, bv]))
                    block.out_weight[slot].copy_(attn.out_proj.weight.T)
                    block.out_bias[slot].copy_(attn.out_proj.bias)
                    block.attn_norm_weight[slot].copy_(layer.layer_norms[0].weight)
                    block.attn_norm_bias[slot].copy_(layer.layer_norms[0].bias)
                    block.ffn_norm_weight[slot].copy_(layer.layer_norms[1].weight)
                    block.ffn_norm_bias[slot].copy_(layer.layer_norms[1].bias)
                    block.fc1_weight[slot].copy_(layer.fc1.weight.T)
                    block.fc1_bias[slot].copy_(layer.fc1.bias)
                    block.fc2_weight[slot].copy_(layer.fc2.weight.T)
                    block.fc2_bias[slot].copy_(layer.fc2.bias)
                stack.final_norm_weight[slot].copy_(encoder.layer_norm.weight)
                stack.final_norm_bias[slot].copy_(encoder.layer_norm.bias)
        for layer, block in zip(reference.final.layers, model.fusion):
            block.qkv.weight.copy_(layer.self_attn.in_proj_weight)
            block.qkv.bias.copy_(layer.self_attn.in_proj_bias)
            block.out.load_state_dict(layer.self_attn.out_proj.state_dict())
            block.attn_norm.load_state_dict(layer.layer_norms[0].state_dict())
            block.ffn_norm.load_state_dict(layer.layer_norms[1].state_dict())
            block.fc1.load_state_dict(layer.fc1.state_dict())
            block.fc2.load_state_dict(layer.fc2.state_dict())
        model.fusion_norm.load_state_dict(reference.final.layer_norm.state_dict())
        model.pool_weight.copy_(reference.final_conv.weight.reshape(-1))
        model.pool_bias.copy_(reference.final_conv.bias)
        model.proj1.load_state_dict(reference.proj1.state_dict())
        model.proj2.load_state_dict(reference.proj2.state_dict())
        model.head.load_state_dict(reference.out_layer.state_dict())
