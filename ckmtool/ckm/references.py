"""Reference floors of ``eval-ckm``: predictors that query the world model (they are not maps).

They say how far a map could get on the same test links and the same reported positions; every one
knows the world's exact shadow-free gain, which no map is given:

``ref-geometry``
    The world's gain without the shadowing term at the reported position,
    :meth:`ckmtool.channel.World.without_shadowing`. What a map that knows the city exactly but has
    learnt nothing of the shadowing reaches.
``ref-kriging``
    The same plus the shadowing kriged from the training users: each training label gives the
    residual ``gain - shadow-free gain`` at the user's true position, standardised by the world's
    sigma of the link's LoS state (the world's shadowing is ``sigma(LoS) z(x, y)``, a unit-variance
    field ``z`` of the user's horizontal position); ``z`` is predicted at the reported position by
    simple kriging (known mean 0) with the world's exponential correlation ``exp(-r / d_corr)`` from
    the nearest training positions, and multiplied by the sigma of the queried link.
``ref-kriging-posterior``
    ``ref-kriging`` averaged in dB over draws of the true position given the reported one
    (:func:`ckmtool.positioning.sample_true_positions`: the CEP error model and the users' prior,
    uniform in the area and height range and outside buildings): the prediction that minimises the
    expected squared error for this knowledge, which a robust CKM queried with flag 1 is trained to
    approach in one pass.

References: Gudmundson (1991) for the exponential correlation of shadowing; the simple kriging of
:mod:`ckmtool.ckm.kriging`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ckmtool.channel import World
from ckmtool.ckm.kriging import ExponentialKriging
from ckmtool.errors import UserError
from ckmtool.positioning import sample_true_positions
from ckmtool.predictor import DEFAULT_CONTEXT, QueryContext
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

REFERENCES = ("ref-geometry", "ref-kriging", "ref-kriging-posterior")
"""Names of the reference rows of eval-ckm (they query the world model)."""


@dataclass(eq=False)
class GeometryReference:
    """``ref-geometry``: the world's shadow-free gain at the queried (reported) position."""

    world: World
    """The world the data set was simulated in (its shadowing switch is ignored)."""
    name: str = "ref-geometry"
    reference: bool = field(default=True, init=False)
    """Marks a reference row (it queries the world model) in eval-ckm's table."""

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Shadow-free world gain ``[n]``. [dB]"""
        return self.world.without_shadowing().gain_db(uav_m, gu_m)


@dataclass(eq=False)
class KrigingReference:
    """``ref-kriging``: shadow-free gain plus the shadowing kriged from training labels (module docstring)."""

    world: World
    kriging: ExponentialKriging
    """The standardised shadowing ``z`` of the training users (:func:`shadowing_kriging`)."""
    name: str = "ref-kriging"
    reference: bool = field(default=True, init=False)

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """``shadow-free gain + sigma(LoS) z_kriged(x, y)`` ``[n]``. [dB]"""
        terms = self.world.without_shadowing().terms(uav_m, gu_m)
        gu = np.broadcast_to(np.asarray(gu_m, dtype=float).reshape(-1, 3), (len(terms.gain_db), 3))
        z = self.kriging.predict(gu[:, :2])
        return terms.gain_db + self.world.params.shadow_sigma_db(terms.los) * z


@dataclass(eq=False)
class PosteriorKrigingReference:
    """``ref-kriging-posterior``: ``ref-kriging`` averaged in dB over draws of the true position.

    The CEP of the query is ``ctx.cep_m`` (as a robust CKM's noise flag); the draws follow
    :func:`ckmtool.positioning.sample_true_positions` with the users' prior.
    """

    point: KrigingReference
    convention: str
    """CEP convention of the reported positions."""
    draws: int
    """Draws of the true position per query. [count]"""
    low_m: tuple[float, float, float]
    """Low corner of the users' prior box (x, y, z). [m]"""
    high_m: tuple[float, float, float]
    """High corner of the users' prior box. [m]"""
    rng: np.random.Generator
    """Generator of the draws (its own stream: the other methods' reported positions stay the same)."""
    name: str = "ref-kriging-posterior"
    reference: bool = field(default=True, init=False)

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        """Mean over the posterior draws of the ``ref-kriging`` gain ``[n]``. [dB]"""
        uav = np.asarray(uav_m, dtype=float).reshape(-1, 3)
        gu = np.asarray(gu_m, dtype=float).reshape(-1, 3)
        n = max(len(uav), len(gu))
        uav, gu = np.broadcast_to(uav, (n, 3)), np.broadcast_to(gu, (n, 3))
        # with no error the posterior is the reported point itself: one draw is exact
        k = self.draws if ctx.cep_m > 0 else 1
        scene = self.point.world.scene
        true = sample_true_positions(
            gu,
            ctx.cep_m,
            self.convention,
            k,
            self.rng,
            low_m=self.low_m,
            high_m=self.high_m,
            allowed=lambda p: ~scene.inside_building(p),
        )
        gain = self.point.predict_gain_db(np.repeat(uav, k, axis=0), true.reshape(-1, 3), ctx=ctx)
        return gain.reshape(n, k).mean(axis=1)


def shadowing_kriging(world: World, train_df, *, neighbors: int = 32) -> ExponentialKriging:
    """Kriging of the standardised shadowing ``z`` from training labels (module docstring).

    ``z = (gain_db - shadow-free gain at the true position) / sigma(LoS)`` per training row, with the
    world's sigma and correlation distance (:class:`ckmtool.channel.ChannelParams`).
    """
    if len(train_df) == 0:
        raise UserError("the kriging references need training rows")
    uav, gu = train_df[UAV_COLUMNS].to_numpy(float), train_df[GU_COLUMNS].to_numpy(float)
    terms = world.without_shadowing().terms(uav, gu)
    sigma = world.params.shadow_sigma_db(terms.los)
    residual = train_df["gain_db"].to_numpy(float) - terms.gain_db
    z = np.divide(residual, sigma, out=np.zeros_like(residual), where=sigma > 0)
    return ExponentialKriging(gu[:, :2], z, corr_m=world.params.shadow_corr_m, neighbors=neighbors)


def make_references(
    names,
    *,
    world: World,
    train_df,
    user_height_m: tuple[float, float],
    convention: str,
    neighbors: int,
    draws: int,
    rng: np.random.Generator,
) -> dict:
    """The reference predictors ``names`` (a subset of :data:`REFERENCES`), by name.

    ``world`` is the data set's world (``ckmtool.pipeline.inputs.dataset_world``), ``train_df`` the
    training rows the shadowing is kriged from, ``user_height_m`` the users' height range (their
    prior, with the scene's area and buildings).
    """
    unknown = [n for n in names if n not in REFERENCES]
    if unknown:
        raise UserError(f"unknown reference(s) {unknown}; choose from {', '.join(REFERENCES)}")
    out: dict = {}
    if "ref-geometry" in names:
        out["ref-geometry"] = GeometryReference(world)
    if {"ref-kriging", "ref-kriging-posterior"} & set(names):
        point = KrigingReference(world, shadowing_kriging(world, train_df, neighbors=neighbors))
        if "ref-kriging" in names:
            out["ref-kriging"] = point
        if "ref-kriging-posterior" in names:
            lx, ly, _ = world.scene.size_m
            out["ref-kriging-posterior"] = PosteriorKrigingReference(
                point,
                convention,
                int(draws),
                (0.0, 0.0, float(user_height_m[0])),
                (float(lx), float(ly), float(user_height_m[1])),
                rng,
            )
    return {n: out[n] for n in names}
