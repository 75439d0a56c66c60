"""Pre-norm transformer blocks: self-attention, cross-attention and the MLP (``torch.nn.functional.scaled_dot_product_attention``)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Attention", "EncoderBlock", "DecoderBlock"]


class Attention(nn.Module):
    """Multi-head attention of queries [B,Q,D] over context [B,C,D] (the queries themselves when context is None)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"width {dim} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        B, Q, D = x.shape
        ctx = x if context is None else context
        h = self.heads
        q = self.q(x).view(B, Q, h, D // h).transpose(1, 2)
        k, v = self.kv(ctx).view(B, ctx.shape[1], 2, h, D // h).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(B, Q, D))


def mlp(dim: int, ratio: float) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, int(dim * ratio)), nn.GELU(), nn.Linear(int(dim * ratio), dim))


class EncoderBlock(nn.Module):
    """Self-attention + MLP over the point tokens."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.n1, self.attn = nn.LayerNorm(dim), Attention(dim, heads)
        self.n2, self.mlp = nn.LayerNorm(dim), mlp(dim, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.n1(x))
        return x + self.mlp(self.n2(x))


class DecoderBlock(nn.Module):
    """Perceiver-style landmark block: self-attention over the queries, cross-attention to the tokens, MLP.

    ``branch`` (optional): a callable of the normalised queries [B,Q,D] -> [B,Q,D] added in parallel
    to the cross-attention (the image adapter's branch, :mod:`omnifit_model.net.adapter`); without it
    the block computes exactly what it computed before the hook existed.
    """

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.n1, self.self_attn = nn.LayerNorm(dim), Attention(dim, heads)
        self.n2, self.nc, self.cross = nn.LayerNorm(dim), nn.LayerNorm(dim), Attention(dim, heads)
        self.n3, self.mlp = nn.LayerNorm(dim), mlp(dim, mlp_ratio)

    def forward(self, q: torch.Tensor, tokens: torch.Tensor, branch=None) -> torch.Tensor:
        q = q + self.self_attn(self.n1(q))
        if branch is None:
            q = q + self.cross(self.n2(q), self.nc(tokens))
        else:
            h = self.n2(q)
            q = q + (self.cross(h, self.nc(tokens)) + branch(h))
        return q + self.mlp(self.n3(q))
