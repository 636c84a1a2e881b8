"""The public world model: the :class:`World` object, the :class:`ChannelModel` protocol and the
functional shortcuts :func:`world_channel`, :func:`world_gain_db` and :func:`foliage_depth_m`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from ckmtool.channel import _kernel
from ckmtool.channel.params import KNIFE_EDGE, ChannelOptions, ChannelParams, ChannelTerms
from ckmtool.channel.shadowing import shadowing_field
from ckmtool.errors import UserError
from ckmtool.materials import material_coefficients
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db

if TYPE_CHECKING:  # config imports nothing from here; keep the channel package free of config at run time
    from ckmtool.config import Radio

__all__ = [
    "MAX_REFLECTION_DB",
    "ChannelModel",
    "World",
    "world_channel",
    "world_gain_db",
    "foliage_depth_m",
]

MAX_REFLECTION_DB = 10.0 * math.log10(2.0)
"""Largest gain of the ground ray, ``10 log10(1 + |Gamma|^2 (d / d_r)^2) <= 10 log10 2 = 3.01``. [dB]"""

_DEPTH_FREQUENCY_HZ = 2e9  # foliage_depth_m: any value; with no buildings the wavelength has no effect
_DEPTH_OPTIONS = replace(KNIFE_EDGE, shadowing=False)  # foliage_depth_m: the straight ray's geometry only


@runtime_checkable
class ChannelModel(Protocol):
    """What the mission needs of a channel backend: the gain of (UAV, user) pairs.

    :class:`World` is the embedded backend (it also gives every loss term, :meth:`World.terms`, which
    ``gen-data`` writes); another one (e.g. a ray tracer such as Sionna RT, or the paper's own truth,
    a CKM queried at the true position: :class:`ckmtool.knowledge.CkmChannel`) is one more class with
    this method.
    """

    def gain_db(self, uav_m, gu_m) -> np.ndarray:
        """Channel gain ``[n]`` for pairs ``uav_m, gu_m [n, 3]``. [dB]"""
        ...


@dataclass(frozen=True, eq=False)
class World:
    """The world channel model of one scene at one frequency, with its switches and constants.

    ``gain_db = -(fspl_db + diffraction_db + vegetation_db) + shadow_db + reflection_db``; the
    formulas and references are in the package docstring and ``docs/channel.md``. ``options``
    (:class:`~ckmtool.channel.params.ChannelOptions`) says which physics is on; its defaults are the
    project's world (``params.yaml`` ``base.channel``), ``KNIFE_EDGE`` the knife-edge world. A
    pair's result does not depend on the other pairs of the call or on threading. Compared by
    identity (the scene is large); build one per scene and reuse it.

    Examples
    --------
    >>> from ckmtool.scene import Scene
    >>> world = World(Scene(), frequency_hz=2e9).with_options(shadowing=False)
    >>> round(float(world.gain_db([0, 0, 100.0], [0, 0, 0.0])[0]), 2)
    -78.46
    """

    scene: Scene
    """Buildings, plants and the shadowing seed."""
    frequency_hz: float = 2e9
    """Carrier frequency. [Hz]"""
    options: ChannelOptions = field(default_factory=ChannelOptions)
    """Which physics is on (shadowing, foliage, ground and wall rays, the diffraction method);
    ``None`` means the defaults."""
    params: ChannelParams = field(default_factory=ChannelParams)
    """Model constants (sigma, correlation distance, caps, ground material, blocking, threads);
    ``None`` means the defaults. A scene that names its ground's material
    (:attr:`Scene.ground_material`) replaces ``ground_material`` here."""

    def __post_init__(self):
        f = self.frequency_hz
        if not (np.isfinite(f) and f > 0):
            raise UserError(f"frequency_hz must be a finite number > 0, got {f}")
        if self.options is None:
            object.__setattr__(self, "options", ChannelOptions())
        if not isinstance(self.options, ChannelOptions):
            raise UserError(f"options must be a ChannelOptions, got {type(self.options).__name__}")
        if self.params is None:
            object.__setattr__(self, "params", ChannelParams())
        if self.scene.ground_material:  # the scene's own ground wins over the default ground
            ground = material_coefficients(self.scene.ground_material, f)
            object.__setattr__(self, "params", replace(self.params, ground_material=ground))

    @classmethod
    def from_config(
        cls,
        scene: Scene,
        radio: Radio,
        channel_options: ChannelOptions,
        params: ChannelParams | None = None,
    ) -> World:
        """The world of ``scene`` for the project's configuration objects.

        Parameters
        ----------
        scene : Scene
            The city.
        radio : ckmtool.config.Radio
            Its ``frequency_hz`` is used.
        channel_options : ChannelOptions
            The switches (``base.channel``).
        params : ChannelParams, optional
            Model constants; default ``ChannelParams()``.
        """
        return cls(scene, radio.frequency_hz, channel_options, params)

    def with_options(self, **switches) -> World:
        """The same world with some switches changed (fields of :class:`ChannelOptions`)."""
        return replace(self, options=replace(self.options, **switches))

    def without_shadowing(self) -> World:
        """The same world without the shadowing term: the shadow-free (geometric) gain.

        ``without_shadowing().gain_db(q, w) == gain_db(q, w) - terms(q, w).shadow_db``: free space,
        buildings, foliage and the ground ray (when on) are unchanged. The reference floors of
        ``eval-ckm`` (:mod:`ckmtool.ckm.references`) query it.
        """
        return self.with_options(shadowing=False)

    def terms(self, uav_m, gu_m) -> ChannelTerms:
        """Every loss term of the pairs ``(uav_m, gu_m)``.

        Parameters
        ----------
        uav_m : array_like [n, 3] or [3]
            UAV positions (x, y, z); one row broadcasts against all users. [m]
        gu_m : array_like [n, 3] or [3]
            Ground-user positions (x, y, z); one row broadcasts against all UAV positions. [m]

        Returns
        -------
        ChannelTerms
            Arrays ``[n]`` (float64; ``los`` bool).

        Raises
        ------
        ValueError
            On NaN/infinite positions or wrong shapes.
        """
        uav, gu = _check_points(uav_m, gu_m)
        out = _kernel.evaluate(
            self.scene,
            uav,
            gu,
            frequency_hz=self.frequency_hz,
            params=self.params,
            options=self.options,
        )
        return ChannelTerms(**out)

    def single_edge_power(self, uav_m, gu_m) -> np.ndarray:
        """Power of the clear single-edge UTD rays of each pair over free space at the direct length,
        at most 1 (``diffraction: utd``, ``docs/channel.md`` section 5b); 0 for a LoS pair and for an
        NLoS pair without any such ray, whose building loss ``diffraction: utd`` takes from Deygout's
        knife edges instead. Independent of ``options``. [-, n]"""
        uav, gu = _check_points(uav_m, gu_m)
        return _kernel.single_edge_power(
            self.scene, uav, gu, frequency_hz=self.frequency_hz, params=self.params
        )

    def gain_db(self, uav_m, gu_m) -> np.ndarray:
        """Channel gain ``[n]`` of the pairs ``(uav_m, gu_m)``, i.e. ``terms(uav_m, gu_m).gain_db``. [dB]"""
        return self.terms(uav_m, gu_m).gain_db

    def rx_upper_bound_dbm(self, gu_m, p_tx_dbm: float, low_m, high_m) -> np.ndarray:
        """Upper bound of each user's received power from anywhere in a box of UAV positions. [dBm, U]

        Parameters
        ----------
        gu_m : array_like [U, 3]
            Ground-user positions. [m]
        p_tx_dbm : float
            Transmit power. [dBm]
        low_m, high_m : array_like [3]
            Corners of the UAV's allowed volume. [m]

        Returns
        -------
        numpy.ndarray [U]
            ``p_tx_dbm + max_q gain(q, w)`` bounded from above. [dBm]

        Notes
        -----
        ``gain = -(FSPL + L_diff + L_veg) + X + R`` with ``L_diff, L_veg >= 0``, ``X = sigma z(GU)``
        where sigma is ``sigma_LoS`` or ``sigma_NLoS`` and ``z`` depends on the user's position only,
        and the ground ray ``R <= 10 log10 2``. FSPL grows with distance, so

        .. math::

            G \\le -L_\\mathrm{FS}(d_\\min) + \\max(\\sigma_\\mathrm{LoS} z, \\sigma_\\mathrm{NLoS} z) + R_\\max

        with ``d_min`` the user's distance to the volume (floored at 1 m).
        """
        true = np.asarray(gu_m, dtype=float)
        nearest = np.clip(true, low_m, high_m)
        d_min = np.maximum(np.linalg.norm(true - nearest, axis=-1), 1.0)
        fspl = free_space_path_loss_db(d_min, self.frequency_hz)
        bound = p_tx_dbm - np.asarray(fspl, dtype=float)
        options = self.options
        if options.shadowing:
            p = self.params
            z = shadowing_field(self.scene, true[:, :2], p)
            bound = bound + np.maximum(p.sigma_los_db * z, p.sigma_nlos_db * z)
        if options.ground_reflection:
            bound = bound + MAX_REFLECTION_DB
        if options.wall_reflections:
            # each wall ray is longer than the direct one and |Gamma| <= 1; an end outside a box sees
            # at most 2 of its walls from outside, so P_walls <= 2 n_buildings P_FS(d_min); a
            # polygon may show an end more of its walls: every wall is counted
            base = 10.0 ** ((MAX_REFLECTION_DB if options.ground_reflection else 0.0) / 10.0)
            scene = self.scene
            extra = (
                2.0 * scene.n_buildings if scene.is_boxes else float(sum(len(p) for p in scene.footprints))
            )
            if options.double_wall_reflections:
                # a two-wall ray is no shorter than the direct one either, and each ordered pair of
                # walls (each facing its end: the same count as above) has at most one
                extra = extra + extra * extra
            bound = bound + 10.0 * np.log10(1.0 + extra / base) if extra else bound
        return bound


def world_channel(
    scene: Scene,
    uav_m,
    gu_m,
    *,
    frequency_hz: float = 2e9,
    options: ChannelOptions | None = None,
    params: ChannelParams | None = None,
    **switches,
) -> ChannelTerms:
    """World-model channel between UAV and ground-user positions, with every loss term.

    Shortcut for ``World(scene, frequency_hz, options, params).with_options(**switches).terms(uav_m,
    gu_m)``: ``options`` defaults to the project's world (``ChannelOptions()``), ``switches`` are
    fields of :class:`ChannelOptions` that override it (e.g. ``shadowing=False``); see :class:`World`
    and :meth:`World.terms`.

    Raises
    ------
    ValueError
        On NaN/infinite positions, wrong shapes, a non-positive frequency or an unknown switch.
    """
    world = World(scene, frequency_hz, options, params)
    if switches:
        unknown = sorted(set(switches) - {f.name for f in fields(ChannelOptions)})
        if unknown:
            raise UserError(
                f"unknown channel switch(es) {unknown}; the fields of ChannelOptions are accepted"
            )
        world = world.with_options(**switches)
    return world.terms(uav_m, gu_m)


def world_gain_db(scene: Scene, uav_m, gu_m, **kwargs) -> np.ndarray:
    """World-model channel gain ``[n]``, i.e. ``world_channel(scene, uav_m, gu_m, **kwargs).gain_db``. [dB]

    ``kwargs`` are the keyword arguments of :func:`world_channel` (``frequency_hz``, ``options``,
    ``params`` and single switches).
    """
    return world_channel(scene, uav_m, gu_m, **kwargs).gain_db


def foliage_depth_m(scene: Scene, uav_m, gu_m, *, params: ChannelParams | None = None) -> np.ndarray:
    """Length of the straight UAV-GU segment inside plant boxes, summed over plants. [m, n]

    Parameters
    ----------
    scene : Scene
        Its plants are used (buildings do not matter).
    uav_m, gu_m : array_like [n, 3] or [3]
        Segment ends; one row broadcasts. [m]
    params : ChannelParams, optional
        Only ``chunk_pairs`` and ``workers`` (speed) matter; the depth is geometric and so does not
        depend on the frequency either.
    """
    uav, gu = _check_points(uav_m, gu_m)
    plants_only = Scene(plants=scene.plants, size_m=scene.size_m, seed=scene.seed)
    out = _kernel.evaluate(
        plants_only,
        uav,
        gu,
        frequency_hz=_DEPTH_FREQUENCY_HZ,
        params=params if params is not None else ChannelParams(),
        options=_DEPTH_OPTIONS,
        depth=True,
        cached=False,
    )
    return out["depth_m"]


def _check_points(uav_m, gu_m):
    uav = np.asarray(uav_m, dtype=float)
    gu = np.asarray(gu_m, dtype=float)
    for name, arr in (("uav_m", uav), ("gu_m", gu)):
        if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
            raise UserError(f"{name} must have shape [3] or [n, 3] (x, y, z in metres), got {arr.shape}")
        if not np.isfinite(arr.sum()) and not np.all(np.isfinite(arr)):
            raise UserError(f"{name} contains NaN or infinite values")
    uav, gu = uav.reshape(-1, 3), gu.reshape(-1, 3)
    if len(uav) != len(gu) and 1 not in (len(uav), len(gu)):
        raise UserError(
            f"uav_m and gu_m must have the same number of rows (or one row), got {len(uav)} and {len(gu)}"
        )
    if len(uav) != len(gu):  # one row against many: repeated (the compiled loops want plain arrays)
        uav, gu = (np.repeat(x, max(len(uav), len(gu)), axis=0) if len(x) == 1 else x for x in (uav, gu))
    return np.ascontiguousarray(uav), np.ascontiguousarray(gu)
