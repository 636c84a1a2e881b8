"""The application layer: one module per pipeline step, under the thin ``stages`` command line.

Each step module has ``run(base, params, layout, *, progress=None, ...)`` returning what it wrote:

- :mod:`~ckmtool.pipeline.gen_data`, :mod:`~ckmtool.pipeline.train_ckm`,
  :mod:`~ckmtool.pipeline.eval_ckm`, :mod:`~ckmtool.pipeline.train_policy`,
  :mod:`~ckmtool.pipeline.evaluate` and :mod:`~ckmtool.pipeline.figures` (``run(layout)``);
- :mod:`~ckmtool.pipeline.layout` (:class:`ArtifactLayout`: every artifact path),
  :mod:`~ckmtool.pipeline.runs` (:class:`RunName`: the run-name grammar),
  :mod:`~ckmtool.pipeline.inputs` (reading and checking inputs),
  :mod:`~ckmtool.pipeline.policy_io` (policy folders), :mod:`~ckmtool.pipeline.support`
  (random streams, the progress protocol) and :mod:`~ckmtool.pipeline.params_doc` (parameter keys).

Every table's columns and schema are in :mod:`ckmtool.schemas`. The step modules are imported on demand
(several need torch); this package imports nothing itself, its four names are imported on first use
(``--help`` reads :mod:`~ckmtool.pipeline.params_doc` without numpy).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ckmtool.pipeline.layout import ArtifactLayout
    from ckmtool.pipeline.runs import RunName
    from ckmtool.pipeline.support import no_progress, stream_rng

_LAZY = {
    "ArtifactLayout": "ckmtool.pipeline.layout",
    "RunName": "ckmtool.pipeline.runs",
    "no_progress": "ckmtool.pipeline.support",
    "stream_rng": "ckmtool.pipeline.support",
}
"""The package's names and the module each is imported from on first use."""

__all__ = ["ArtifactLayout", "RunName", "no_progress", "stream_rng"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
