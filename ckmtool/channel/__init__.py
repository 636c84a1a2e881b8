"""The world channel model: a deterministic, site-specific UAV-to-ground propagation model.

The paper labels its data with a commercial ray tracer; ``ckmtool`` ships this vectorised model as
the embedded default ("the world"). For a UAV at ``q`` and a ground user (GU) at ``w``:

.. math::

    G = -\\bigl(L_\\mathrm{FS}(d) + L_\\mathrm{diff} + L_\\mathrm{veg}\\bigr) + X_\\sigma \\;[+ R]

* ``L_FS`` -- free-space path loss, ITU-R P.525-4: ``20 log10(4 pi d f / c)``, ``d >= 1 m``.
* ``L_diff`` -- building diffraction. Every building near the straight ray is three knife edges:
  over the roof and round either vertical side. Each edge has a signed clearance ``h`` (positive:
  the straight ray is on the shadow side of the edge) and the Fresnel-Kirchhoff parameter
  ``v = h sqrt(2 (d1 + d2) / (lambda d1 d2))``; its loss is the ITU-R P.526-15 eq. (31)
  approximation ``J(v) = 6.9 + 20 log10(sqrt((v - 0.1)^2 + 1) + v - 0.1)`` for ``v > -0.78``, else 0.
  The three paths are added in power, ``L_b = max(0, -10 log10 sum_k 10^(-J_k / 10))``, and the
  buildings along one ray are combined by summing their losses (the Epstein-Peterson sum, each edge
  referred to the terminal-to-terminal line), capped at ``ChannelParams.max_diffraction_db``.
* ``L_veg`` -- foliage: the ray's summed path length inside plant boxes, Weissberger's modified
  exponential decay model, capped at ``ChannelParams.max_vegetation_db``.
* ``X_sigma`` -- log-normal shadowing, ``sigma_LoS`` or ``sigma_NLoS`` times a unit-variance Gaussian
  random field of the GU's horizontal position with exponential correlation (Gudmundson), seeded by
  ``scene.seed``: a deterministic function of position.
* ``R`` -- optional ground-reflected ray (two-ray power sum, ITU-R P.2040 Fresnel coefficients).

Layout of the package:

* ``world.py`` -- :class:`World` (one scene, frequency, :class:`ChannelOptions` and constants; ``.terms``,
  ``.gain_db``, ``.rx_upper_bound_dbm``, ``World.from_config``), the :class:`ChannelModel`
  protocol, and the shortcuts :func:`world_channel`, :func:`world_gain_db`, :func:`foliage_depth_m`;
* ``params.py`` -- :class:`ChannelOptions` (the switches; defaults = the project's world,
  :data:`KNIFE_EDGE` the knife-edge world), :class:`ChannelParams` (constants) and
  :class:`ChannelTerms` (outputs);
* ``formulas.py`` -- the closed-form formulas (FSPL, ``J(v)``, Weissberger, Fresnel reflection);
* ``materials.py`` -- the ITU-R P.2040 material table :data:`ITU_P2040`;
* ``shadowing.py`` -- the shadowing field;
* ``_kernel.py`` -- the private implementation around the compiled loops (threads, per-scene cache);
* ``_direct.py``, ``_reflections.py``, ``_edges.py`` -- the compiled (Numba) loops: the direct path
  (LoS test, knife edges, foliage, FSPL, shadowing), the reflected rays, the single-edge UTD rays.

``docs/channel.md`` gives the formulas, constants and references in full.
"""

from ckmtool.channel.formulas import (
    KNIFE_EDGE_V_MIN,
    free_space_path_loss_db,
    ground_reflection_coefficient,
    knife_edge_loss_db,
    weissberger_loss_db,
)
from ckmtool.channel.params import KNIFE_EDGE, ChannelOptions, ChannelParams, ChannelTerms
from ckmtool.channel.shadowing import shadowing_field
from ckmtool.channel.world import (
    MAX_REFLECTION_DB,
    ChannelModel,
    World,
    foliage_depth_m,
    world_channel,
    world_gain_db,
)
from ckmtool.materials import (
    ITU_P2040,
    complex_permittivity,
    material_coefficients,
    material_properties,
)

__all__ = [
    "KNIFE_EDGE",
    "ChannelOptions",
    "ChannelParams",
    "ChannelTerms",
    "ChannelModel",
    "World",
    "world_channel",
    "world_gain_db",
    "foliage_depth_m",
    "shadowing_field",
    "free_space_path_loss_db",
    "knife_edge_loss_db",
    "weissberger_loss_db",
    "ground_reflection_coefficient",
    "ITU_P2040",
    "material_coefficients",
    "material_properties",
    "complex_permittivity",
    "KNIFE_EDGE_V_MIN",
    "MAX_REFLECTION_DB",
]
