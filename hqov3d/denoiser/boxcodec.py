"""Box states of the denoiser, relative to the class prior so one network serves cars and cones.

A *residual* between two boxes is 8 numbers, expressed in the first box's own frame: the centre offset along its
heading and across it, divided by the prior's length and width; the change of the box's *bottom* height in metres;
the log size ratios; and the yaw change as (sin, cos). The bottom, not the centre, moves vertically, and in metres:
every class stands on the same road, so what the network learns about where a car's bottom sits holds for a
truck's, while a car-sized centre offset scaled by a truck's height would sink the truck. A *tangent* is the same with
the yaw change as one angle (7 numbers): Gaussian noise lives there. The box encoder sees ``[x / E, y / E, z / 3, log(l
/ l_p), log(w / w_p), log(h / h_p), sin yaw, cos yaw]`` with E the BEV extent. Tensors are (B, 7) boxes, (B, 3) priors.
"""
from __future__ import annotations

import torch


def encode(boxes: torch.Tensor, priors: torch.Tensor, extent: float) -> torch.Tensor:
    """(B, 7) boxes -> (B, 8) encoder input."""
    return torch.cat([boxes[:, 0:2] / extent, boxes[:, 2:3] / 3.0, torch.log(boxes[:, 3:6] / priors),
                      torch.sin(boxes[:, 6:7]), torch.cos(boxes[:, 6:7])], dim=1)


def apply_tangent(boxes: torch.Tensor, tangent: torch.Tensor, priors: torch.Tensor) -> torch.Tensor:
    """Move (B, 7) boxes by (B, 7) tangents (see module docstring)."""
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    du, dv, dz = tangent[:, 0] * priors[:, 0], tangent[:, 1] * priors[:, 1], tangent[:, 2]
    x = boxes[:, 0] + c * du - s * dv
    y = boxes[:, 1] + s * du + c * dv
    size = boxes[:, 3:6] * torch.exp(tangent[:, 3:6])
    z = boxes[:, 2] - boxes[:, 5] / 2 + dz + size[:, 2] / 2
    yaw = torch.atan2(torch.sin(boxes[:, 6] + tangent[:, 6]), torch.cos(boxes[:, 6] + tangent[:, 6]))
    return torch.cat([torch.stack([x, y, z], 1), size, yaw[:, None]], dim=1)


def tangent_between(a: torch.Tensor, b: torch.Tensor, priors: torch.Tensor) -> torch.Tensor:
    """(B, 7) tangents t with ``apply_tangent(a, t) == b``."""
    c, s = torch.cos(a[:, 6]), torch.sin(a[:, 6])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    du, dv = c * dx + s * dy, -s * dx + c * dy
    dyaw = torch.atan2(torch.sin(b[:, 6] - a[:, 6]), torch.cos(b[:, 6] - a[:, 6]))
    bottom_a, bottom_b = a[:, 2] - a[:, 5] / 2, b[:, 2] - b[:, 5] / 2
    return torch.stack([du / priors[:, 0], dv / priors[:, 1], bottom_b - bottom_a,
                        torch.log(b[:, 3] / a[:, 3]), torch.log(b[:, 4] / a[:, 4]), torch.log(b[:, 5] / a[:, 5]),
                        dyaw], dim=1)


def tangent_to_residual(tangent: torch.Tensor) -> torch.Tensor:
    """(B, 7) tangent -> (B, 8) residual (yaw as sin, cos)."""
    return torch.cat([tangent[:, :6], torch.sin(tangent[:, 6:7]), torch.cos(tangent[:, 6:7])], dim=1)


def residual_to_tangent(residual: torch.Tensor) -> torch.Tensor:
    """(B, 8) residual -> (B, 7) tangent."""
    return torch.cat([residual[:, :6], torch.atan2(residual[:, 6:7], residual[:, 7:8])], dim=1)
