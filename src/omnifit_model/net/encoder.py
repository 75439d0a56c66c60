"""The point encoder both networks share: tokenizer -> pre-norm transformer blocks -> layer norm.

:class:`PointEncoderNet` is a base class, not a sub-module: it adds the attributes ``tokenizer``,
``encoder`` and ``enc_norm`` to the network itself, so the landmark network's state-dict keys
(``tokenizer.*``, ``encoder.0.*``, ``enc_norm.*``) and its parameter initialisation order stay as
they were when it held them directly.
"""

from __future__ import annotations

import torch
from torch import nn

from omnifit_model.net.blocks import EncoderBlock
from omnifit_model.net.tokenizer import PointTokenizer

__all__ = ["PointEncoderNet"]


class PointEncoderNet(nn.Module):
    """Base of the networks that read a normalised cloud [B,N,3] as point tokens."""

    def _init_encoder(self, num_tokens: int, group_size: int, dim: int, heads: int, depth: int, mlp_ratio: float,
                      hidden: int) -> None:
        self._enc_tokens, self._enc_group = int(num_tokens), int(group_size)
        self.tokenizer = PointTokenizer(num_tokens, group_size, dim, hidden)
        self.encoder = nn.ModuleList(EncoderBlock(dim, heads, mlp_ratio) for _ in range(depth))
        self.enc_norm = nn.LayerNorm(dim)

    def encode(self, points: torch.Tensor, prefix: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoded, normalised tokens [B,P+G,D] and the point tokens' centres [B,G,3] of ``points`` [B,N,3].

        ``prefix`` [B,P,D]: extra learnable tokens (e.g. a scale token) that go through the encoder
        in front of the G point tokens; without it P = 0.
        """
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be [B, N, 3], got {list(points.shape)}")
        if points.shape[1] < self._enc_tokens:
            raise ValueError(f"the cloud has {points.shape[1]} points, fewer than the model's "
                             f"{self._enc_tokens} tokens; give at least {max(self._enc_tokens, self._enc_group)} points")
        x, centres = self.tokenizer(points)
        if prefix is not None:
            x = torch.cat([prefix, x], 1)
        for blk in self.encoder:
            x = blk(x)
        return self.enc_norm(x), centres
