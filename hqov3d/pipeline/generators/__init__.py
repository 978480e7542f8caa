"""The box generators ``hqov3d propose --method`` chooses between, behind one interface
(:class:`~hqov3d.pipeline.generators.base.BoxGenerator`): IMCV (HQ-OV3D), the official Find n' Propagate box
seeker and its ray variant. Each holds its own settings; :func:`make_generator` builds the configured one."""
from __future__ import annotations

from hqov3d.baseline import BaselineConfig
from hqov3d.localizer import LocalizerConfig
from hqov3d.pipeline.generators.base import STAGES, BoxGenerator, FrameInput, detection_view, timer
from hqov3d.pipeline.generators.findnprop import OfficialFindNPropagate, RayFindNPropagate
from hqov3d.pipeline.generators.imcv import IMCVGenerator
from hqov3d.selector import SelectorConfig
from hqov3d.selector.sizes import SizeConfig

#: ``--method`` name -> the generator it builds.
METHODS = ("imcv", "baseline", "baseline-ray")


def make_generator(method: str, localizer: LocalizerConfig, selector: SelectorConfig, baseline: BaselineConfig,
                   nms_iou: float, sizes: SizeConfig | None = None) -> BoxGenerator:
    """The generator of ``method`` with the settings it uses."""
    if method == "imcv":
        return IMCVGenerator(localizer, selector, nms_iou, sizes)
    if method == "baseline":
        return OfficialFindNPropagate(baseline)
    if method == "baseline-ray":
        return RayFindNPropagate(baseline, nms_iou)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")


__all__ = ["METHODS", "STAGES", "BoxGenerator", "FrameInput", "IMCVGenerator", "OfficialFindNPropagate",
           "RayFindNPropagate", "detection_view", "make_generator", "timer"]
