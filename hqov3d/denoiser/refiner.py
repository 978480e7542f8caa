"""Inference: DDIM refinement of proposals and the IoU-aware fused confidence (paper eq. 10 and the Appendix)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hqov3d.denoiser.bev import frame_bev
from hqov3d.denoiser.boxcodec import apply_tangent, residual_to_tangent, tangent_between
from hqov3d.denoiser.checkpoint import load_model
from hqov3d.denoiser.diffusion import cosine_alpha_bar, ddim_timesteps, noise_level
from hqov3d.denoiser.points import FramePoints, box_point_features


class Refiner:
    """A trained denoiser ready to refine boxes.

    Args:
        checkpoint: folder written by ``train-denoiser``.
        device: torch device.
        t_start, ddim_steps: override the checkpoint's inference schedule.
        iou_weight: fused score = w * predicted IoU + (1 - w) * 2D score (paper: 0.6).
        gate: keep a proposal unrefined unless the network rates its refined box higher (both rated by the quality
            head, the IoU of a box as given, at ``t_start``): refinement then never trades a box for one the model
            itself expects to be worse; the kept box's quality is its predicted IoU.
        fuse_with: what the predicted IoU is fused with: ``proposal`` (the proposal's own confidence, which
            carries the generator's evidence; the default: it ranked better on every real held-out set) or ``2d``
            (the detector's score, the paper's; with GT2D it is 1 for every box).
    """

    def __init__(self, checkpoint: str | Path, device: str = "cpu", t_start: int | None = None,
                 ddim_steps: int | None = None, iou_weight: float | None = None, gate: bool = True,
                 fuse_with: str = "proposal"):
        self.model, self.cfg, self.meta = load_model(Path(checkpoint), device)
        self.device = torch.device(device)
        d = self.cfg.diffusion
        self.t_start = d.t_start if t_start is None else int(t_start)
        self.steps = 1 if self.cfg.model.mode == "direct" else (d.ddim_steps if ddim_steps is None else int(ddim_steps))
        self.iou_weight = self.cfg.iou_weight if iou_weight is None else float(iou_weight)
        if not 0.0 <= self.iou_weight <= 1.0:
            raise ValueError(f"iou_weight must lie in [0, 1], got {self.iou_weight}")
        self.alpha_bar = cosine_alpha_bar(d.steps).to(self.device)
        self.gate = bool(gate)
        if fuse_with not in ("2d", "proposal"):
            raise ValueError(f"fuse_with must be '2d' or 'proposal', got {fuse_with!r}")
        self.fuse_with = fuse_with

    @torch.no_grad()
    def refine(self, frame, boxes: np.ndarray, names: list[str], scores_2d: np.ndarray,
               priors: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Refine one frame's (K, 7) boxes of classes ``names`` with 2D scores (K,). ``priors``: class -> (3,) size
        the run used for it (a measured size, a class the checkpoint's config does not know); else the config's.

        Returns:
            boxes (K, 7), predicted IoU (K,), fused confidence (K,) and (K,) which boxes are refined ones (all but
            those the gate kept as proposed).
        """
        if len(boxes) == 0:
            return np.zeros((0, 7)), np.zeros(0), np.zeros(0), np.zeros(0, bool)
        dev = self.device
        bev = torch.from_numpy(frame_bev(frame, self.cfg.bev))[None].to(dev)
        feats = self.model.features(bev)
        x = torch.as_tensor(np.asarray(boxes), dtype=torch.float32, device=dev)
        sizes = [np.asarray(priors[n]) if priors and n in priors else self.cfg.prior(n) for n in names]
        supers = torch.as_tensor([self.cfg.super_category(n, s) for n, s in zip(names, sizes)], dtype=torch.long,
                                 device=dev)
        priors = torch.as_tensor(np.array(sizes), dtype=torch.float32, device=dev)
        frame_idx = torch.zeros(len(x), dtype=torch.long, device=dev)
        m = self.cfg.model
        frame_points = [FramePoints(frame.xyz)] if m.box_points > 0 else None

        def run(b, steps):
            pts = None if frame_points is None else box_point_features(
                frame_points, frame_idx, b, m.window_scale, m.window_margin, m.box_points)
            return self.model(bev, frame_idx, b, priors, steps, supers, feats=feats, points=pts)
        schedule = ddim_timesteps(self.t_start, self.steps)
        iou_logit = torch.zeros(len(x), device=dev)
        for t, t_next in zip(schedule[:-1], schedule[1:]):
            steps = torch.full((len(x),), t, dtype=torch.long, device=dev)
            residual, iou_logit, _ = run(x, steps)
            x0 = apply_tangent(x, residual_to_tangent(residual), priors)
            if t_next == 0:
                x = x0
            else:  # deterministic DDIM: keep the implied noise direction, shrink it to the next level
                ratio = noise_level(self.alpha_bar, torch.tensor([t_next], device=dev)) / \
                    noise_level(self.alpha_bar, torch.tensor([t], device=dev))
                x = apply_tangent(x0, tangent_between(x0, x, priors) * ratio, priors)
        iou = torch.sigmoid(iou_logit).cpu().numpy().astype(np.float64)
        out = x.cpu().double().numpy()
        refined = np.ones(len(out), bool)
        if self.gate:  # the quality head rates each box as given, both at the step proposals start from
            at = torch.full((len(x),), self.t_start, dtype=torch.long, device=dev)
            start = torch.as_tensor(np.asarray(boxes), dtype=torch.float32, device=dev)
            rate = [torch.sigmoid(run(b, at)[2]).cpu().numpy().astype(np.float64) for b in (start, x)]
            refined = rate[1] > rate[0]
            out = np.where(refined[:, None], out, np.asarray(boxes, dtype=np.float64))
            iou = np.where(refined, rate[1], rate[0])
        fused = self.iou_weight * iou + (1 - self.iou_weight) * np.asarray(scores_2d, dtype=np.float64)
        return out, iou, fused, refined
