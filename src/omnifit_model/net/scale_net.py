"""The scale predictor: a normalised cloud -> the metric size S of its bounding box.

```python
cfg = ScaleNetConfig(num_tokens=64, dim=96, encoder_depth=3)
net = ScaleNet(cfg)
out = net(points_norm)            # points [B,N,3] in the [-0.9, 0.9] frame (normalize_cloud)
out.log_scale [B], out.scale [B]  # X_metric = X_norm * S + centre
```

Design: the point encoder of the landmark network (:class:`~omnifit_model.net.encoder.PointEncoderNet`:
Point-BERT tokens, pre-norm transformer blocks) with one learnable **scale token** in front of the
point tokens; after the encoder an MLP maps the scale token to ``log S``. The input frame is the
paper's: the cloud normalised to [-0.9, 0.9] by its own box centre and longest side
(:func:`~omnifit_model.net.normalize.normalize_cloud`), so ``S`` is the metres per normalised unit,
``S = longest box side [m] / 1.8``. The trainer's loss is on ``log S``.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from omnifit_model.net.dictconfig import DictConfig
from omnifit_model.net.encoder import PointEncoderNet

__all__ = ["ScaleNetConfig", "ScaleNet", "ScaleOutput"]


@dataclasses.dataclass(frozen=True)
class ScaleNetConfig(DictConfig):
    """Sizes of the scale predictor (every field settable from YAML or the command line).

    Attributes:
        num_tokens: G point tokens (farthest-point centres).
        group_size: k points per token group.
        dim: token width.
        heads: attention heads.
        encoder_depth: transformer blocks over [scale token, point tokens].
        mlp_ratio: MLP hidden width / dim.
        tokenizer_hidden: mini-PointNet width.
        init_scale: S [m per normalised unit] the output starts at (the training data's typical size).
    """

    num_tokens: int = 64
    group_size: int = 32
    dim: int = 96
    heads: int = 4
    encoder_depth: int = 3
    mlp_ratio: float = 4.0
    tokenizer_hidden: int = 32
    init_scale: float = 0.93

    def __post_init__(self) -> None:
        for f in ("num_tokens", "group_size", "dim", "heads", "encoder_depth", "tokenizer_hidden"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if f == "encoder_depth" else 1):
                raise ValueError(f"model.{f} must be a positive integer, got {v!r}")
        if self.dim % self.heads:
            raise ValueError(f"model.dim ({self.dim}) must be divisible by model.heads ({self.heads})")
        for f in ("mlp_ratio", "init_scale"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not v > 0:
                raise ValueError(f"model.{f} must be a finite number > 0, got {v!r}")


@dataclasses.dataclass
class ScaleOutput:
    """``log_scale`` [B]: log of S, the metres per normalised unit of each cloud."""

    log_scale: torch.Tensor

    @property
    def scale(self) -> torch.Tensor:
        """[B] S = exp(log_scale) > 0."""
        return self.log_scale.exp()


class ScaleNet(PointEncoderNet):
    """Normalised cloud [B,N,3] -> log S [B]."""

    def __init__(self, config: ScaleNetConfig) -> None:
        super().__init__()
        c = self.config = config
        self._init_encoder(c.num_tokens, c.group_size, c.dim, c.heads, c.encoder_depth, c.mlp_ratio, c.tokenizer_hidden)
        self.scale_token = nn.Parameter(torch.randn(1, 1, c.dim) * 0.02)
        self.head = nn.Sequential(nn.Linear(c.dim, c.dim), nn.GELU(), nn.Linear(c.dim, 1))
        nn.init.constant_(self.head[-1].bias, math.log(c.init_scale))

    def forward(self, points: torch.Tensor) -> ScaleOutput:
        tokens, _ = self.encode(points, self.scale_token.expand(points.shape[0], -1, -1))
        return ScaleOutput(self.head(tokens[:, 0]).squeeze(-1))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
