"""Sionna RT against the world's vertical-edge models round one building corner (needs `make sionna`).

One 40 m x 60 m x 100 m concrete building, one UAV west-south-west of it at 150 m, users at 1.5 m
behind it: on a line moving off its east face (0.1-40 m) and in the open shadow. Prints a Markdown
table of the excess loss ``-gain - FSPL`` [dB]: Sionna RT (max depth 3, the validate-world
settings), the knife-edge world (``diffraction="deygout"``) and the UTD world (``"utd"``), both
with the ground ray and wall rays on and the diffraction cap lifted to 120 dB.

    python tools/wedge_probe.py [--cache DIR]
"""

from __future__ import annotations

import argparse

import numpy as np

from ckmtool.channel import ChannelParams, World, sionna_backend
from ckmtool.scene import Scene


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=None, help="folder of the Sionna result cache")
    args = ap.parse_args(argv)
    sionna_backend.require()
    scene = Scene(buildings=np.array([[200.0, 200.0, 240.0, 260.0, 100.0]]))
    uav = np.array([-200.0, 100.0, 150.0])
    users = [[240.0 + d, 230.0, 1.5] for d in (0.1, 0.5, 2.0, 5.0, 10.0, 20.0, 40.0)]
    users += [[300.0, 230.0, 1.5], [400.0, 250.0, 1.5], [300.0, 280.0, 1.5]]
    gu = np.array(users)
    ua = np.repeat(uav[None], len(gu), axis=0)
    traced = sionna_backend.trace(scene, ua, gu, frequency_hz=2e9, cache_dir=args.cache)
    kw = dict(
        params=ChannelParams(max_diffraction_db=120.0),
        shadowing=False,
        vegetation=False,
        ground_reflection=True,
        wall_reflections=True,
    )
    fspl = World(scene, 2e9).with_options(**kw).terms(ua, gu).fspl_db
    cols = {"Sionna RT": traced.gain_db.to_numpy()}
    for method in ("deygout", "utd"):
        cols[method] = World(scene, 2e9).with_options(diffraction=method, **kw).gain_db(ua, gu)
    print("| user (x, y) [m] | distance to the east face [m] | " + " | ".join(cols) + " |")
    print("|---|---:|" + "---:|" * len(cols))
    for i, (x, y, _) in enumerate(gu):
        face = f"{x - 240.0:.1f}" if y == 230.0 and x < 300 else "–"
        cells = " | ".join(f"{-cols[c][i] - fspl[i]:.1f}" for c in cols)
        print(f"| ({x:.1f}, {y:.0f}) | {face} | {cells} |")


if __name__ == "__main__":
    main()
