"""The ACA Denoiser network (paper, "Diffusion-Based Refinement").

* BEV features: the rasterised point cloud (:mod:`.bev`) through a small 2D CNN (stride 2).
* Query: the local BEV feature, concatenated with the box encoder's ``phi_box(b)`` (paper eq. 11). The local
  feature is the CNN feature bilinearly sampled at the box centre plus an MLP over the whole local window (below)
  flattened: with it the network sees at once where the returns sit relative to the box, which a single attention
  query only learns after many steps.
* Cross-attention of the query to a local window of the BEV map: a ``window x window`` grid of features sampled in
  the box's own frame over ``window_scale`` x its size plus a margin (raw BEV cells and CNN features, with each
  sample's position in the box) - the affordable form of attending to the global map (paper eq. 12).
* Box points (``model.box_points > 0``): the returns in the window in the box's frame (:mod:`.points`) through a
  shared MLP and a max-pool, joined to the query: exact positions where the raster has 0.4 m cells.
* Conditioning: sinusoidal timestep embedding and a learned super-category embedding -> MLP -> FiLM (gamma, beta)
  on the attended query (paper eqs. 13-14).
* Heads: the residual (8 numbers, :mod:`.boxcodec`), an IoU logit (the IoU-aware confidence branch: the IoU the
  corrected box will reach) and a quality logit (the IoU of the box as given): refinement's gate compares the
  proposal's quality with the refined box's, which the first head cannot tell apart near the identity.
Tensors: BEV (F, C_in, H, W); boxes (B, 7) with ``frame`` (B,) indexing F; priors (B, 3); t (B,); supers (B,).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from hqov3d.denoiser.boxcodec import encode
from hqov3d.denoiser.config import NUM_SUPER, DenoiserConfig
from hqov3d.denoiser.points import POINT_FEATURES


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) integer steps -> (B, dim) sinusoidal embedding."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.sin(args), torch.cos(args)], dim=1)


def _mlp(*sizes: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.GELU()]
    return nn.Sequential(*layers[:-1])


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
                         nn.GroupNorm(4, cout), nn.ReLU(inplace=True))


class AcaDenoiser(nn.Module):
    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        m, cin = cfg.model, cfg.bev.channels
        self.cfg = cfg
        self.backbone = nn.Sequential(_conv(cin, 16), _conv(16, m.channels, 2), _conv(m.channels, m.channels))
        d = m.d_model
        self.box_encoder = _mlp(8, d // 2, d // 2)
        self.token = nn.Linear(m.channels + cin + 2, d)
        self.window_squeeze = nn.Linear(m.channels + cin + 2, 8)
        self.window_encoder = _mlp(8 * m.window * m.window, d, d)
        self.point_encoder = _mlp(POINT_FEATURES, d // 2, d, d) if m.box_points > 0 else None
        self.query = nn.Linear(m.channels + d + d // 2 + (d + 1 if m.box_points > 0 else 0), d)
        self.attention = nn.MultiheadAttention(d, m.heads, batch_first=True)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = _mlp(d, 2 * d, d)
        self.time = _mlp(d, d, d)
        self.super_embedding = nn.Embedding(NUM_SUPER, d)
        self.film = _mlp(2 * d, d, 2 * d)
        self.head = _mlp(d, d, 8)
        self.iou_head = _mlp(d, d // 2, 1)
        self.quality_head = _mlp(d, d // 2, 1)
        # Start as the identity refinement: zero residual, yaw change (sin 0, cos 1).
        nn.init.zeros_(self.head[-1].weight)
        with torch.no_grad():
            self.head[-1].bias.copy_(torch.tensor([0, 0, 0, 0, 0, 0, 0, 1.0]))
        u = torch.linspace(-1, 1, m.window)
        grid_v, grid_u = torch.meshgrid(u, u, indexing="ij")
        self.register_buffer("window_uv", torch.stack([grid_u.reshape(-1), grid_v.reshape(-1)], 1), persistent=False)

    def features(self, bev: torch.Tensor) -> torch.Tensor:
        """(F, C_in, H, W) -> (F, C, H/2, W/2) BEV features."""
        return self.backbone(bev)

    def _sample(self, maps: torch.Tensor, frame: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
        """Bilinear samples of (F, C, H, W) maps at (B, K, 2) LiDAR positions of frames (B,) -> (B, K, C).

        One ``grid_sample`` over all frames: each frame's boxes, in their order, fill its row of an (F, B_max, K, 2)
        grid, padded with positions off the map (zeros, no gradient). Every sample and every gradient sum is the
        one a call per frame computes, without a call, a mask and a map-sized gradient buffer per frame."""
        extent = self.cfg.bev.extent
        grid = xy / extent  # x -> width, y -> height
        if len(frame) == 0:
            return maps.new_zeros((0, xy.shape[1], maps.shape[1]))
        if maps.shape[0] == 1:
            return F.grid_sample(maps, grid[None], mode="bilinear", padding_mode="zeros",
                                 align_corners=False)[0].permute(1, 2, 0)
        order = torch.argsort(frame, stable=True)
        counts = torch.bincount(frame, minlength=maps.shape[0])
        starts = torch.cumsum(counts, 0) - counts
        slot = torch.empty_like(frame)
        slot[order] = torch.arange(len(frame), device=frame.device) - starts[frame[order]]
        width = int(counts.max())
        padded = grid.new_full((maps.shape[0], width, xy.shape[1], 2), 4.0)  # outside [-1, 1]: sampled as zeros
        padded[frame, slot] = grid
        out = F.grid_sample(maps, padded, mode="bilinear", padding_mode="zeros", align_corners=False)
        return out.permute(0, 2, 3, 1)[frame, slot]

    def forward(self, bev: torch.Tensor, frame: torch.Tensor, boxes: torch.Tensor, priors: torch.Tensor,
                t: torch.Tensor, supers: torch.Tensor, feats: torch.Tensor | None = None,
                points: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Residual (B, 8), IoU logit (B,) of the corrected box and quality logit (B,) of the given box, for boxes
        (B, 7) at steps t (B,) of frames (B,).

        ``feats`` are ``features(bev)`` when the caller already has them (several DDIM steps on one frame);
        ``points``: (B, K, POINT_FEATURES) box-frame features and (B, K) validity
        (:func:`hqov3d.denoiser.points.box_point_features`), needed when ``model.box_points > 0``."""
        m = self.cfg.model
        if feats is None:
            feats = self.features(bev)
        centre = self._sample(feats, frame, boxes[:, None, :2])[:, 0]
        half = torch.stack([m.window_scale * boxes[:, 3] + m.window_margin,
                            m.window_scale * boxes[:, 4] + m.window_margin], 1) / 2
        local = self.window_uv[None] * half[:, None, :]  # (B, K, 2) in the box frame
        c, s = torch.cos(boxes[:, 6])[:, None], torch.sin(boxes[:, 6])[:, None]
        xy = torch.stack([boxes[:, 0:1] + c * local[..., 0] - s * local[..., 1],
                          boxes[:, 1:2] + s * local[..., 0] + c * local[..., 1]], -1)
        tokens = torch.cat([self._sample(feats, frame, xy), self._sample(bev, frame, xy),
                            self.window_uv[None].expand(len(boxes), -1, -1)], -1)
        window = self.window_encoder(self.window_squeeze(tokens).flatten(1))
        parts = [centre, window, self.box_encoder(encode(boxes, priors, self.cfg.bev.extent))]
        if self.point_encoder is not None:
            if points is None:
                raise ValueError("this model reads the points in each box's window: pass points=")
            pf, valid = points
            enc = self.point_encoder(pf).masked_fill(~valid[..., None], float("-inf")).amax(1)
            parts += [torch.where(torch.isfinite(enc), enc, torch.zeros_like(enc)),
                      torch.log1p(valid.sum(1, keepdim=True).float()) / 5]
        q = self.query(torch.cat(parts, 1))
        kv = self.token(tokens)
        attended, _ = self.attention(q[:, None], kv, kv, need_weights=False)
        f = self.norm1(q + attended[:, 0])
        f = self.norm2(f + self.ffn(f))
        t_emb = self.time(timestep_embedding(t, m.d_model))
        if m.mode == "direct":
            t_emb = torch.zeros_like(t_emb)  # one pass, no notion of a step
        s_emb = self.super_embedding(supers) if m.super_category else torch.zeros_like(t_emb)
        gamma, beta = self.film(torch.cat([t_emb, s_emb], 1)).chunk(2, dim=1)
        f = f * (1 + gamma) + beta
        return self.head(f), self.iou_head(f)[:, 0], self.quality_head(f)[:, 0]
