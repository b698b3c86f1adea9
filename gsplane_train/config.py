"""Training configuration and presets (no torch needed to read them, so the command line lists them cheaply).

Presets: ``cpu-small`` (this machine, minutes: images downscaled to at most 160 px wide, 1300
iterations, at most 25k Gaussians), ``paper`` (a GPU: 30k iterations, densification from 500
to 15k every 100, DGR 50 iterations before each densification and 100 at 20k) and ``smoke`` (a
few iterations, for tests).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["Schedule", "TrainConfig", "PRESETS", "PRESET_NOTES", "CPU_SMALL_SCHEDULE", "BASES"]

BASES = ("3dgs", "2dgs")


@dataclass(frozen=True)
class Schedule:
    """Iteration schedule (the paper's for 30k iterations; :meth:`scaled` for other lengths).

    Attributes
    ----------
    iterations
        total iterations.
    densify_from
        first densification step.
    densify_until
        last densification step.
    densify_every
        densify every this many iterations.
    reset_every
        opacity reset period (within the densification range).
    dgr_window
        DGR phase length before each densification step (paper: 50 of every 100).
    dgr_late_at
        start of the late DGR phase (paper: 20k).
    dgr_late_window
        its length (paper: 100).
    """

    iterations: int = 30_000
    densify_from: int = 500
    densify_until: int = 15_000
    densify_every: int = 100
    reset_every: int = 3_000
    dgr_window: int = 50
    dgr_late_at: int = 20_000
    dgr_late_window: int = 100

    def scaled(self, iterations: int) -> Schedule:
        """The same schedule stretched to ``iterations`` (periods kept at 10 iterations or more)."""
        f = iterations / self.iterations
        every = max(10, round(self.densify_every * f))
        return Schedule(
            iterations,
            max(1, round(self.densify_from * f)),
            max(2, round(self.densify_until * f)),
            every,
            max(every * 3, round(self.reset_every * f)),
            max(1, min(every, round(self.dgr_window * f))),
            round(self.dgr_late_at * f),
            max(1, round(self.dgr_late_window * f)),
        )

    def densify_now(self, step: int) -> bool:
        return self.densify_from <= step <= self.densify_until and step % self.densify_every == 0

    def dgr_active(self, step: int) -> bool:
        """True inside a DGR phase: the window before a densification step, or the late window."""
        nxt = ((step + self.densify_every - 1) // self.densify_every) * self.densify_every
        if self.densify_from <= nxt <= self.densify_until and nxt - step < self.dgr_window:
            return True
        return self.dgr_late_at <= step < self.dgr_late_at + self.dgr_late_window

    def dgr_ends(self, step: int) -> bool:
        return self.densify_now(step) or step == self.dgr_late_at + self.dgr_late_window - 1


# the cpu-small preset's 1300 iterations
CPU_SMALL_SCHEDULE = Schedule(1300, 100, 850, 50, 500, 25, 950, 50)


@dataclass(frozen=True)
class TrainConfig:
    """Training options.

    Attributes
    ----------
    schedule
        iterations, densification and DGR schedule (``iterations`` reads it).
    max_width
        images are downscaled to at most this width (0 = full resolution).
    lr_xyz
        initial learning rate of free centres, times the scene extent (decays to 1% at the end).
    lr_basis
        basis points' learning rate relative to the centres' (the paper: lower).
    lr_scale, lr_quat, lr_opacity, lr_color
        as 3DGS.
    lambda_dssim
        weight of D-SSIM.
    depth_weight
        weight of the depth L1 when depth maps exist (0 = photometric only).
    planar
        use the structured planar representation (False: every Gaussian free; the ablation).
    dgr
        run the Dynamic Gaussian Re-classifier.
    grad_threshold
        densification gradient threshold.
    max_gaussians
        densification cap.
    test_every
        every n-th view is held out (0 = train on all).
    background
        colour behind the Gaussians in training and evaluation: ``"mean"`` (the training
        images' mean colour: a held-out view sees parts no training view saw, and black there costs
        several dB on real captures), ``"black"`` or ``"white"`` (3DGS's two).
    checkpoint_every
        save a checkpoint every n iterations (0 = only at the end).
    basis
        the Gaussian basis: ``"3dgs"`` (3D Gaussians, Kerbl et al. 2023) or ``"2dgs"`` (2D Gaussian surfels, Huang
        et al. 2024: ray-surfel depth, a planar surfel's normal is its plane's; :mod:`gsplane_train.surfels`).
    lambda_dist
        2DGS: weight of the depth-distortion loss; 0 (off) on the short CPU schedules, the paper's 100 for unbounded
        scenes (a room seen from inside) in the ``paper`` preset.  2DGS starts it at 3k of 30k iterations, when
        the surfels have formed; at 10% of cpu-small's 1300 they have not, and the loss leaves them less opaque:
        on the 64-view tiny room, held-out coverage 0.74 against 0.84 and TSDF F@5cm 0.936 against 0.986
        (BENCHMARKS.md, *Training*).
    lambda_normal
        2DGS: weight of the normal-consistency loss (the paper's 0.05).
    dist_from, normal_from
        2DGS: the two losses start at these fractions of the iterations (2DGS: 3k and 7k of 30k).
    backend
        renderer, ``"torch"`` or ``"gsplat"``.
    device
        torch device.
    seed
        random seed.
    """

    schedule: Schedule = CPU_SMALL_SCHEDULE
    max_width: int = 160
    lr_xyz: float = 1.6e-4
    lr_basis: float = 0.1
    lr_scale: float = 5e-3
    lr_quat: float = 1e-3
    lr_opacity: float = 5e-2
    lr_color: float = 2.5e-3
    lambda_dssim: float = 0.2
    depth_weight: float = 0.1
    planar: bool = True
    dgr: bool = True
    grad_threshold: float = 0.0002
    max_gaussians: int = 25_000
    test_every: int = 8
    background: str = "mean"
    checkpoint_every: int = 500
    basis: str = "3dgs"
    lambda_dist: float = 0.0
    lambda_normal: float = 0.05
    dist_from: float = 0.1
    normal_from: float = 7 / 30
    backend: str = "torch"
    device: str = "cpu"
    seed: int = 0

    @property
    def iterations(self) -> int:
        return self.schedule.iterations

    def with_iterations(self, iterations: int) -> TrainConfig:
        """The same configuration with its schedule stretched to ``iterations``."""
        return replace(self, schedule=self.schedule.scaled(iterations))


PRESETS = {
    "cpu-small": TrainConfig(),
    "paper": TrainConfig(
        schedule=Schedule(),
        max_width=0,
        max_gaussians=6_000_000,
        checkpoint_every=5_000,
        backend="gsplat",
        device="cuda",
        depth_weight=0.0,
        lambda_dist=100.0,
    ),
    "smoke": TrainConfig(
        schedule=Schedule(
            12,
            densify_from=4,
            densify_until=8,
            densify_every=4,
            reset_every=12,
            dgr_window=2,
            dgr_late_at=9,
            dgr_late_window=2,
        ),
        max_width=64,
        checkpoint_every=6,
        max_gaussians=20_000,
    ),  # fmt: skip
}

# one line per preset, for the command line's help
PRESET_NOTES = {
    "cpu-small": "this machine, minutes",
    "paper": "GPU, 30k iterations",
    "smoke": "a few iterations",
}
