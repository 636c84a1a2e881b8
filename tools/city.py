"""The real cities of ``make city``: each a Sionna RT scene and its crop of about 1 km^2.

    python tools/city.py import CITY ROOT   # ckmtool import-scene into ROOT/city/scene.parquet
    python tools/city.py flags CITY ROOT    # the keys every stage takes for that scene
    python tools/city.py dvc CITY           # `dvc exp run` of that city (DVC's equivalent of make city)

A city is one of :data:`CITIES` (munich and florence as docs/validation.md compares them with Sionna
RT, etoile whole); the mission area is the crop (``base.scenario.size_m``), the scene the imported
file (``base.scenario.scene_file``). Add a row to study another city.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

CITIES = {
    "munich": ("sionna:munich", (-500.0, -500.0, 500.0, 450.0)),
    "florence": ("sionna:florence", (-390.0, -500.0, 490.0, 500.0)),
    "etoile": ("sionna:etoile", (-350.0, -268.0, 403.0, 307.0)),
}
"""City name -> (import-scene source, crop x0, y0, x1, y1 in the source's frame [m])."""
SIZE_Z_M = 750.0
"""Height of the scene's cuboid: the paper's (UAV altitudes up to 750 m). [m]"""


def scene_path(root: str) -> Path:
    return Path(root) / "city" / "scene.parquet"


def extent_m(city: str) -> list[float]:
    """``base.scenario.size_m`` of ``city``: its crop's sides and :data:`SIZE_Z_M`. [m]"""
    x0, y0, x1, y1 = CITIES[city][1]
    return [x1 - x0, y1 - y0, SIZE_Z_M]


def flags(city: str, root: str) -> list[str]:
    return [
        "--set",
        f"base.scenario.scene_file={scene_path(root)}",
        "--set",
        "base.scenario.size_m=[" + ",".join(f"{v:g}" for v in extent_m(city)) + "]",
    ]


DVC_PROFILE = "city+sionna+fast"
"""The profiles of ``make city`` in one ``params.yaml`` (``dvc.yaml``'s stages all read that file):
its data and maps run on ``city+sionna``, its policies on ``fast+city``, and no key of ``fast`` is
one of ``city+sionna``'s."""


def _yaml_value(value) -> str:
    """``value`` as YAML flow text that reads back as the same value (a float keeps its dot: PyYAML
    reads ``3e-05`` as a string)."""
    if isinstance(value, float):
        text = repr(value)
        mantissa, _, exponent = text.partition("e")
        return f"{mantissa}.0e{exponent}" if exponent and "." not in mantissa else text
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    return json.dumps(value)


def _leaves(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict) and value:
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def dvc_sets(city: str, params_path: str = "params.yaml") -> list[str]:
    """The ``-S key=value`` arguments of ``dvc exp run`` that make ``params.yaml`` the ``make city``
    run of ``city``: every key of :data:`DVC_PROFILE`'s profiles, then the city's scene and extent
    (``dvc.yaml`` writes into ``artifacts/``, so the scene is ``artifacts/city/scene.parquet``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ckmtool.profiles import combine
    from ckmtool.yamlio import load_file

    overlay = combine(load_file(params_path).get("profiles") or {}, DVC_PROFILE)
    sets = [f"{key}={_yaml_value(value)}" for key, value in _leaves(overlay)]
    sets.append(f"base.scenario.scene_file={scene_path('artifacts')}")
    sets.append(f"base.scenario.size_m={_yaml_value(extent_m(city))}")
    return sets


def main(argv: list[str]) -> int:
    shape = {"import": 3, "flags": 3, "dvc": 2}
    if not argv or shape.get(argv[0]) != len(argv):
        print("\n".join(__doc__.strip().splitlines()[2:5]), file=sys.stderr)
        return 2
    command, city, root = (*argv, None)[:3]
    if city not in CITIES:
        print(f"error: unknown city {city!r}; known: {', '.join(CITIES)} (tools/city.py)", file=sys.stderr)
        return 2
    if command == "dvc":
        print("dvc exp run " + " ".join(f"-S {shlex.quote(s)}" for s in dvc_sets(city)))
        return 0
    if command == "flags":
        print(" ".join(f"'{f}'" if "[" in f else f for f in flags(city, root)))
        return 0
    source, (x0, y0, x1, y1) = CITIES[city]
    cmd = [
        "ckmtool",
        "import-scene",
        source,
        "--out",
        str(scene_path(root)),
        f"--crop={x0:g},{y0:g},{x1:g},{y1:g}",
    ]
    return subprocess.run([*cmd, "--size-z", f"{SIZE_Z_M:g}"], check=False).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
