"""Point-BERT-style point tokenizer: farthest-point centres, kNN groups, a mini-PointNet per group.

Pure, batched functions (``points: BxNx3``) plus one module. Everything is deterministic: the
farthest-point sampling starts from the point farthest from the cloud's centroid (no random
start), so the same cloud always gives the same tokens.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["farthest_point_sample", "knn_group", "PointTokenizer"]


def farthest_point_sample(points: torch.Tensor, count: int) -> torch.Tensor:
    """Indices [B,count] of farthest-point-sampled centres of ``points`` [B,N,3].

    The first centre is the point farthest from the centroid; each next one maximises the
    distance to the centres chosen so far. Needs ``count <= N``.
    """
    B, N, _ = points.shape
    if count > N:
        raise ValueError(f"farthest_point_sample: asked for {count} centres of a cloud of {N} points")
    with torch.no_grad():
        p = points.detach()
        x, y, z = (p[..., k].contiguous() for k in range(3))  # [B,N] each: the loop runs on contiguous rows
        idx = torch.empty(B, count, dtype=torch.long, device=p.device)
        far = (p - p.mean(1, keepdim=True)).square().sum(-1).argmax(1)
        dist = torch.full((B, N), float("inf"), dtype=p.dtype, device=p.device)
        d, t = torch.empty_like(dist), torch.empty_like(dist)
        ar = torch.arange(B, device=p.device)
        for i in range(count):
            idx[:, i] = far
            c = p[ar, far]  # [B,3]
            # squared distance to the new centre, in place: ((dx^2 + dy^2) + dz^2), the same rounding as
            # (p - c).square().sum(-1), at a fifth of its time (no [B,N,3] temporaries)
            torch.sub(x, c[:, 0:1], out=d).square_()
            torch.sub(y, c[:, 1:2], out=t).square_()
            d.add_(t)
            torch.sub(z, c[:, 2:3], out=t).square_()
            d.add_(t)
            torch.minimum(dist, d, out=dist)
            far = dist.argmax(1)
    return idx


def knn_group(points: torch.Tensor, centres: torch.Tensor, k: int) -> torch.Tensor:
    """Indices [B,G,k] of the ``k`` nearest points of ``points`` [B,N,3] to each of ``centres`` [B,G,3]."""
    if k > points.shape[1]:
        raise ValueError(f"knn_group: group size {k} exceeds the cloud's {points.shape[1]} points")
    with torch.no_grad():
        d = torch.cdist(centres.detach(), points.detach())  # [B,G,N]
        return d.topk(k, dim=-1, largest=False).indices


def gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``points`` [B,N,C] rows at ``idx`` [B,...] -> [B,...,C]."""
    B = points.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


class PointTokenizer(nn.Module):
    """Cloud [B,N,3] -> tokens [B,G,D] and centres [B,G,3].

    Each group's points, relative to their centre, go through a two-stage mini-PointNet
    (shared MLP, max-pool, concatenation of the pooled feature, second MLP, max-pool), as in
    Point-BERT; a positional MLP of the centre is added to the token.
    """

    def __init__(self, num_tokens: int, group_size: int, dim: int, hidden: int = 64) -> None:
        super().__init__()
        self.num_tokens, self.group_size = int(num_tokens), int(group_size)
        self.first = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, 2 * hidden))
        self.second = nn.Sequential(nn.Linear(4 * hidden, 2 * hidden), nn.GELU(), nn.Linear(2 * hidden, dim))
        self.pos = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cidx = farthest_point_sample(points, self.num_tokens)
        centres = gather(points, cidx)  # [B,G,3]
        groups = gather(points, knn_group(points, centres, self.group_size)) - centres[:, :, None]  # [B,G,k,3]
        f = self.first(groups)  # [B,G,k,2h]
        g = f.amax(2, keepdim=True).expand_as(f)
        tokens = self.second(torch.cat([f, g], -1)).amax(2)  # [B,G,D]
        return tokens + self.pos(centres), centres
