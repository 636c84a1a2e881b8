# `dvc repro` regenerates every artifact from params.yaml (the paper profile); `make demo` runs the
# same stage code on the small profile. DVC calls the `ckmtool` on PATH: use `make reproduce`.
stages:
  gen-data:
    cmd: ckmtool gen-data --params params.yaml --out artifacts
    deps:
      - ckmtool/scene.py
      - ckmtool/channel
      - ckmtool/datagen.py
      - ckmtool/units.py
      - ckmtool/config.py
      - ckmtool/artifacts.py
      - stages/gen_data.py
      - stages/common.py
    params:
      - base.seed
      - base.scenario
      - base.radio.frequency_hz
      - base.kinematics
      - base.channel
      - base.scene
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
        - ckmtool/ckm/features.py
        - ckmtool/ckm/model.py
        - ckmtool/ckm/training.py
        - ckmtool/ckm/params.py
        - ckmtool/ckm/evaluation.py
        - ckmtool/positioning.py
        - stages/train_ckm.py
      params:
        - base.seed
        - train_ckm
      outs:
        - artifacts/ckm/${item.name}

  update-ckm:  # dynamic city (paper Fig. 8): incremental update of the robust CKM on the damaged scene
    cmd: >-
      ckmtool train-ckm --params params.yaml --out artifacts --kind robust
      --init-from artifacts/ckm/robust-cep5 --data artifacts/data/pathloss_damaged.parquet
      --name robust-cep5-updated
    deps:
      - artifacts/data/pathloss_damaged.parquet
      - artifacts/data/scene_damaged.parquet
      - artifacts/data/pathloss.parquet
      - artifacts/ckm/robust-cep5
      - ckmtool/ckm/training.py
      - ckmtool/ckm/model.py
      - stages/train_ckm.py
    params:
      - base.seed
      - train_ckm
    outs:
      - artifacts/ckm/robust-cep5-updated

  eval-ckm:
    cmd: ckmtool eval-ckm --params params.yaml --out artifacts
    deps:
      - artifacts/data/pathloss.parquet
      - artifacts/data/scene.parquet
      - artifacts/ckm/robust-cep5
      - artifacts/ckm/plain
      - ckmtool/baselines.py
      - ckmtool/ckm/evaluation.py
      - stages/eval_ckm.py
    params:
      - base.seed
      - base.radio
      - eval_ckm
    outs:
      - artifacts/ckm_eval/cep_sweep.parquet
      - artifacts/ckm_eval/predictions.parquet
    metrics:
      - artifacts/ckm_eval/metrics.json:
          cache: false

  train-policy:  # the policies the paper compares, plus the oracle upper bound
    foreach:
      oracle-cep0: {knowledge: oracle, cep: 0}
      los-cep5: {knowledge: los, cep: 5}
      ckm-cep0: {knowledge: ckm, cep: 0}
      ckm-cep1: {knowledge: ckm, cep: 1}
      ckm-cep5: {knowledge: ckm, cep: 5}
      ckm-cep10: {knowledge: ckm, cep: 10}
      pec-cep5: {knowledge: pec, cep: 5}
      os-cep5: {knowledge: os, cep: 5}
    do:
      cmd: ckmtool train-policy --params params.yaml --out artifacts --knowledge ${item.knowledge} --cep ${item.cep}
      deps:
        - artifacts/data/scene.parquet
        - artifacts/ckm/robust-cep5
        - artifacts/ckm/plain
        - ckmtool/env/core.py
        - ckmtool/env/uav_comm.py
        - ckmtool/env/vec.py
        - ckmtool/env/observation.py
        - ckmtool/policy.py
        - ckmtool/imitation.py
        - ckmtool/planners.py
        - stages/train_policy.py
      params:
        - base
        - train_policy
      outs:
        - artifacts/policy/${key}

  evaluate:
    cmd: ckmtool evaluate --params params.yaml --out artifacts
    deps:
      - artifacts/policy
      - artifacts/ckm/robust-cep5
      - artifacts/ckm/plain
      - ckmtool/evaluation.py
      - ckmtool/env/core.py
      - ckmtool/env/observation.py
      - ckmtool/planners.py
      - stages/evaluate.py
    params:
      - base
      - evaluate
      - train_policy
    outs:
      - artifacts/eval/episodes.parquet
      - artifacts/eval/trajectories.parquet
      - artifacts/eval/summary.parquet
    metrics:
      - artifacts/eval/metrics.json:
          cache: false

  figures:
    cmd: ckmtool figures --out artifacts
    deps:
      - artifacts/ckm_eval/cep_sweep.parquet
      - artifacts/ckm_eval/predictions.parquet
      - artifacts/policy
      - ckmtool/plotting.py
      - stages/figures.py
    outs:
      - artifacts/figures

# `dvc plots show` renders these images (top-level plots may point inside an output folder).
plots:
  - artifacts/figures/ckm_rmse_vs_cep.png
  - artifacts/figures/ckm_decision_accuracy_vs_cep.png
  - artifacts/figures/fig7_ckm_predictions.png
