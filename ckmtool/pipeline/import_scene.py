"""``ckmtool import-scene``: a real city (GeoJSON footprints or a Sionna RT scene) as a scene file.

The rules are :mod:`ckmtool.scene_import`'s; this step writes the result where the user asked,
atomically: a ``.parquet`` scene table (compact, content-hashed, with the import report in its
metadata under ``import``) or a ``.yaml`` scene file (the hand-editable form, refused above
:data:`ckmtool.yamlio.MAX_BYTES`, the size every YAML reader here accepts). Either is what
``gen-data --scene`` and ``base.scenario.scene_file`` take.
"""

from __future__ import annotations

from pathlib import Path

from ckmtool.artifacts import atomic_write_bytes, provenance
from ckmtool.errors import UserError
from ckmtool.pipeline.support import Progress, one_bar
from ckmtool.scene import write_scene
from ckmtool.scene_import import ImportReport, check_band, import_scene

STAGE = "import-scene"


def run(source: str, out: Path, *, progress: Progress | None = None, **options) -> tuple[dict, ImportReport]:
    """Import ``source`` (options: those of :func:`ckmtool.scene_import.import_scene`) into ``out``."""
    import yaml

    from ckmtool import yamlio

    out = Path(out)
    if out.suffix not in (".parquet", ".yaml", ".yml"):
        raise UserError(f"--out must name a .parquet or .yaml scene file, got {out.name}")
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; name the scene file to write")
    if "band_m" in options:
        check_band(options["band_m"])  # before the bar: a bad value is one error line
    with one_bar(progress, "import buildings", 0) as update:
        done = [0]

        def advance(k: int) -> None:
            done[0] += k
            update(done[0], done[0])

        scene, report = import_scene(source, progress=advance, **options)
    if out.suffix == ".parquet":
        meta = provenance(stage=STAGE, schema="scene", params={"import": options}, seed=scene.seed)
        meta["import"] = report.to_dict()
        path = write_scene(scene, out, meta=meta)
    else:
        header = "".join(f"# {line}\n" for line in (f"ckmtool import-scene {source}", report.summary()))
        text = header + yaml.safe_dump(scene.to_dict(), sort_keys=False, default_flow_style=None, width=120)
        if len(text.encode()) > yamlio.MAX_BYTES:
            raise UserError(
                f"the scene is {len(text.encode()) / 2**20:.1f} MiB as YAML, above the "
                f"{yamlio.MAX_BYTES / 2**20:.0f} MiB a scene file may have; write a .parquet scene instead"
            )
        path = atomic_write_bytes(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return {"scene": path}, report
