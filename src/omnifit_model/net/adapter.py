"""The (multi-view) image adapter: a parallel cross-attention branch to image tokens in every decoder block.

```python
base, lset, meta = load_landmark_net("src/omnifit_model/checkpoints/compact-v1.safetensors", body)
net = AdapterNet(base, AdapterConfig())                 # base frozen; at init net(...) == base(...) bitwise
views = prepare_views([front_rgb], [front_camera], centre, scale)   # K >= 1 images [H,W,3] u8 + camera dicts
out = net(points_norm, views)                           # LandmarkOutput, as the base's
```

* **Branch**: in decoder block *l*, ``q += cross(n2(q), tokens) + A_l(n2(q), image_tokens)``;
  ``A_l`` is multi-head attention whose output projection starts at zero, so the adapter at step 0
  reproduces the base model's output exactly (``torch.equal``), and training moves away from it.
  The base (tokenizer, encoder, decoder, heads) is frozen and keeps its state-dict keys; the
  adapter's own keys are everything outside ``base.``.
* **Image tokens**: an image encoder (:mod:`~omnifit_model.net.image_encoder`: a small CNN from
  scratch, or a local DINOv2 ViT) gives patch features, projected to the decoder width; each
  patch gets a **camera embedding**: an MLP of its ray (origin and direction in the normalised cloud
  frame, :func:`~omnifit_model.net.camera.patch_rays`) and of its view's summary (direction, up,
  orthographic half-extent or pinhole intrinsics, :func:`~omnifit_model.net.camera.view_vector`).
* **Content values** (``values="content"``, the default): the attention keys are those tokens, the
  values the image *content* (the projected features minus those of blank images encoded in the same
  shape), and the values, the branch output and the offset head carry no bias; so a blank image gives
  the base's output exactly, whatever the weights, and every change is caused by the pixels. The cost:
  a second encoder pass (on zeros) and, for the offset, the base's own decoder pass. ``values="tokens"``
  (adapter-v1/v2) reads the tokens as values, with biases: it can learn an image-independent correction.
* **Offset head** (``offset_head``): a zero-initialised linear map of the decoder's final queries
  (with content values: of how far the branches moved them) to an xyz correction of each landmark
  (the base's vote head only mixes the frozen point tokens' votes).
* **Multi-view**: the K views' tokens are concatenated, so every branch attends to all views at
  once; K may change from call to call (one K per batch).
* **Provenance**: an adapter file records the checksum of its base's weights
  (:func:`weights_checksum`) and refuses any other base.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from omnifit_data.configio import dataclass_from_dict
from omnifit_model.net.blocks import Attention
from omnifit_model.net.camera import VIEW_VECTOR_DIM, check_camera, patch_rays, view_vector
from omnifit_model.net.image_encoder import DinoViTConfig, build_image_encoder
from omnifit_model.net.landmark_net import LandmarkNet, LandmarkOutput
from omnifit_model.net.weights import ADAPTER_FORMAT

__all__ = ["AdapterConfig", "AdapterNet", "ViewBatch", "prepare_views", "weights_checksum", "base_provenance",
           "ADAPTER_FORMAT", "save_adapter", "load_adapter"]



#: what the branches read (``AdapterConfig.values``); files without the field are ``"tokens"`` (:func:`load_adapter`)
VALUE_MODES = ("content", "tokens")


@dataclasses.dataclass(frozen=True)
class AdapterConfig:
    """The adapter's architecture (YAML section ``adapter``).

    Attributes:
        encoder: ``"cnn"`` (default, from scratch) or ``"dinov2"`` (a local ViT, see ``dinov2``).
        cnn_widths: channels of the CNN's four stride-2 stages (the last one is its token width).
        dinov2: :class:`~omnifit_model.net.image_encoder.DinoViTConfig` fields, or an official
            architecture name (``"vits14"``, ``"vitb14"``, ``"vitl14"``).
        freeze_encoder: keep the image encoder's weights fixed (default: True for dinov2, False for cnn).
        image_size: side of the square input images, pixels (every image must have it).
        heads: attention heads of each branch.
        max_views: the most views one call may give.
        offset_head: a zero-initialised linear map of the decoder's final queries to an xyz correction
            added to the landmarks (the base's vote head places landmarks from the frozen point tokens'
            votes, which the branches can only re-weight; this lets the images move them too).
        values: what the branches read from the image tokens. ``"content"`` (the default): the attention
            values are the image *content* (the encoder's features minus those of a blank image), with no
            bias in the values, the branch output or the offset head (which maps the change of the final
            queries the branches made), so a blank image gives the base's output exactly and every change is
            caused by the image. ``"tokens"``: values from the camera-embedded tokens, biases on (adapter-v1
            and adapter-v2, whose files predate the field; measured: their whole gain is image-independent,
            the same with another sample's image or a blank one, see the model card).
    """

    encoder: str = "cnn"
    cnn_widths: tuple[int, ...] = (32, 64, 96, 128)
    dinov2: Any = None
    freeze_encoder: bool | None = None
    image_size: int = 128
    heads: int = 4
    max_views: int = 8
    offset_head: bool = True
    values: str = "content"

    def __post_init__(self) -> None:
        if self.values not in VALUE_MODES:
            raise ValueError(f"adapter.values must be one of {list(VALUE_MODES)}, got {self.values!r}")
        if self.encoder not in ("cnn", "dinov2"):
            raise ValueError(f"adapter.encoder must be 'cnn' or 'dinov2', got {self.encoder!r}")
        w = self.cnn_widths
        if isinstance(w, list):
            object.__setattr__(self, "cnn_widths", tuple(w))
        if not self.cnn_widths or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in self.cnn_widths):
            raise ValueError(f"adapter.cnn_widths must be positive integers, got {w!r}")
        for k in ("image_size", "heads", "max_views"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"adapter.{k} must be a positive integer, got {v!r}")
        if not isinstance(self.offset_head, bool):
            raise ValueError(f"adapter.offset_head must be true or false, got {self.offset_head!r}")
        if self.freeze_encoder is not None and not isinstance(self.freeze_encoder, bool):
            raise ValueError(f"adapter.freeze_encoder must be true, false or null, got {self.freeze_encoder!r}")
        self.vit_config()  # validates

    def vit_config(self) -> DinoViTConfig | None:
        if self.encoder != "dinov2":
            return None
        from omnifit_model.net.image_encoder import DINOV2_ARCHS

        d = self.dinov2
        if d is None or isinstance(d, str):
            name = d or "vits14"
            if name not in DINOV2_ARCHS:
                raise ValueError(f"adapter.dinov2: unknown architecture {name!r}; valid: {sorted(DINOV2_ARCHS)} or a mapping")
            return DinoViTConfig(**DINOV2_ARCHS[name])
        if not isinstance(d, dict):
            raise ValueError(f"adapter.dinov2 must be an architecture name or a mapping, got {type(d).__name__}")
        return dataclass_from_dict(DinoViTConfig, d, "adapter.dinov2")

    @property
    def frozen_encoder(self) -> bool:
        return self.encoder == "dinov2" if self.freeze_encoder is None else self.freeze_encoder

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "adapter") -> AdapterConfig:
        return dataclass_from_dict(cls, d, source)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["cnn_widths"] = list(self.cnn_widths)
        return out


@dataclasses.dataclass
class ViewBatch:
    """K views of each of B clouds, checked (:func:`prepare_views`).

    Attributes:
        images: [B,K,H,W,3] uint8 RGB.
        cameras: B lists of K checked camera dicts (world frame, metres).
        centre: [B,3], scale: [B]: each cloud's normalisation (in its rotated frame), metres.
        rotation: [B,3,3] rotation applied to the world before normalising, or None (identity).
    """

    images: torch.Tensor
    cameras: list[list[dict[str, Any]]]
    centre: torch.Tensor
    scale: torch.Tensor
    rotation: torch.Tensor | None = None

    @property
    def num_views(self) -> int:
        return int(self.images.shape[1])


def _image_array(img: Any, where: str) -> np.ndarray:
    a = img.detach().cpu().numpy() if isinstance(img, torch.Tensor) else np.asarray(img)
    if a.ndim != 3 or a.shape[-1] != 3:
        ch = a.shape[-1] if a.ndim == 3 else (1 if a.ndim == 2 else "?")
        raise ValueError(f"{where}: has shape {list(a.shape)} ({ch} channel(s)); the adapter needs an RGB image [H, W, 3]")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating) or not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise ValueError(f"{where}: must be uint8 0..255 or float 0..1, got {a.dtype} in [{a.min()}, {a.max()}]")
        a = np.round(a * 255.0).astype(np.uint8)
    return a


def prepare_views(images: Sequence[Any], cameras: Sequence[Any], centre: Any, scale: Any, rotation: Any = None,
                  image_size: int | None = None, names: Sequence[str] | None = None) -> ViewBatch:
    """Check and stack K views of one cloud (``images`` [H,W,3] each, ``cameras`` dicts) or of B clouds
    (lists of lists), with the clouds' normalisation ``centre`` [3]/[B,3] and ``scale`` []/[B].

    One-line errors: views and cameras of different counts, an image whose size or channels do not
    match (``image_size``, its camera's resolution, the other views), a camera missing a field.
    ``names`` (optional, per view) name the files in the errors.
    """
    nested = len(images) > 0 and isinstance(images[0], list | tuple)
    imgs = [list(v) for v in images] if nested else [list(images)]
    cams = [list(v) for v in cameras] if nested else [list(cameras)]
    if len(imgs) != len(cams):
        raise ValueError(f"views of {len(imgs)} clouds but cameras of {len(cams)}")
    out_i, out_c = [], []
    for b, (ib, cb) in enumerate(zip(imgs, cams)):
        if len(ib) != len(cb):
            raise ValueError(f"{len(ib)} image(s) but {len(cb)} camera(s): give one camera per image")
        if not ib:
            raise ValueError("no image given (the adapter needs K >= 1 views)")
        if len(ib) != len(imgs[0]):
            raise ValueError(f"cloud {b}: {len(ib)} views, cloud 0 has {len(imgs[0])} (one view count per batch)")
        row_i, row_c = [], []
        for k, (img, cam) in enumerate(zip(ib, cb)):
            where = names[k] if names is not None else f"image {k}" + (f" of cloud {b}" if nested else "")
            cwhere = f"camera of {where}"
            a = _image_array(img, where)
            c = check_camera(cam, cwhere)
            if tuple(a.shape[:2]) != c["resolution"]:
                raise ValueError(f"{where}: is {a.shape[0]}x{a.shape[1]} pixels but its camera's resolution is "
                                 f"{c['resolution'][0]}x{c['resolution'][1]}")
            if image_size is not None and a.shape[:2] != (image_size, image_size):
                raise ValueError(f"{where}: is {a.shape[0]}x{a.shape[1]} pixels; the adapter takes {image_size}x{image_size} "
                                 "(resize the image and set its camera's resolution to match)")
            if row_i and a.shape != row_i[0].shape:
                raise ValueError(f"{where}: is {a.shape[0]}x{a.shape[1]}, the first view is {row_i[0].shape[0]}x{row_i[0].shape[1]}")
            row_i.append(a)
            row_c.append(c)
        out_i.append(np.stack(row_i))
        out_c.append(row_c)
    if any(x.shape != out_i[0].shape for x in out_i):
        raise ValueError("the clouds' views differ in size (one image size per batch)")
    ctr = torch.as_tensor(np.asarray(centre, dtype=np.float64)).reshape(-1, 3)
    sc = torch.as_tensor(np.asarray(scale, dtype=np.float64)).reshape(-1)
    if len(ctr) != len(out_i) or len(sc) != len(out_i):
        raise ValueError(f"views of {len(out_i)} clouds but {len(ctr)} centres and {len(sc)} scales")
    rot = None if rotation is None else torch.as_tensor(np.asarray(rotation, dtype=np.float64)).reshape(-1, 3, 3)
    return ViewBatch(torch.from_numpy(np.stack(out_i)), out_c, ctr, sc, rot)


def weights_checksum(state: dict[str, torch.Tensor]) -> str:
    """sha256 of a state dict's keys, shapes and float32 values (the identity of a base model's weights)."""
    h = hashlib.sha256()
    for k in sorted(state):
        v = state[k].detach().cpu().contiguous()
        v = v.float() if v.is_floating_point() else v
        h.update(f"{k}:{v.dtype}:{list(v.shape)};".encode())
        h.update(v.numpy().tobytes())
    return h.hexdigest()


class _Branch(nn.Module):
    """Cross-attention of the (normalised) landmark queries to the image tokens; zero output at init."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        nn.init.zeros_(self.attn.out.weight)
        nn.init.zeros_(self.attn.out.bias)

    def forward(self, image_tokens: torch.Tensor | tuple[torch.Tensor, torch.Tensor], h: torch.Tensor) -> torch.Tensor:
        """The branch's update of the queries ``h`` [B,Q,D]: ``image_tokens`` [B,T,D] (``values="tokens"``), or
        (keys [B,T,D], content [B,T,D]) (``values="content"``: values and output without bias, so zero content
        gives a zero update)."""
        if not isinstance(image_tokens, tuple):
            return self.attn(h, self.norm(image_tokens))
        keys, content = image_tokens
        a, (B, Q, D) = self.attn, h.shape
        heads = a.heads
        q = a.q(h).view(B, Q, heads, D // heads).transpose(1, 2)
        k = F.linear(self.norm(keys), a.kv.weight[:D], a.kv.bias[:D]).view(B, -1, heads, D // heads).transpose(1, 2)
        v = F.linear(content, a.kv.weight[D:]).view(B, -1, heads, D // heads).transpose(1, 2)
        y = F.scaled_dot_product_attention(q, k, v)
        return F.linear(y.transpose(1, 2).reshape(B, Q, D), a.out.weight)


class AdapterNet(nn.Module):
    """A frozen :class:`LandmarkNet` plus the image branches (see the module doc)."""

    def __init__(self, base: LandmarkNet, config: AdapterConfig, encoder_weights: str | Path | None = None) -> None:
        super().__init__()
        self.config = config
        self.base = base
        base.requires_grad_(False)
        D = base.config.dim
        self.encoder = build_image_encoder(config.encoder, config.cnn_widths, config.vit_config(), encoder_weights)
        if config.frozen_encoder:
            self.encoder.requires_grad_(False)
        self.proj = nn.Linear(self.encoder.out_dim, D)
        self.camera_embed = nn.Sequential(nn.Linear(6 + VIEW_VECTOR_DIM, D), nn.GELU(), nn.Linear(D, D))
        self.token_norm = nn.LayerNorm(D)
        self.branches = nn.ModuleList(_Branch(D, config.heads) for _ in range(base.config.decoder_depth))
        if config.offset_head:
            self.offset = nn.Linear(D, 3)
            nn.init.zeros_(self.offset.weight)
            nn.init.zeros_(self.offset.bias)

    def train(self, mode: bool = True) -> AdapterNet:
        super().train(mode)
        self.base.eval()
        if self.config.frozen_encoder:
            self.encoder.eval()
        return self

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, torch.Tensor]:
        """The adapter's own tensors only (everything outside ``base.``): the base is identified by its
        checksum, not stored again."""
        sd = super().state_dict(*args, **kwargs)
        prefix = kwargs.get("prefix", args[1] if len(args) > 1 else "") + "base."
        for k in [k for k in sd if k.startswith(prefix)]:
            del sd[k]
        return sd

    def load_state_dict(self, state: dict[str, torch.Tensor], strict: bool = True, assign: bool = False):
        """Load the adapter's tensors (a :meth:`state_dict`); the base keeps its own weights."""
        if any(k.startswith("base.") for k in state):
            raise ValueError("an adapter state holds no 'base.' tensors (the base is loaded on its own)")
        base = {f"base.{k}": v for k, v in self.base.state_dict().items()}
        return super().load_state_dict({**base, **state}, strict=strict, assign=assign)

    def adapter_state_dict(self) -> dict[str, torch.Tensor]:
        """The adapter's own tensors (everything outside ``base.``), as :meth:`state_dict`."""
        return self.state_dict()

    def trainable_parameters(self) -> list[tuple[str, nn.Parameter]]:
        return [(n, p) for n, p in self.named_parameters() if p.requires_grad]

    def _camera_features(self, views: ViewBatch, grid: tuple[int, int]) -> torch.Tensor:
        B, K = views.images.shape[:2]
        T = grid[0] * grid[1]
        feats = np.empty((B, K, T, 6 + VIEW_VECTOR_DIM), np.float32)
        for b in range(B):
            c, s = views.centre[b].numpy(), float(views.scale[b])
            R = None if views.rotation is None else views.rotation[b].numpy()
            for k, cam in enumerate(views.cameras[b]):
                feats[b, k, :, :6] = patch_rays(cam, grid, c, s, R)
                feats[b, k, :, 6:] = view_vector(cam, s, R)
        return torch.from_numpy(feats).view(B * K, T, -1)

    def encode_views(self, views: ViewBatch) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Image tokens [B, K*T, D] (encoder features + camera embedding, normalised); with ``values="content"``
        (keys, content): those tokens and the projected features minus a blank image's, each [B, K*T, D]."""
        B, K, H, W, _ = views.images.shape
        if K > self.config.max_views:
            raise ValueError(f"{K} views, more than the adapter's max_views ({self.config.max_views})")
        if (H, W) != (self.config.image_size, self.config.image_size):
            raise ValueError(f"images are {H}x{W} pixels; the adapter takes {self.config.image_size}x{self.config.image_size}")
        dev = self.proj.weight.device
        x = views.images.to(dev).reshape(B * K, H, W, 3).permute(0, 3, 1, 2).float() / 255.0
        content = self.config.values == "content"
        f = self.proj(self.encoder(x))  # [B*K,T,D]
        if content:  # what empty views give: the same call on zeros, so that a blank image's content is exactly zero
            blank = self.proj(self.encoder(torch.zeros_like(x)))
        cam = self._camera_features(views, self.encoder.grid(H, W)).to(dev)
        if cam.shape[1] != f.shape[1]:
            raise RuntimeError(f"image encoder gave {f.shape[1]} tokens, its grid says {cam.shape[1]}")
        keys = self.token_norm(f + self.camera_embed(cam)).reshape(B, K * f.shape[1], f.shape[2])
        if not content:
            return keys
        return keys, (f - blank).reshape(B, K * f.shape[1], f.shape[2])

    def forward(self, points: torch.Tensor, views: ViewBatch | None = None) -> LandmarkOutput:
        """Landmarks of ``points`` [B,N,3] (normalised frame) seen in ``views`` (None: the base model's output)."""
        with torch.no_grad():
            tokens, centres = self.base.encode(points)
        if views is None:
            return self.base.decode(tokens, centres)
        if views.images.shape[0] != points.shape[0]:
            raise ValueError(f"{points.shape[0]} clouds but views of {views.images.shape[0]}")
        img = self.encode_views(views)
        if not self.config.offset_head:
            return self.base.decode(tokens, centres, [functools.partial(b, img) for b in self.branches])
        final: dict[str, torch.Tensor] = {}  # the decoder's final queries, read where the base computes them
        hook = self.base.dec_norm.register_forward_hook(lambda mod, inp, out: final.__setitem__("q", out))
        try:
            if self.config.values == "content":  # the base's own final queries: the offset maps the branches' change
                with torch.no_grad():
                    self.base.decode(tokens, centres)
                q0 = final["q"]
            out = self.base.decode(tokens, centres, [functools.partial(b, img) for b in self.branches])
        finally:
            hook.remove()
        if self.config.values == "content":
            return dataclasses.replace(out, landmarks=out.landmarks + F.linear(final["q"] - q0, self.offset.weight))
        return dataclasses.replace(out, landmarks=out.landmarks + self.offset(final["q"]))


def save_adapter(path: str | Path, net: AdapterNet, meta: dict[str, Any], half: bool = True) -> Path:
    """The adapter's own weights and ``meta`` (with its config and the base's checksum) as one safetensors file."""
    from omnifit_model.net.weights import save_weights

    full = {**meta, "adapter": net.config.to_dict(), **base_provenance(net.base)}
    return save_weights(path, net.state_dict(), full, half=half, format=ADAPTER_FORMAT)


def base_provenance(base: LandmarkNet) -> dict[str, Any]:
    """What an adapter records about its base: the weights' checksum and the architecture."""
    return {"base_checksum": weights_checksum(base.state_dict()), "base_model": base.config.to_dict()}


def load_adapter(path: str | Path, base: LandmarkNet) -> tuple[AdapterNet, dict[str, Any]]:
    """(adapter in eval mode on ``base``, its metadata); refuses a file trained on another base."""
    from omnifit_model.net.weights import read_weights

    tensors, meta = read_weights(path, format=ADAPTER_FORMAT)
    want = meta.get("base_checksum")
    have = weights_checksum(base.state_dict())
    if want != have:
        raise ValueError(f"{path}: field 'base_checksum' is {str(want)[:12]}..., but the given base landmark model's weights "
                         f"hash to {have[:12]}...: this adapter was trained on another base model")
    if not isinstance(meta.get("adapter"), dict):
        raise ValueError(f"{path}: metadata field 'adapter' is missing")
    # files written before AdapterConfig.values existed (adapter-v1, adapter-v2) read the camera-embedded tokens
    cfg = AdapterConfig.from_dict({"values": "tokens", **meta["adapter"]}, f"{path}: adapter")
    from omnifit_model.net.build import load_matching

    net = AdapterNet(base, cfg)
    load_matching(net, tensors, path)
    return net.eval(), meta
