"""Constants and outputs of the world model: :class:`ChannelParams` and :class:`ChannelTerms`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ckmtool.errors import UserError
from ckmtool.materials import ITU_P2040

__all__ = ["DIFFRACTION_METHODS", "KNIFE_EDGE", "ChannelOptions", "ChannelParams", "ChannelTerms"]

DIFFRACTION_METHODS = ("epstein", "deygout", "utd")
"""How the buildings diffract (``ChannelOptions.diffraction``, docs/channel.md): knife edges summed
(Epstein-Peterson) or by Deygout's construction, or the clear single-edge UTD rays (``utd``)."""


@dataclass(frozen=True)
class ChannelOptions:
    """Switches of the world channel model: which physics a :class:`~ckmtool.channel.World` adds.

    The defaults are the project's world (``params.yaml`` ``base.channel``; a test keeps the two
    equal); :data:`KNIFE_EDGE` is the simpler knife-edge world.
    """

    shadowing: bool = True
    """Spatially consistent log-normal shadowing."""
    vegetation: bool = True
    """Foliage loss through plant boxes."""
    ground_reflection: bool = True
    """Add a ground-reflected ray (two-ray power sum)."""
    wall_reflections: bool = True
    """Add the first-order specular reflections off building walls (image method, power sum)."""
    double_wall_reflections: bool = False
    """Add the second-order specular reflections too, off two walls (a street canyon's; image
    method, power sum; needs ``wall_reflections``)."""
    diffraction: str = "utd"
    """Buildings on a ray: epstein (sum of knife-edge losses), deygout (main edge + sub-paths) or utd
    (clear single-edge UTD rays round corners and roof edges, deygout where a link has none)."""

    def __post_init__(self):
        if self.double_wall_reflections and not self.wall_reflections:
            raise UserError("channel.double_wall_reflections needs channel.wall_reflections")
        if self.diffraction not in DIFFRACTION_METHODS:
            raise UserError(
                f"channel.diffraction must be one of {DIFFRACTION_METHODS}, got {str(self.diffraction)[:40]!r}"
            )


KNIFE_EDGE = ChannelOptions(ground_reflection=False, wall_reflections=False, diffraction="epstein")
"""The knife-edge world: shadowing and foliage, buildings as summed knife edges (Epstein-Peterson),
no ground or wall rays."""


@dataclass(frozen=True)
class ChannelParams:
    """Constants of the world model (defaults documented in ``docs/channel.md``, section 6).

    Plain typed fields with defaults, so ``ckmtool.config.build(ChannelParams, {...})`` builds one
    from a ``params.yaml`` mapping (lists become tuples). Invalid values raise ``ValueError``.
    """

    sigma_los_db: float = 4.0
    """Shadowing standard deviation of LoS links, 3GPP TR 38.901 Table 7.4.1-1 (UMa LoS). [dB]"""
    sigma_nlos_db: float = 6.0
    """Shadowing standard deviation of NLoS links, 3GPP TR 38.901 Table 7.4.1-1 (UMa NLoS) and
    TR 36.777 Table B-2 (UMa-AV NLoS). [dB]"""
    shadow_corr_m: float = 50.0
    """Decorrelation distance of the shadowing field, ``rho(r) = exp(-r / d_corr)``; 3GPP TR 38.901
    Table 7.5-6 (UMa NLoS shadow-fading correlation distance). [m]"""
    shadow_features: int = 1024
    """Random Fourier features of the shadowing field (at most 16384). [count]"""
    shadow_grid_m: float = 1.0
    """Lattice step on which the field is tabulated and bilinearly interpolated (coarsened so that
    the table stays below ~4 M nodes on very large scenes). [m]"""
    max_diffraction_db: float = 40.0
    """Cap of the total building diffraction loss. [dB]"""
    max_vegetation_db: float = 30.0
    """Cap of the foliage loss (Weissberger reaches it at ~143 m of foliage at 2 GHz). [dB]"""
    ground_material: tuple[float, float, float, float] = ITU_P2040["medium_dry_ground"][(1.0, 10.0)]
    """Ground for the reflected ray: ITU-R P.2040-3 Table 3 ``(a, b, c, d)`` with
    ``eps_r = a f^b``, ``sigma = c f^d`` (f in GHz); default "medium dry ground" (1-10 GHz), i.e.
    ``ckmtool.materials.ITU_P2040["medium_dry_ground"][(1.0, 10.0)]``."""
    wall_material: tuple[float, float, float, float] = ITU_P2040["concrete"][(1.0, 100.0)]
    """Building walls for the wall reflections (``ChannelOptions.wall_reflections``): ITU-R P.2040-3 Table 3
    ``(a, b, c, d)``; default "concrete" (1-100 GHz)."""
    chunk_pairs: int = 4096
    """Pairs per vectorised block (sized for the CPU cache; results do not depend on it; at most
    262144). [count]"""
    workers: int | None = 1
    """Threads for large inputs (``None``: ``min(os.cpu_count(), 8)``; at most 1024). Default 1: on the 2-core
    development machine, with its other core busy, threads were ~10 % slower (benchmarks/world_model.py).
    Results do not depend on it."""

    def __post_init__(self):
        for name in ("sigma_los_db", "sigma_nlos_db", "max_diffraction_db", "max_vegetation_db"):
            if not getattr(self, name) >= 0:
                raise UserError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("shadow_corr_m", "shadow_grid_m"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.shadow_features < 1 or self.chunk_pairs < 1:
            raise UserError("shadow_features and chunk_pairs must be >= 1")
        if self.workers is not None and self.workers < 1:
            raise UserError(f"workers must be >= 1 or None, got {self.workers}")
        for name in ("ground_material", "wall_material"):
            material = getattr(self, name)
            if len(material) != 4 or not all(np.isfinite(v) for v in material):
                raise UserError(f"{name} must be 4 finite numbers (a, b, c, d), got {material}")
            if not material[0] > 0 or material[2] < 0:
                raise UserError(f"{name} needs a > 0 (eps_r) and c >= 0 (sigma), got {material}")

    def shadow_sigma_db(self, los) -> np.ndarray:
        """Shadowing standard deviation of links with LoS flags ``los`` ``[n]``: sigma_LoS or sigma_NLoS. [dB]

        The shadowing term is ``shadow_sigma_db(los) * shadowing_field(scene, gu_xy)``.
        """
        return np.where(np.asarray(los, dtype=bool), self.sigma_los_db, self.sigma_nlos_db)


@dataclass(frozen=True)
class ChannelTerms:
    """Per-pair output of :meth:`World.terms` / :func:`world_channel`; every field is an array ``[n]``.

    ``gain_db = -(fspl_db + diffraction_db + vegetation_db) + shadow_db + reflection_db``.
    """

    gain_db: np.ndarray
    """Channel gain (negative). [dB]"""
    los: np.ndarray
    """True when no building intersects the straight UAV-GU segment. [bool]"""
    fspl_db: np.ndarray
    """Free-space path loss, ITU-R P.525. [dB]"""
    diffraction_db: np.ndarray
    """Building diffraction loss (roof and side knife edges). [dB]"""
    vegetation_db: np.ndarray
    """Foliage loss, Weissberger. [dB]"""
    shadow_db: np.ndarray
    """Log-normal shadowing (zero mean). [dB]"""
    reflection_db: np.ndarray
    """Power gain of the reflected rays: the ground ray, ``10 log10(1 + |Gamma|^2 (d / d_r)^2)``, and
    with ``wall_reflections`` the wall rays added in power, ``10 log10(1 + ground + P_walls / P_geo)``
    (``P_geo``: the direct ray's power after diffraction and foliage); 0 when both are off. [dB]"""
