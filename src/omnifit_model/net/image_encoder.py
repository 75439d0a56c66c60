"""Image encoders of the adapter: images [B,3,H,W] (float, 0..1) -> patch tokens [B, h*w, C] on an h x w grid.

* ``cnn`` (the default): a small convolutional network trained from scratch with the adapter
  (four stride-2 3x3 convolutions with GroupNorm and GELU, so a 128 x 128 image gives 8 x 8 = 64
  tokens); sized for a CPU.
* ``dinov2``: a ViT with DINOv2's architecture and **its state-dict key names** (``patch_embed.proj``,
  ``cls_token``, ``pos_embed``, ``blocks.{i}.norm1/attn.qkv/attn.proj/ls1.gamma/norm2/mlp.fc1/mlp.fc2/
  ls2.gamma``, ``norm``), so an official ``dinov2_vits14`` ``.pth`` file loads as it is
  (:func:`load_dinov2`); nothing is downloaded. Its input is resized to ``input_size`` (a multiple
  of the patch size); the position embeddings are interpolated (bicubic) to the patch grid. Frozen
  by default (the adapter trains only a projection and the branches on top of it).

``build_image_encoder(kind, ...)`` picks one by name, timm-style.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["SmallCNN", "DinoViT", "DinoViTConfig", "DINOV2_ARCHS", "load_dinov2", "build_image_encoder"]


class SmallCNN(nn.Module):
    """Four stride-2 conv stages (3x3, GroupNorm, GELU): [B,3,H,W] -> [B, H/16 * W/16, width[-1]]."""

    def __init__(self, widths: tuple[int, ...] = (32, 64, 96, 128)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for w in widths:
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1), nn.GroupNorm(min(8, w), w), nn.GELU(),
                       nn.Conv2d(w, w, 3, padding=1), nn.GroupNorm(min(8, w), w), nn.GELU()]
            c = w
        self.net = nn.Sequential(*layers)
        self.stride = 2 ** len(widths)
        self.out_dim = c

    def grid(self, H: int, W: int) -> tuple[int, int]:
        return (H + self.stride - 1) // self.stride, (W + self.stride - 1) // self.stride

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        f = self.net(images * 2.0 - 1.0)  # [B,C,h,w]
        return f.flatten(2).transpose(1, 2)


@dataclasses.dataclass(frozen=True)
class DinoViTConfig:
    """A DINOv2 ViT: ``embed_dim``, ``depth``, ``heads``, ``patch`` (pixels), ``pos_grid`` (side of the
    position-embedding grid it was trained with: 37 for the official 518-pixel models), ``input_size``
    (pixels the adapter resizes its images to; a multiple of ``patch``)."""

    embed_dim: int = 384
    depth: int = 12
    heads: int = 6
    patch: int = 14
    pos_grid: int = 37
    mlp_ratio: float = 4.0
    input_size: int = 126

    def __post_init__(self) -> None:
        for k in ("embed_dim", "depth", "heads", "patch", "pos_grid", "input_size"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"adapter.dinov2.{k} must be a positive integer, got {v!r}")
        if self.embed_dim % self.heads:
            raise ValueError(f"adapter.dinov2.embed_dim ({self.embed_dim}) must be divisible by heads ({self.heads})")
        if self.input_size % self.patch:
            raise ValueError(f"adapter.dinov2.input_size ({self.input_size}) must be a multiple of patch ({self.patch})")


#: the official DINOv2 ViTs with the standard MLP (ViT-g uses SwiGLU and is not supported)
DINOV2_ARCHS: dict[str, dict[str, int]] = {
    "vits14": {"embed_dim": 384, "depth": 12, "heads": 6},
    "vitb14": {"embed_dim": 768, "depth": 12, "heads": 12},
    "vitl14": {"embed_dim": 1024, "depth": 24, "heads": 16},
}


class _LayerScale(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), 1e-5))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class _Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(dim, hidden), nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class _Attn(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, N, D = x.shape
        q, k, v = self.qkv(x).view(B, N, 3, self.heads, D // self.heads).permute(2, 0, 3, 1, 4)
        return self.proj(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(B, N, D))


class _Block(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1, self.attn, self.ls1 = nn.LayerNorm(dim, eps=1e-6), _Attn(dim, heads), _LayerScale(dim)
        self.norm2, self.mlp, self.ls2 = nn.LayerNorm(dim, eps=1e-6), _Mlp(dim, int(dim * mlp_ratio)), _LayerScale(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class _PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, patch, stride=patch)


class DinoViT(nn.Module):
    """DINOv2's ViT (key names as in ``facebookresearch/dinov2``), returning the normalised patch tokens."""

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, config: DinoViTConfig) -> None:
        super().__init__()
        c = self.config = config
        self.patch_embed = _PatchEmbed(c.patch, c.embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c.embed_dim))
        self.pos_embed = nn.Parameter(torch.randn(1, 1 + c.pos_grid ** 2, c.embed_dim) * 0.02)
        self.mask_token = nn.Parameter(torch.zeros(1, c.embed_dim))
        self.blocks = nn.ModuleList(_Block(c.embed_dim, c.heads, c.mlp_ratio) for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.embed_dim, eps=1e-6)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)
        self.out_dim = c.embed_dim

    def grid(self, H: int, W: int) -> tuple[int, int]:
        g = self.config.input_size // self.config.patch
        return g, g

    def _pos(self, g: int) -> torch.Tensor:
        pg = self.config.pos_grid
        pos = self.pos_embed[:, 1:]
        if g != pg:
            pos = pos.reshape(1, pg, pg, -1).permute(0, 3, 1, 2)
            pos = F.interpolate(pos, size=(g, g), mode="bicubic", align_corners=False).permute(0, 2, 3, 1).reshape(1, g * g, -1)
        return torch.cat([self.pos_embed[:, :1], pos], 1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        s = self.config.input_size
        x = F.interpolate(images, size=(s, s), mode="bilinear", align_corners=False) if images.shape[-2:] != (s, s) else images
        x = self.patch_embed.proj((x - self.mean) / self.std).flatten(2).transpose(1, 2)  # [B,g*g,D]
        g = s // self.config.patch
        x = torch.cat([self.cls_token.expand(len(x), -1, -1), x], 1) + self._pos(g)
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x)[:, 1:]


def load_dinov2(path: str | Path, config: DinoViTConfig) -> DinoViT:
    """A :class:`DinoViT` of ``config`` with the weights of a local ``.pth`` / ``.safetensors`` state dict.

    A file for another architecture (other keys or shapes, e.g. a ViT-B file for a ViT-S config, or
    a file that is no DINOv2 state dict at all) is a one-line error naming the file and the first
    mismatching keys. Register tokens (the ``*_reg`` models) are not supported.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DINOv2 weights not found: {path} (give a local file; nothing is downloaded)")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            sd: Any = load_file(str(path))
        else:
            sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: not a readable weights file ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if isinstance(sd, dict) and "model" in sd and isinstance(sd["model"], dict):
        sd = sd["model"]
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ValueError(f"{path}: not a state dict of tensors (a DINOv2 .pth holds one)")
    net = DinoViT(config)
    own = net.state_dict()
    missing = [k for k in own if k not in sd]
    unexpected = [k for k in sd if k not in own]
    shapes = [f"{k} {list(sd[k].shape)} vs {list(v.shape)}" for k, v in own.items() if k in sd and sd[k].shape != v.shape]
    if missing or unexpected or shapes:
        raise ValueError(f"{path}: not a DINOv2 ViT of the configured architecture (embed_dim {config.embed_dim}, depth "
                         f"{config.depth}, patch {config.patch}, pos_grid {config.pos_grid}): missing {missing[:3]}, "
                         f"unexpected {unexpected[:3]}, shape mismatch {shapes[:2]}")
    net.load_state_dict({k: v.float() for k, v in sd.items()})
    return net


def build_image_encoder(kind: str, cnn_widths: tuple[int, ...] = (32, 64, 96, 128), dinov2: DinoViTConfig | None = None,
                        weights: str | Path | None = None) -> nn.Module:
    """The encoder named ``kind``: ``"cnn"`` or ``"dinov2"`` (with ``weights``: a local file; without: random init)."""
    if kind == "cnn":
        return SmallCNN(tuple(cnn_widths))
    if kind == "dinov2":
        cfg = dinov2 or DinoViTConfig()
        return load_dinov2(weights, cfg) if weights is not None else DinoViT(cfg)
    raise ValueError(f"adapter.encoder must be 'cnn' or 'dinov2', got {kind!r}")
