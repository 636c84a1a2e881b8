"""What every pipeline step shares: random streams, output checks and the progress protocol.

Progress protocol: a step takes ``progress``, a callable ``progress(*tasks)`` with ``tasks`` pairs
``(description, total)``, returning a context manager that yields one ``update(done, total=None)``
per task (``stages.common.progress_bars`` draws them as rich bars). None means no progress.
"""

from __future__ import annotations

import enum
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import numpy as np

Update = Callable[..., None]
"""``update(done, total=None)``: a step's progress."""
Progress = Callable[..., AbstractContextManager[list[Update]]]
"""``progress(*(description, total)) -> context manager yielding one update per task``."""


@contextmanager
def no_progress(*tasks: tuple[str, int]) -> Iterator[list[Update]]:
    """The silent progress: one no-op update per task."""
    yield [lambda done, total=None: None for _ in tasks]


def warn(message: str) -> None:
    """One ``warning: ...`` line on stderr (a stage goes on)."""
    print(f"warning: {message}", file=sys.stderr)


@contextmanager
def one_bar(progress: Progress | None, description: str, total: int) -> Iterator[Update]:
    """A single task of ``progress`` (or a no-op): yields its ``update``."""
    with (progress or no_progress)((description, total)) as (update,):
        yield update


@enum.unique
class Stream(enum.IntEnum):
    """Every random stream a pipeline step draws from the master seed, one id each (``enum.unique``
    refuses a second claim). Stable: changing an id changes the step's output."""

    SCENE = 1  # gen-data: the random city
    CAMPAIGN = 2  # gen-data: UAV trajectories and users
    DAMAGE = 3  # gen-data: the damaged city
    DAMAGED_CAMPAIGN = 4  # gen-data: the campaign in the damaged city
    SPLIT = 11  # train-ckm: user split
    TRAIN = 12  # train-ckm: training
    TEST_NOISE = 13  # train-ckm: CEP noise of the test scores
    REPLAY = 14  # train-ckm: old-city rows replayed in an incremental update
    SUBSAMPLE = 21  # eval-ckm: row subsampling
    SWEEP = 22  # eval-ckm: CEP sweep
    REFERENCE = 23  # eval-ckm: position-posterior draws of the references
    SEEDS = 24  # eval-ckm: bootstrap of the test users (seed statistics)
    SIONNA_LINKS = 25  # eval-ckm: the test links Sionna RT also labels
    PPO = 31  # train-policy
    VALIDATE_WORLD = 41  # validate-world: cities and pairs


def stream_rng(seed: int, stream: int, *sub: int) -> np.random.Generator:
    """Independent generator number ``stream`` of a master seed (no hidden global state); ``sub``
    keys split a stream further (e.g. a CKM's training seed, ``train_ckm.seed``)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream, *sub)))


MEMORY_SHARE = 0.8
"""Largest share of the machine's physical memory a step may plan to use (:func:`check_memory`)."""


def physical_memory_bytes() -> int | None:
    """The machine's physical memory (None where ``os.sysconf`` cannot tell). [byte]"""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(need_bytes: float, what: str, available_bytes: int | None = None) -> None:
    """Refuse, before any work, a step whose estimated peak memory ``need_bytes`` exceeds
    :data:`MEMORY_SHARE` of the memory (one :class:`~ckmtool.errors.UserError` line that says
    ``what`` needs it, e.g. the key to lower). No check where the memory is unknown."""
    from ckmtool.errors import UserError

    if available_bytes is None:
        available_bytes = physical_memory_bytes()
        if available_bytes is None:
            return
    if need_bytes > MEMORY_SHARE * available_bytes:
        raise UserError(
            f"{what} need about {need_bytes / 2**30:,.1f} GiB, more than this machine's "
            f"{available_bytes / 2**30:,.1f} GiB allows"
        )


def sionna_trace(base, scene, uav, gu, *, ground: str, settings, cache_dir: Path, progress, source=None):
    """Sionna RT's gains of the pairs ``uav, gu`` in ``scene`` at ``base.radio``'s frequency
    (:func:`ckmtool.channel.sionna_backend.trace`; cached under ``cache_dir``; ``progress(done, total)``
    per traced UAV position): the one trace call of gen-data and validate-world. ``ground`` is the
    ITU name of ``base.channel_model.ground_material``; a scene that names its own ground
    (:attr:`~ckmtool.scene.Scene.ground_material`) is traced on that, as the world uses it."""
    from ckmtool.channel import sionna_backend

    return sionna_backend.trace(
        scene,
        uav,
        gu,
        frequency_hz=base.radio.frequency_hz,
        ground_itu_type=scene.ground_material or ground,
        settings=settings,
        cache_dir=cache_dir,
        progress=progress,
        **({"source": source} if source is not None else {}),
    )


def discard_checkpoint(folder: Path) -> None:
    """Remove a finished run's checkpoint folder, and ``.checkpoints/`` itself once it is empty."""
    import shutil

    folder = Path(folder)
    shutil.rmtree(folder, ignore_errors=True)
    try:
        folder.parent.rmdir()  # only succeeds when no other run keeps a checkpoint there
    except OSError:
        pass


def ensure_writable(folder: Path) -> Path:
    """Create ``folder`` and check that files can be written there, before any long work."""
    from ckmtool.artifacts import make_dirs

    folder = Path(folder)
    try:
        make_dirs(folder)  # recorded: a failing stage removes the folders it made (stages.common)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OSError(f"output folder {folder} is not writable ({exc.strerror or exc})") from None
    return folder


def sionna_source(path):
    """The Sionna RT scene a ``scene.parquet`` was imported from (its ``import`` metadata, written by
    ``ckmtool import-scene``), or None: what gen-data and validate-world trace instead of its prisms."""
    from ckmtool.artifacts import read_meta
    from ckmtool.channel.sionna_backend import SionnaSource

    if Path(path).suffix != ".parquet":
        return None
    info = read_meta(path).get("import")
    if (
        not isinstance(info, dict)
        or not str(info.get("source", "")).startswith("sionna:")
        and not str(info.get("source", "")).endswith(".xml")
    ):
        return None
    crop, ground = info.get("crop_m"), info.get("ground_z_m", 0.0)
    if not (isinstance(crop, list) and len(crop) == 4 and isinstance(ground, int | float)):
        return None
    return SionnaSource(scene=str(info["source"]), offset_m=(float(crop[0]), float(crop[1]), float(ground)))
