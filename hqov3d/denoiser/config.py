"""ACA Denoiser settings: model, diffusion, training and inference (paper defaults where it gives them)."""
from __future__ import annotations

from dataclasses import dataclass, field

from hqov3d.classes import BASE_CLASSES, NOVEL_CLASSES, SUPER_CATEGORIES, checked_priors, size_prior
from hqov3d.config import Settings, setting
from hqov3d.errors import ConfigError

#: Number of super categories in the paper (0 car/truck/construction vehicle, 1 bus/trailer, 2 barrier,
#: 3 motorcycle/bicycle, 4 pedestrian/traffic cone).
NUM_SUPER = 5


@dataclass
class BevConfig(Settings):
    """BEV grid over the LiDAR range: ``[-extent, extent]^2`` metres in ``cell``-metre cells, heights binned in
    ``z_bins`` slices between ``z_min`` and ``z_max`` (LiDAR frame)."""

    extent: float = setting(51.2, gt=0.0)
    cell: float = setting(0.4, gt=0.0)
    z_min: float = -3.0
    z_max: float = 2.0
    z_bins: int = setting(8, ge=1)
    # auto (0-255 or 0-1 by the frame's range), rank (per-frame quantile) or none
    intensity: str = setting("auto", choices=("auto", "rank", "none"))

    def check(self) -> None:
        if not self.z_min < self.z_max:
            raise ConfigError(f"z_min must be below z_max, got {self.z_min} and {self.z_max}")

    @property
    def size(self) -> int:
        return int(round(2 * self.extent / self.cell))

    @property
    def channels(self) -> int:
        return self.z_bins + 3  # height-slice occupancy, log point count, mean intensity, max height


@dataclass
class ModelConfig(Settings):
    """Network sizes. ``mode``: ``diffusion`` (HQ-OV3D) or ``direct`` (one-pass "Transformer-based refinement");
    ``super_category``: condition on the super category (False: timestep only, the paper's HQ-OV3D* ablation);
    ``box_points``: returns in each box's window the query also sees through a PointNet, in the box's frame
    (:mod:`hqov3d.denoiser.points`; 0: the BEV raster alone, as the paper)."""

    channels: int = setting(32, ge=1)
    d_model: int = setting(64, ge=1)
    heads: int = setting(4, ge=1)
    window: int = setting(9, ge=1)
    window_scale: float = setting(1.6, gt=0.0)
    window_margin: float = setting(1.0, ge=0.0)
    mode: str = setting("diffusion", choices=("diffusion", "direct"))
    super_category: bool = True
    box_points: int = setting(0, ge=0)

    def check(self) -> None:
        if self.d_model % self.heads:
            raise ConfigError(f"d_model ({self.d_model}) must be a multiple of heads ({self.heads})")


@dataclass
class DiffusionConfig(Settings):
    """Cosine schedule with ``steps`` = T = 1000; noise at step t is ``sqrt(1 - alpha_bar_t)`` times
    ``noise_scale`` (centre in prior sizes along / across the heading, bottom height in metres, log size, yaw
    radians).
    Inference: DDIM from the proposal at ``t_start`` in ``ddim_steps`` deterministic steps (150 / 2: chosen on
    held-out synthetic scenes; ``bench/denoiser.py`` sweeps them)."""

    steps: int = setting(1000, ge=1)
    noise_scale: tuple[float, ...] = setting((0.5, 0.5, 0.15, 0.3, 0.3, 0.3, 0.6), ge=0.0, length=7)
    t_start: int = setting(150, ge=1)
    ddim_steps: int = setting(2, ge=1)

    def check(self) -> None:
        if self.t_start > self.steps:
            raise ConfigError(f"t_start must be <= steps ({self.steps}), got {self.t_start}")


@dataclass
class TrainConfig(Settings):
    """Paper: AdamW, lr 1e-4, weight decay 0.01, 20 epochs, batch 4 (on nuScenes' 28k frames). A small dataset
    needs a higher rate and more epochs: ``configs/denoiser_cpu.toml`` is the demo's.

    ``t_max``: training steps are drawn from [1, t_max]; inference starts at ``diffusion.t_start`` below it, and
    the noisiest steps would only teach the network to guess at boxes outside its window.
    ``prior_jitter``: each training box sees its class prior scaled by ``exp(N(0, prior_jitter))`` per dimension.
    Novel classes come with guessed priors (the paper's are GPT-4's, off by 10-40 % for some classes); a network
    that could trust base-class priors would learn to pull every size to its prior instead of reading it off the
    returns.
    ``proposal_pairs``: also train on the proposal generator's own boxes of base-class objects (IMCV with GT2D
    boxes of the base classes, :mod:`hqov3d.pipeline.train`), each at step ``diffusion.t_start`` where inference
    starts, plus ``proposal_pairs - 1`` copies jittered by noise of a step in [1, t_start]; false proposals teach the
    IoU head a 0. ``proposal_min_iou``: the BEV IoU a proposal needs with a base box to be that box's.
    """

    epochs: int = setting(20, ge=1)
    batch_frames: int = setting(4, ge=1)
    lr: float = setting(1e-4, gt=0.0)
    weight_decay: float = setting(0.01, ge=0.0)
    noisy_copies: int = setting(8, ge=1)
    t_max: int = setting(600, ge=1)
    augment: bool = True
    augment_shift: float = setting(2.0, ge=0.0)
    init_from: str | None = None  # a train-denoiser folder whose weights start the run (fine-tuning)
    point_dropout: float = setting(0.0, ge=0.0, lt=1.0)
    beam_dropout: float = setting(0.0, ge=0.0, lt=1.0)
    range_thinning: float = setting(0.0, ge=0.0)
    prior_jitter: float = setting(0.15, ge=0.0)
    proposal_pairs: int = setting(0, ge=0)  # copies of each base-class IMCV proposal per frame (0: noise around GT)
    proposal_min_iou: float = setting(0.1, ge=0.0, le=1.0)
    max_boxes_per_frame: int = setting(64, ge=1)
    min_points: int = setting(3, ge=0)
    iou_loss_weight: float = setting(1.0, ge=0.0)
    grad_clip: float = setting(5.0, gt=0.0)
    seed: int = 0
    device: str = "cpu"
    num_workers: int = setting(0, ge=0)

    def check(self) -> None:
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"device must be cpu or cuda, got {self.device!r}")


@dataclass
class DenoiserConfig(Settings):
    """Everything the denoiser needs; the checkpoint stores it next to the weights.

    Attributes:
        base_classes: the annotated classes it learns from (paper split); novel_classes must not appear in them.
        super_categories: class -> super category; classes not listed map by their size prior's nearest class.
        iou_weight: fused score = iou_weight * predicted IoU + (1 - iou_weight) * 2D score (paper: 0.6).
    """

    base_classes: tuple[str, ...] = BASE_CLASSES
    novel_classes: tuple[str, ...] = NOVEL_CLASSES
    super_categories: dict[str, int] = field(default_factory=lambda: dict(SUPER_CATEGORIES))
    priors: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    bev: BevConfig = field(default_factory=BevConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    iou_weight: float = setting(0.6, ge=0.0, le=1.0)

    def check(self) -> None:
        leak = set(self.base_classes) & set(self.novel_classes)
        if leak:
            raise ConfigError(f"classes cannot be both base and novel: {sorted(leak)}")
        self.priors = checked_priors(self.priors)  # overrides of PRIORS
        self.super_categories = {**SUPER_CATEGORIES, **self.super_categories}
        bad = {k: v for k, v in self.super_categories.items() if not 0 <= v < NUM_SUPER}
        if bad:
            raise ConfigError(f"super categories must lie in 0..{NUM_SUPER - 1}: {bad}")

    def prior(self, cls: str):
        """(3,) size prior: an override in ``priors``, else the built-in one (:func:`hqov3d.classes.size_prior`)."""
        return size_prior(cls, self.priors)

    def super_category(self, cls: str, size=None) -> int:
        """The class's super category; an unlisted class takes that of the class whose size prior is nearest to its
        own (``size``: the (3,) size a run gave it; default its prior)."""
        import numpy as np

        from hqov3d.classes import to_nuscenes_name

        for key in (cls, to_nuscenes_name(cls)):
            if key in self.super_categories:
                return self.super_categories[key]
        mine = np.log(self.prior(cls) if size is None else np.asarray(size, dtype=np.float64))
        known = [(np.abs(np.log(self.prior(k)) - mine).sum(), v) for k, v in self.super_categories.items()]
        return min(known)[1]
