"""Profiles of a parameter file: named overlays of its sections, several combined with ``+``.

Light on purpose (no numerical imports): ``--help`` reads the effective defaults through it.
"""

from __future__ import annotations

import copy

from ckmtool.errors import UserError
from ckmtool.yamlio import short_repr


def deep_merge(base: dict, overlay: dict) -> dict:
    """``base`` with ``overlay``'s keys set on top, nested mappings merged key by key (copies)."""
    out = copy.deepcopy(base)
    for k, v in overlay.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def combine(profiles: dict, profile: str) -> dict:
    """The overlay of ``--profile``: one of ``profiles`` (name -> overlay), or several joined by ``+``
    (``fast+city``), merged left to right so that a later profile's keys win."""
    overlay: dict = {}
    for name in str(profile).split("+"):
        if name not in profiles:
            raise UserError(f"unknown profile {short_repr(name)}; defined: {sorted(profiles) or 'none'}")
        overlay = deep_merge(overlay, profiles[name] or {})
    return overlay
