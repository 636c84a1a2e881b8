"""The application layer: one module per pipeline step, under the thin ``stages`` command line.

Each step module has ``run(base, params, layout, *, progress=None, ...)`` returning what it wrote:
:mod:`~ckmtool.pipeline.gen_data`, :mod:`~ckmtool.pipeline.train_ckm`,
:mod:`~ckmtool.pipeline.eval_ckm`, :mod:`~ckmtool.pipeline.train_policy`,
:mod:`~ckmtool.pipeline.evaluate`, :mod:`~ckmtool.pipeline.figures` (``run(layout)``),
:mod:`~ckmtool.pipeline.validate_world` and :mod:`~ckmtool.pipeline.export_sb3`; beside them
:mod:`~ckmtool.pipeline.inputs` (reading and checking a stage's inputs),
:mod:`~ckmtool.pipeline.support` (random streams, the progress protocol) and
:mod:`~ckmtool.pipeline.params_doc` (parameter keys, read without importing the library).

The library below never imports this package: the artifact paths (:mod:`ckmtool.layout`), run names
(:mod:`ckmtool.runs`) and the policy file format (:mod:`ckmtool.policy_io`) are library modules.
This package imports nothing itself (several steps need torch; ``--help`` reads ``params_doc``).
"""
