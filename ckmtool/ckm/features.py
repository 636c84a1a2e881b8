"""CKM input features: the paper's 7 position/flag inputs plus a fixed-length scene encoding.

Paper, Sec. III-A: "The vertices of buildings and plants are extracted as environment features
F_env and then encoded and flattened into one dimensional. The concatenation of F_env and F_pos
forms a 7-dimensional input to the network" and noisy inputs are labelled by an extra flag. The
paper's count of 7 only adds up for the positions (6) and the flag (1); the scene encoding is
appended after them **(choice)**:

====================  ======================================================  =========
columns               meaning                                                 unit
====================  ======================================================  =========
0-2                   UAV x / Lx, y / Ly, z / Lz                              1
3-5                   GU x / Lx, y / Ly, z / Lz (the *reported* position)     1
6                     noise flag: 0 clean position, 1 noisy (CEP) position    1
7 .. 7 + 5 B - 1      ``max_buildings`` building boxes, 5 values each         1
7 + 5 B .. end        ``max_plants`` plant boxes, 5 values each               1
====================  ======================================================  =========

A box ``(x_min, y_min, x_max, y_max, height_m)`` is encoded as
``(x_min / Lx, y_min / Ly, x_max / Lx, y_max / Ly, height_m / Lz)``. Boxes are sorted by
``(x_min, y_min, x_max, y_max, height)`` so that the encoding does not depend on the order in the
scene file; missing rows are zeros (a zero row is not a valid box, so padding is unambiguous).
When a scene holds more boxes than the encoding, the tallest buildings and the largest plants
(footprint x height) are kept, since they shape the radio map most **(choice)**;
:func:`encoding_overflow` says how many were dropped.
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError

N_POSITION_FEATURES = 7
N_GEOMETRY_FEATURES = 3  # log-distance, horizontal distance, sine of the elevation angle
"""UAV xyz, GU xyz and the noise flag (the paper's 7 inputs)."""
BOX_WIDTH = 5
"""Values per encoded box."""


def encoding_length(max_buildings: int, max_plants: int) -> int:
    """Length of the scene encoding for the given box budgets."""
    return BOX_WIDTH * (int(max_buildings) + int(max_plants))


def encoding_overflow(scene, max_buildings: int, max_plants: int) -> tuple[int, int]:
    """How many buildings and plants of ``scene`` do not fit into the encoding (dropped)."""
    return max(0, scene.n_buildings - max_buildings), max(0, len(scene.plants) - max_plants)


def _encode_boxes(boxes: np.ndarray, max_rows: int, size_m, importance: np.ndarray) -> np.ndarray:
    out = np.zeros((max_rows, BOX_WIDTH), dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_WIDTH)
    if max_rows == 0 or len(boxes) == 0:
        return out.reshape(-1)
    if len(boxes) > max_rows:
        # most important first; stable lexicographic tie-break on the box itself
        keys = [boxes[:, i] for i in reversed(range(BOX_WIDTH))] + [-importance]
        boxes = boxes[np.lexsort(keys)[:max_rows]]
    boxes = boxes[np.lexsort([boxes[:, i] for i in reversed(range(BOX_WIDTH))])]
    lx, ly, lz = (float(s) for s in size_m)
    out[: len(boxes)] = boxes / np.array([lx, ly, lx, ly, lz])
    return out.reshape(-1)


def scene_encoding(scene, max_buildings: int = 64, max_plants: int = 48) -> np.ndarray:
    """Fixed-length encoding of a scene's buildings and plants (see module docstring).

    Parameters
    ----------
    scene : Scene
        The city.
    max_buildings, max_plants : int
        Number of box slots; extra boxes are dropped (least important first), missing ones are zero.

    Returns
    -------
    ndarray [5 * (max_buildings + max_plants)], float32
    """
    if max_buildings < 0 or max_plants < 0:
        raise UserError(f"max_buildings and max_plants must be >= 0, got {max_buildings}, {max_plants}")
    # five numbers per building are a box: a polygon footprint has no such form without losing its
    # shape, so the paper's encoding refuses polygon scenes (the field map's features take them)
    b, p = scene.boxes("the paper CKM's scene encoding (five numbers per box building)"), scene.plants
    b_imp = b[:, 4] if len(b) else np.zeros(0)
    p_imp = (p[:, 2] - p[:, 0]) * (p[:, 3] - p[:, 1]) * p[:, 4] if len(p) else np.zeros(0)
    enc = np.concatenate(
        [
            _encode_boxes(b, max_buildings, scene.size_m, b_imp),
            _encode_boxes(p, max_plants, scene.size_m, p_imp),
        ]
    )
    return enc.astype(np.float32)


def position_features(uav_m, gu_m, flag, size_m, *, geometry: bool = False) -> np.ndarray:
    """The paper's 7 inputs: normalised UAV and GU positions and the noise flag. [n, 7] float32

    With ``geometry=True`` three derived link features follow (**choice**, beyond the paper):
    ``log10(d) / log10(D)``, ``d_h / D`` and ``sin(elevation) = (z_UAV - z_GU) / d`` with ``d`` the
    3-D and ``d_h`` the horizontal distance and ``D`` the scene diagonal. They are deterministic
    functions of the 6 positions, so they add no information, only an easier parameterisation of
    free-space loss and LoS probability (which depend on distance and elevation). [n, 10] float32

    Parameters
    ----------
    uav_m : array_like [n, 3] or [3]
        UAV positions; a single position is broadcast to all rows. [m]
    gu_m : array_like [n, 3] or [3]
        Ground-user positions as the UAV knows them. [m]
    flag : float or array_like [n]
        1 for a noisy (reported) position, 0 for an exact one.
    size_m : array_like [3] or [n, 3]
        Scene extent used for normalisation (per row when rows come from several scenes). [m]
    geometry : bool
        Append the three derived link features.
    """
    uav = np.asarray(uav_m, dtype=np.float64)
    gu = np.asarray(gu_m, dtype=np.float64)
    if uav.shape[-1:] != (3,) or gu.shape[-1:] != (3,) or uav.ndim > 2 or gu.ndim > 2:
        raise UserError(f"positions must have shape [n, 3] or [3], got {uav.shape} and {gu.shape}")
    uav, gu = uav.reshape(-1, 3), gu.reshape(-1, 3)
    n = max(len(uav), len(gu))
    if len(uav) not in (1, n) or len(gu) not in (1, n):
        raise UserError(f"UAV and GU positions do not broadcast: {len(uav)} vs {len(gu)} rows")
    flag = np.asarray(flag, dtype=np.float64).reshape(-1)
    if len(flag) not in (1, n):
        raise UserError(f"flag must be a scalar or have {n} entries, got {len(flag)}")
    size = np.asarray(size_m, dtype=np.float64)
    scale = 1.0 / size
    out = np.empty((n, N_POSITION_FEATURES + (N_GEOMETRY_FEATURES if geometry else 0)), dtype=np.float32)
    out[:, 0:3] = uav * scale
    out[:, 3:6] = gu * scale
    out[:, 6] = flag
    if geometry:
        delta = uav - gu
        d = np.maximum(np.linalg.norm(delta, axis=1), 1.0)
        diag = np.linalg.norm(size, axis=-1)
        out[:, 7] = np.log10(d) / np.log10(diag)
        out[:, 8] = np.hypot(delta[:, 0], delta[:, 1]) / diag
        out[:, 9] = delta[:, 2] / d
    if not np.all(np.isfinite(out)):
        raise UserError("positions or flag contain NaN or infinite values")
    return out


def build_features(uav_m, gu_m, flag, scene_encoding_vec, size_m, *, geometry: bool = False) -> np.ndarray:
    """Full network input: :func:`position_features` followed by the scene encoding. [n, 7 + E] float32

    ``scene_encoding_vec`` ([E], from :func:`scene_encoding`) is the same for every row and is
    broadcast. The model itself takes the two parts separately (:meth:`ResidualMlp.forward_parts`)
    so that inference never materialises the repeated encoding; this function is the documented
    flat layout (and what :meth:`ResidualMlp.forward` accepts).
    """
    pos = position_features(uav_m, gu_m, flag, size_m, geometry=geometry)
    enc = np.asarray(scene_encoding_vec, dtype=np.float32).reshape(1, -1)
    return np.concatenate([pos, np.broadcast_to(enc, (len(pos), enc.shape[1]))], axis=1)
