# `dvc repro` regenerates every artifact from params.yaml (the paper profile); `make demo` runs the
# same stage code on the small profile. DVC calls the `ckmtool` on PATH: use `make reproduce`.
# Each stage lists the params keys it reads and exactly the modules its stage module imports, directly
# or not (written by `python tools/dvc_deps.py --write`); tests/test_dvc.py checks both against the code, and
# tests/test_stage_io.py runs every stage (small profile, strace) and checks that each file it reads
# is a dep and each file it writes an out. timings/ (wall-clock values) is deliberately no output.
stages:
  gen-data:
    cmd: ckmtool gen-data --params params.yaml --out artifacts
    deps:
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/config.py
      - ckmtool/datagen.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/gen_data.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/profiles.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/gen_data.py
    params:
      - base.seed
      - base.scenario
      - base.radio.frequency_hz
      - base.kinematics
      - base.channel
      - base.scene
      - base.channel_model
      - gen_data
    outs:
      - artifacts/data

  train-ckm:
    foreach:
      robust:
        kind: robust
        name: robust-cep5
      plain:
        kind: plain
        name: plain
    do:
      cmd: ckmtool train-ckm --params params.yaml --out artifacts --kind ${item.kind} --name ${item.name}
      deps:
        - artifacts/data/pathloss.parquet
        - artifacts/data/scene.parquet
        - ckmtool/__init__.py
        - ckmtool/artifacts.py
        - ckmtool/baselines.py
        - ckmtool/channel/__init__.py
        - ckmtool/channel/_direct.py
        - ckmtool/channel/_edges.py
        - ckmtool/channel/_kernel.py
        - ckmtool/channel/_polygon_direct.py
        - ckmtool/channel/_polygon_edges.py
        - ckmtool/channel/_reflections.py
        - ckmtool/channel/formulas.py
        - ckmtool/channel/params.py
        - ckmtool/channel/shadowing.py
        - ckmtool/channel/sionna_backend.py
        - ckmtool/channel/world.py
        - ckmtool/ckm/__init__.py
        - ckmtool/ckm/_city_polygons.py
        - ckmtool/ckm/_ray_search.py
        - ckmtool/ckm/architecture.py
        - ckmtool/ckm/city.py
        - ckmtool/ckm/evaluation.py
        - ckmtool/ckm/features.py
        - ckmtool/ckm/field.py
        - ckmtool/ckm/kriging.py
        - ckmtool/ckm/model.py
        - ckmtool/ckm/params.py
        - ckmtool/ckm/rays.py
        - ckmtool/ckm/references.py
        - ckmtool/ckm/training.py
        - ckmtool/ckm/uncertainty.py
        - ckmtool/config.py
        - ckmtool/errors.py
        - ckmtool/footprint.py
        - ckmtool/footprint_index.py
        - ckmtool/horizon.py
        - ckmtool/invocation.py
        - ckmtool/knowledge.py
        - ckmtool/layout.py
        - ckmtool/materials.py
        - ckmtool/pipeline/__init__.py
        - ckmtool/pipeline/inputs.py
        - ckmtool/pipeline/params_doc.py
        - ckmtool/pipeline/support.py
        - ckmtool/pipeline/train_ckm.py
        - ckmtool/positioning.py
        - ckmtool/predictor.py
        - ckmtool/profiles.py
        - ckmtool/registry.py
        - ckmtool/runs.py
        - ckmtool/scene.py
        - ckmtool/schemas.py
        - ckmtool/stats.py
        - ckmtool/units.py
        - ckmtool/wedge.py
        - ckmtool/yamlio.py
        - stages/__init__.py
        - stages/common.py
        - stages/train_ckm.py
      params:
        - base.seed
        - base.scenario  # the data set is checked against the mission's scene and altitude
        - train_ckm
      outs:
        - artifacts/ckm/${item.name}

  train-ckm-seed:  # the same maps with other training seeds (eval_ckm.replicate_seeds), scored by eval-ckm
    matrix:
      map:
        - {kind: robust, name: robust-cep5}
        - {kind: plain, name: plain}
      seed: ${eval_ckm.replicate_seeds}
    cmd: >-
      ckmtool train-ckm --params params.yaml --out artifacts --kind ${item.map.kind} --train-seed ${item.seed}
      --name ${item.map.name}-seed${item.seed}
    deps:
      - artifacts/data/pathloss.parquet
      - artifacts/data/scene.parquet
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/params.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/references.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/config.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/pipeline/train_ckm.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/train_ckm.py
    params:
      - base.seed
      - base.scenario
      - train_ckm
    outs:
      - artifacts/ckm/${item.map.name}-seed${item.seed}

  train-ckm-damaged:  # a map trained from scratch on the damaged city: what the update is compared with
    cmd: >-
      ckmtool train-ckm --params params.yaml --out artifacts --kind robust
      --data artifacts/data/pathloss_damaged.parquet --name robust-cep5-damaged
    deps:
      - artifacts/data/pathloss_damaged.parquet
      - artifacts/data/scene_damaged.parquet
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/params.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/references.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/config.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/pipeline/train_ckm.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/train_ckm.py
    params:
      - base.seed
      - base.scenario
      - train_ckm
    outs:
      - artifacts/ckm/robust-cep5-damaged

  update-ckm:  # dynamic city (paper Fig. 8): incremental update of the robust CKM on the damaged scene
    cmd: >-
      ckmtool train-ckm --params params.yaml --out artifacts --kind robust
      --init-from artifacts/ckm/robust-cep5 --data artifacts/data/pathloss_damaged.parquet
      --name robust-cep5-updated
    deps:
      - artifacts/data/pathloss_damaged.parquet
      - artifacts/data/scene_damaged.parquet
      - artifacts/data/pathloss.parquet  # the old city: replayed rows, and test users scored before / after
      - artifacts/data/scene.parquet
      - artifacts/ckm/robust-cep5
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/params.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/references.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/config.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/pipeline/train_ckm.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/train_ckm.py
    params:
      - base.seed
      - base.scenario
      - train_ckm
    outs:
      - artifacts/ckm/robust-cep5-updated

  eval-ckm:
    cmd: ckmtool eval-ckm --params params.yaml --out artifacts
    deps:
      - artifacts/data/pathloss.parquet
      - artifacts/data/scene.parquet
      - artifacts/ckm  # robust-cep5, plain and their other training seeds (<map>-seed<s>)
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/params.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/references.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/config.py
      - ckmtool/datagen.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/eval_ckm.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/pipeline/train_ckm.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/eval_ckm.py
    params:
      - base.seed
      - base.scenario
      - base.radio
      - eval_ckm
    outs:
      - artifacts/ckm_eval/cep_sweep.parquet
      - artifacts/ckm_eval/predictions.parquet
      - artifacts/ckm_eval/seeds.parquet
    metrics:
      - artifacts/ckm_eval/metrics.json:
          cache: false

  train-policy:  # the policies the paper compares, plus the oracle upper bound
    foreach: ${train_policy_runs}  # params.yaml: run name -> {knowledge, cep}
    do:
      cmd: ckmtool train-policy --params params.yaml --out artifacts --knowledge ${item.knowledge} --cep ${item.cep}
      deps:
        - artifacts/data/scene.parquet
        - artifacts/ckm/robust-cep5
        - artifacts/ckm/plain
        - ckmtool/__init__.py
        - ckmtool/artifacts.py
        - ckmtool/baselines.py
        - ckmtool/bounds.py
        - ckmtool/channel/__init__.py
        - ckmtool/channel/_direct.py
        - ckmtool/channel/_edges.py
        - ckmtool/channel/_kernel.py
        - ckmtool/channel/_polygon_direct.py
        - ckmtool/channel/_polygon_edges.py
        - ckmtool/channel/_reflections.py
        - ckmtool/channel/formulas.py
        - ckmtool/channel/params.py
        - ckmtool/channel/shadowing.py
        - ckmtool/channel/sionna_backend.py
        - ckmtool/channel/world.py
        - ckmtool/ckm/__init__.py
        - ckmtool/ckm/_city_polygons.py
        - ckmtool/ckm/_ray_search.py
        - ckmtool/ckm/architecture.py
        - ckmtool/ckm/city.py
        - ckmtool/ckm/evaluation.py
        - ckmtool/ckm/features.py
        - ckmtool/ckm/field.py
        - ckmtool/ckm/kriging.py
        - ckmtool/ckm/model.py
        - ckmtool/ckm/rays.py
        - ckmtool/ckm/training.py
        - ckmtool/ckm/uncertainty.py
        - ckmtool/compensation.py
        - ckmtool/config.py
        - ckmtool/env/__init__.py
        - ckmtool/env/core.py
        - ckmtool/env/frames.py
        - ckmtool/env/observation.py
        - ckmtool/env/spaces.py
        - ckmtool/env/uav_comm.py
        - ckmtool/env/vec.py
        - ckmtool/env/wrappers.py
        - ckmtool/errors.py
        - ckmtool/evaluation.py
        - ckmtool/footprint.py
        - ckmtool/footprint_index.py
        - ckmtool/horizon.py
        - ckmtool/imitation.py
        - ckmtool/invocation.py
        - ckmtool/kinematics.py
        - ckmtool/knowledge.py
        - ckmtool/layout.py
        - ckmtool/materials.py
        - ckmtool/pipeline/__init__.py
        - ckmtool/pipeline/inputs.py
        - ckmtool/pipeline/mission.py
        - ckmtool/pipeline/params_doc.py
        - ckmtool/pipeline/support.py
        - ckmtool/pipeline/train_policy.py
        - ckmtool/planners.py
        - ckmtool/policy.py
        - ckmtool/policy_io.py
        - ckmtool/positioning.py
        - ckmtool/predictor.py
        - ckmtool/profiles.py
        - ckmtool/registry.py
        - ckmtool/resume.py
        - ckmtool/runs.py
        - ckmtool/scene.py
        - ckmtool/schemas.py
        - ckmtool/stats.py
        - ckmtool/units.py
        - ckmtool/wedge.py
        - ckmtool/yamlio.py
        - stages/__init__.py
        - stages/common.py
        - stages/train_policy.py
      params:
        - base
        - train_policy
      outs:
        - artifacts/policy/${key}

  train-policy-seed:  # the same runs with other training seeds (evaluate.policy_seeds), flown by evaluate
    matrix:
      run: ${train_policy_runs}  # the run names (the keys)
      seed: ${evaluate.policy_seeds}
    cmd: >-
      ckmtool train-policy --params params.yaml --out artifacts --run ${item.run} --train-seed ${item.seed}
    deps:
      - artifacts/data/scene.parquet
      - artifacts/ckm/robust-cep5
      - artifacts/ckm/plain
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/bounds.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/compensation.py
      - ckmtool/config.py
      - ckmtool/env/__init__.py
      - ckmtool/env/core.py
      - ckmtool/env/frames.py
      - ckmtool/env/observation.py
      - ckmtool/env/spaces.py
      - ckmtool/env/uav_comm.py
      - ckmtool/env/vec.py
      - ckmtool/env/wrappers.py
      - ckmtool/errors.py
      - ckmtool/evaluation.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/imitation.py
      - ckmtool/invocation.py
      - ckmtool/kinematics.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/mission.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/pipeline/train_policy.py
      - ckmtool/planners.py
      - ckmtool/policy.py
      - ckmtool/policy_io.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/resume.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/train_policy.py
    params:
      - base
      - train_policy
    outs:
      - artifacts/policy/${item.run}-seed${item.seed}

  evaluate:
    cmd: ckmtool evaluate --params params.yaml --out artifacts
    deps:
      - artifacts/policy  # every run and its training-seed replicates <run>-seed<s>
      - artifacts/data/scene.parquet
      - artifacts/data/scene_damaged.parquet
      - artifacts/ckm/robust-cep5
      - artifacts/ckm/robust-cep5-updated
      - artifacts/ckm/plain
      - artifacts/ckm_eval/cep_sweep.parquet  # the CKM claims of summary.md
      - artifacts/ckm_eval/seeds.parquet  # claim C1, over training seeds
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/bounds.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/compensation.py
      - ckmtool/config.py
      - ckmtool/env/__init__.py
      - ckmtool/env/core.py
      - ckmtool/env/frames.py
      - ckmtool/env/observation.py
      - ckmtool/env/spaces.py
      - ckmtool/env/uav_comm.py
      - ckmtool/env/vec.py
      - ckmtool/errors.py
      - ckmtool/evaluation.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/kinematics.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/evaluate.py
      - ckmtool/pipeline/inputs.py
      - ckmtool/pipeline/mission.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/planners.py
      - ckmtool/policy_io.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/report.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/tour_planner.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/evaluate.py
    params:
      - base
      - evaluate
      - train_policy
    outs:
      - artifacts/eval  # episodes, trajectories, summary, users, paired (.parquet), summary.md, metrics.json

  figures:
    cmd: ckmtool figures --out artifacts
    deps:
      - artifacts/ckm_eval/cep_sweep.parquet
      - artifacts/ckm_eval/predictions.parquet
      - artifacts/ckm_eval/seeds.parquet  # the seed bands of the RMSE-vs-CEP figure
      - artifacts/policy
      - artifacts/eval
      - artifacts/data/scene.parquet
      - artifacts/data/scene_damaged.parquet
      - ckmtool/__init__.py
      - ckmtool/artifacts.py
      - ckmtool/baselines.py
      - ckmtool/channel/__init__.py
      - ckmtool/channel/_direct.py
      - ckmtool/channel/_edges.py
      - ckmtool/channel/_kernel.py
      - ckmtool/channel/_polygon_direct.py
      - ckmtool/channel/_polygon_edges.py
      - ckmtool/channel/_reflections.py
      - ckmtool/channel/formulas.py
      - ckmtool/channel/params.py
      - ckmtool/channel/shadowing.py
      - ckmtool/channel/sionna_backend.py
      - ckmtool/channel/world.py
      - ckmtool/ckm/__init__.py
      - ckmtool/ckm/_city_polygons.py
      - ckmtool/ckm/_ray_search.py
      - ckmtool/ckm/architecture.py
      - ckmtool/ckm/city.py
      - ckmtool/ckm/evaluation.py
      - ckmtool/ckm/features.py
      - ckmtool/ckm/field.py
      - ckmtool/ckm/kriging.py
      - ckmtool/ckm/model.py
      - ckmtool/ckm/rays.py
      - ckmtool/ckm/training.py
      - ckmtool/ckm/uncertainty.py
      - ckmtool/config.py
      - ckmtool/errors.py
      - ckmtool/footprint.py
      - ckmtool/footprint_index.py
      - ckmtool/horizon.py
      - ckmtool/invocation.py
      - ckmtool/knowledge.py
      - ckmtool/layout.py
      - ckmtool/materials.py
      - ckmtool/pipeline/__init__.py
      - ckmtool/pipeline/figures.py
      - ckmtool/pipeline/params_doc.py
      - ckmtool/pipeline/support.py
      - ckmtool/plotting.py
      - ckmtool/plotting_mission.py
      - ckmtool/positioning.py
      - ckmtool/predictor.py
      - ckmtool/profiles.py
      - ckmtool/registry.py
      - ckmtool/runs.py
      - ckmtool/scene.py
      - ckmtool/schemas.py
      - ckmtool/stats.py
      - ckmtool/units.py
      - ckmtool/wedge.py
      - ckmtool/yamlio.py
      - stages/__init__.py
      - stages/common.py
      - stages/figures.py
    outs:
      - artifacts/figures

# `dvc metrics show` reads these (top-level metrics may point inside an output folder).
metrics:
  - artifacts/eval/metrics.json

# `dvc plots show` renders these images (top-level plots may point inside an output folder).
plots:
  - artifacts/figures/ckm_rmse_vs_cep.png
  - artifacts/figures/ckm_decision_accuracy_vs_cep.png
  - artifacts/figures/fig7_ckm_predictions.png
