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

Every table's columns and schema are in :mod:`ckmtool.schemas`. The step modules are imported on demand (several need torch); this package imports only the light ones.
"""

from __future__ import annotations

from ckmtool.pipeline.layout import ArtifactLayout
from ckmtool.pipeline.runs import RunName
from ckmtool.pipeline.support import no_progress, stream_rng

__all__ = ["ArtifactLayout", "RunName", "no_progress", "stream_rng"]
