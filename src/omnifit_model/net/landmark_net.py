"""The compact OmniFit landmark network: point tokens -> encoder -> landmark queries -> xyz + spread.

```python
cfg = LandmarkNetConfig(num_landmarks=600, num_tokens=128, dim=128)
net = LandmarkNet(cfg, template)          # template [M,3]: the landmarks' rest-pose positions, normalised
out = net(points_norm)                    # points [B,N,3] in the [-0.9, 0.9] frame
out.landmarks [B,M,3], out.log_spread [B,M], out.anchor_logits [B,M,G], out.centres [B,G,3]
```

Design (measured choices, see docs/model_card.md):

* **Tokenizer** (Point-BERT): ``num_tokens`` farthest-point centres, ``group_size``-NN groups,
  a two-stage mini-PointNet per group, a positional MLP of each centre.
* **Encoder**: ``encoder_depth`` pre-norm transformer blocks over the tokens.
* **Conditional landmark decoder** (Perceiver style): one learnable query per landmark id, plus
  an MLP embedding of that landmark's position on the rest-pose template (so that queries
  start distinct and similar landmarks start similar); ``decoder_depth`` blocks of
  self-attention over the queries and cross-attention to the tokens.
* **Vote head** (``head="vote"``, the default): every token votes for every landmark's position
  (its centre plus a per-landmark offset from a linear map of its feature), and the decoder's
  attention logits ``a`` [B,M,G] weigh the votes: ``x_m = sum_t softmax(a_m)_t v_tm``. Tokens
  near a landmark learn a short, local offset (dense supervision, P2P-style voting).
* **Anchored head** (``head="anchored"``): each landmark is an attention-weighted mean of the
  token centres, plus an MLP offset: ``x_m = sum_t softmax(a_m)_t c_t + o_m``. The logits
  ``a`` [B,M,G] are returned so that the trainer can supervise them directly (a heat map over
  tokens, see :mod:`omnifit_model.train.losses`), which is what lets the model leave the
  mean-pose plateau early on a CPU budget. ``head="direct"`` regresses xyz with an MLP.
* **Spread**: ``log_spread`` [B,M], the log of a Laplace scale per landmark (normalised
  frame); the fitter turns it into per-landmark weights.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from omnifit_model.net.blocks import DecoderBlock
from omnifit_model.net.dictconfig import DictConfig
from omnifit_model.net.encoder import PointEncoderNet

__all__ = ["LandmarkNetConfig", "LandmarkNet", "LandmarkOutput"]

HEADS = ("vote", "anchored", "direct")


@dataclasses.dataclass(frozen=True)
class LandmarkNetConfig(DictConfig):
    """Sizes of the landmark network (every field settable from YAML or the command line).

    Attributes:
        num_landmarks: M queries, one per landmark id.
        num_tokens: G point tokens (farthest-point centres).
        group_size: k points per token group.
        dim: token and query width.
        heads: attention heads.
        encoder_depth, decoder_depth: transformer blocks.
        mlp_ratio: MLP hidden width / dim.
        tokenizer_hidden: mini-PointNet width.
        head: "vote", "anchored" or "direct".
    """

    num_landmarks: int = 600
    num_tokens: int = 128
    group_size: int = 32
    dim: int = 128
    heads: int = 4
    encoder_depth: int = 4
    decoder_depth: int = 2
    mlp_ratio: float = 4.0
    tokenizer_hidden: int = 64
    head: str = "vote"

    def __post_init__(self) -> None:
        for f in ("num_landmarks", "num_tokens", "group_size", "dim", "heads", "encoder_depth", "decoder_depth", "tokenizer_hidden"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.endswith("depth") else 1):
                raise ValueError(f"model.{f} must be a positive integer, got {v!r}")
        if self.dim % self.heads:
            raise ValueError(f"model.dim ({self.dim}) must be divisible by model.heads ({self.heads})")
        if not self.mlp_ratio > 0:
            raise ValueError(f"model.mlp_ratio must be > 0, got {self.mlp_ratio!r}")
        if self.head not in HEADS:
            raise ValueError(f"model.head must be one of {list(HEADS)}, got {self.head!r}")


@dataclasses.dataclass
class LandmarkOutput:
    """Network output, all in the normalised frame.

    Attributes:
        landmarks: [B,M,3] predicted landmark positions.
        log_spread: [B,M] log Laplace scale of each landmark's error (larger = less sure).
        anchor_logits: [B,M,G] attention logits of the anchored head over the tokens (None for "direct").
        centres: [B,G,3] the token centres.
        votes: [B,G,M,3] each token's vote for each landmark's position ("vote" head; None otherwise).
    """

    landmarks: torch.Tensor
    log_spread: torch.Tensor
    anchor_logits: torch.Tensor | None
    centres: torch.Tensor
    votes: torch.Tensor | None = None


class LandmarkNet(PointEncoderNet):
    """Cloud (normalised frame) -> dense landmarks and their spreads."""

    def __init__(self, config: LandmarkNetConfig, template: torch.Tensor | None = None) -> None:
        super().__init__()
        c = self.config = config
        if template is None:
            template = torch.zeros(c.num_landmarks, 3)
        if tuple(template.shape) != (c.num_landmarks, 3):
            raise ValueError(f"template must be [{c.num_landmarks}, 3], got {list(template.shape)}")
        self.register_buffer("template", template.float().clone())
        self._init_encoder(c.num_tokens, c.group_size, c.dim, c.heads, c.encoder_depth, c.mlp_ratio, c.tokenizer_hidden)
        self.query = nn.Parameter(torch.randn(c.num_landmarks, c.dim) * 0.02)
        self.query_pos = nn.Sequential(nn.Linear(3, c.dim), nn.GELU(), nn.Linear(c.dim, c.dim))
        self.decoder = nn.ModuleList(DecoderBlock(c.dim, c.heads, c.mlp_ratio) for _ in range(c.decoder_depth))
        self.dec_norm = nn.LayerNorm(c.dim)
        if c.head == "vote":
            self.anchor_q = nn.Linear(c.dim, c.dim)
            self.anchor_k = nn.Linear(c.dim, c.dim)
            self.vote = nn.Linear(c.dim, 3 * c.num_landmarks)
            nn.init.zeros_(self.vote.weight)
            nn.init.zeros_(self.vote.bias)
        elif c.head == "anchored":
            self.anchor_q = nn.Linear(c.dim, c.dim)
            self.anchor_k = nn.Linear(c.dim, c.dim)
            self.offset = nn.Sequential(nn.Linear(c.dim, c.dim), nn.GELU(), nn.Linear(c.dim, 3))
            nn.init.zeros_(self.offset[-1].weight)
            nn.init.zeros_(self.offset[-1].bias)
        else:
            self.xyz = nn.Sequential(nn.Linear(c.dim, c.dim), nn.GELU(), nn.Linear(c.dim, 3))
        self.spread = nn.Linear(c.dim, 1)
        nn.init.zeros_(self.spread.weight)
        nn.init.constant_(self.spread.bias, math.log(0.05))

    def decode(self, tokens: torch.Tensor, centres: torch.Tensor, branches=None) -> LandmarkOutput:
        """Landmarks of encoded ``tokens`` [B,G,D] and ``centres`` [B,G,3]; ``branches``: optional, one
        callable per decoder block added in parallel to its cross-attention (the image adapter)."""
        B = tokens.shape[0]
        q = (self.query + self.query_pos(self.template)).expand(B, -1, -1)
        if branches is not None and len(branches) != len(self.decoder):
            raise ValueError(f"decode: {len(branches)} branches for {len(self.decoder)} decoder blocks")
        for i, blk in enumerate(self.decoder):
            q = blk(q, tokens) if branches is None else blk(q, tokens, branches[i])
        q = self.dec_norm(q)
        votes = None
        if self.config.head == "direct":
            logits, lm = None, self.xyz(q)
        else:
            logits = self.anchor_q(q) @ self.anchor_k(tokens).transpose(1, 2) / math.sqrt(q.shape[-1])  # [B,M,G]
            w = logits.softmax(-1)
            if self.config.head == "vote":
                G, M = tokens.shape[1], q.shape[1]
                votes = centres[:, :, None] + self.vote(tokens).view(B, G, M, 3)  # [B,G,M,3]
                lm = torch.einsum("bmg,bgmc->bmc", w, votes)
            else:
                lm = w @ centres + self.offset(q)
        return LandmarkOutput(lm, self.spread(q).squeeze(-1), logits, centres, votes)

    def forward(self, points: torch.Tensor) -> LandmarkOutput:
        return self.decode(*self.encode(points))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
