"""The real cities of ``make city``: each a Sionna RT scene and its crop of about 1 km^2.

    python tools/city.py import CITY ROOT   # ckmtool import-scene into ROOT/city/scene.parquet
    python tools/city.py flags CITY ROOT    # the keys every stage takes for that scene

A city is one of :data:`CITIES` (munich and florence as docs/validation.md compares them with Sionna
RT, etoile whole); the mission area is the crop (``base.scenario.size_m``), the scene the imported
file (``base.scenario.scene_file``). Add a row to study another city.
"""

from __future__ import annotations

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


def flags(city: str, root: str) -> list[str]:
    x0, y0, x1, y1 = CITIES[city][1]
    return [
        "--set",
        f"base.scenario.scene_file={scene_path(root)}",
        "--set",
        f"base.scenario.size_m=[{x1 - x0:g},{y1 - y0:g},{SIZE_Z_M:g}]",
    ]


def main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] not in ("import", "flags"):
        print(__doc__.strip().splitlines()[2:4], file=sys.stderr)
        return 2
    command, city, root = argv
    if city not in CITIES:
        print(f"error: unknown city {city!r}; known: {', '.join(CITIES)} (tools/city.py)", file=sys.stderr)
        return 2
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
