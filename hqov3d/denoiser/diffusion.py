"""The diffusion process on box states (paper: DDIM over box residuals, cosine schedule, T = 1000).

Forward (training): ``x_t = x_0 (+) n_t * eps`` with ``eps ~ N(0, I)`` in the tangent space of
:mod:`.boxcodec`, ``n_t = sqrt(1 - alpha_bar_t) * noise_scale`` and the cosine schedule of Nichol & Dhariwal
(offset 0.008). The network predicts the residual from ``x_t`` back to ``x_0``.

Reverse (inference), deterministic DDIM (eta = 0): from ``x_t`` the prediction ``x0_hat = x_t (+) residual`` gives the
implied noise direction ``x_t (-) x0_hat``; the next state keeps that direction scaled by ``n_t' / n_t``:
``x_t' = x0_hat (+) (n_t' / n_t) (x_t (-) x0_hat)``, ending at ``x0_hat`` when ``t' = 0``. The proposal is taken as
``x_{t_start}``: a box with unknown systematic error (paper eq. 9).
"""
from __future__ import annotations

import math

import torch


def cosine_alpha_bar(steps: int, offset: float = 0.008) -> torch.Tensor:
    """(steps + 1,) alpha_bar_t for t = 0..steps (alpha_bar_0 = 1)."""
    t = torch.arange(steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + offset) / (1 + offset) * math.pi / 2) ** 2
    return (f / f[0]).clamp(min=1e-8).float()


def noise_level(alpha_bar: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(B,) ``sqrt(1 - alpha_bar_t)`` for integer steps (B,)."""
    return torch.sqrt((1 - alpha_bar[t]).clamp(min=0.0))


def ddim_timesteps(t_start: int, steps: int) -> list[int]:
    """Descending timesteps from ``t_start`` to 0 in ``steps`` jumps (the first is ``t_start``, the last 0)."""
    if steps < 1 or t_start < 1:
        raise ValueError(f"need ddim steps >= 1 and t_start >= 1, got {steps}, {t_start}")
    return [int(round(t_start * (1 - k / steps))) for k in range(steps + 1)]
