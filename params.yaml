# ckmtool parameters: one section per stage plus the shared `base`. The top level is the paper
# profile, and it equals the defaults of the parameter dataclasses (tests/test_config.py).
# dvc.yaml lists the exact keys each stage reads; command-line flags override single keys.
# `profiles:` overlays sections for smaller runs (`ckmtool <stage> --profile small`).
base:
  seed: 0
  scenario:
    size_m: [1000.0, 1000.0, 750.0]      # paper Sec. IV-A [m]
    altitude_m: [250.0, 750.0]           # H_min, H_max [m]
    n_users: 15
    user_height_m: [0.0, 250.0]          # paper: GUs between 0 and 250 m [m]
    scene_file: null                     # a YAML or scene.parquet file instead of a random city
  radio:
    frequency_hz: 2.0e9
    p_max_dbm: 26.0
    p_min_dbm: -70.0
    noise_dbm: -104.0
    bandwidth_hz: 1.0e6
    payload_bits: 26.0e6
  kinematics:
    v_max_mps: 50.0
    a_max_mps2: 20.0
    slot_s: 1.0                          # choice: the paper's eq. (1) has no explicit slot length
    t_max_slots: 160
  channel:
    shadowing: true
    vegetation: true
    ground_reflection: true              # the ground ray: removes the 1.3 dB LoS bias against Sionna RT
    wall_reflections: true               # first-order wall reflections (docs/channel.md section 5a)
    double_wall_reflections: false       # second-order ones too (two walls: street canyons)
    diffraction: utd                     # utd (single-edge UTD rays; Sionna RT agrees), deygout or epstein
  scene:                                 # random city (ITU-R P.1410 style), see docs/mission.md
    size_m: [1000.0, 1000.0, 750.0]      # must equal scenario.size_m (unless scenario.scene_file)
    n_buildings: 60
    building_side_m: [20.0, 60.0]
    building_height_scale_m: 60.0
    building_height_m: [10.0, 240.0]
    n_plants: 40
    plant_side_m: [10.0, 40.0]
    plant_height_m: [5.0, 25.0]
    keep_clear_m: 50.0
  channel_model:                         # world-model constants: ckmtool.channel.ChannelParams, docs/channel.md
    sigma_los_db: 4.0                    # 3GPP TR 38.901 Table 7.4.1-1 (UMa LoS) [dB]
    sigma_nlos_db: 6.0                   # 3GPP TR 38.901 Table 7.4.1-1 (UMa NLoS) [dB]
    shadow_corr_m: 50.0                  # 3GPP TR 38.901 Table 7.5-6 [m]
    shadow_features: 1024
    shadow_grid_m: 1.0                   # [m]
    max_diffraction_db: 40.0             # [dB]
    max_vegetation_db: 30.0              # [dB]
    ground_material: [15.0, -0.1, 0.035, 1.63]  # ITU-R P.2040-3 Table 3, medium dry ground
    wall_material: [5.24, 0.0, 0.0462, 0.7822]  # ITU-R P.2040-3 Table 3, concrete (wall reflections)
    chunk_pairs: 4096                    # performance only
    workers: 1                           # performance only (null: min(cpu_count, 8) threads)

gen_data:
  n_uav_positions: 20000
  trajectory_steps: 20                   # 20 positions per flight -> 15 000 distinct users (see docs/data.md)
  users_per_batch: 15
  damaged: true
  damaged_fraction: 0.3
  damaged_n_uav_positions: 4000
  backend: embedded                      # embedded (world model) | sionna (Sionna RT labels, `make sionna`)
  sionna_max_depth: 3                    # backend sionna: interactions per path
  sionna_samples_per_src: 10000000       # backend sionna: rays per UAV position (10^6 missed paths on a real city)
  sionna_trace_source: true              # backend sionna: an import of a Sionna scene traced from its meshes

train_ckm:
  split_fractions: [0.8, 0.1, 0.1]       # train / validation / test users (no user in two splits)
  max_train_rows: 0                      # 0 = all
  seed: 0                                # training seed of the map; the user split stays on base.seed
  replay_fraction: 1.0                   # update (--init-from): old-city rows replayed, share of the new rows
  model:
    kind: robust                         # robust (PEC) or plain (the paper's ordinary CKM)
    cep_m: 5.0                           # the paper trains with CEP = 5 m [m]
    convention: paper
    noisy_fraction: null                 # null: the paper's "half of the input samples" (0.5) for the noise flag, 0.25 for the CEP input
    cep_max_m: 25.0                      # field.error_input cep: noisy rows' CEP uniform in (0, 25] m [m]
    epochs: 60
    batch_size: 1024
    lr: 1.0e-3
    weight_decay: 1.0e-5
    patience: 8
    lr_decay_factor: 0.5
    lr_decay_patience: 3
    arch: field                          # field (ckmtool.ckm.field, the default) or paper (residual MLP, the reproduction)
    field:                               # ckmtool.ckm.field.FieldArchitecture (arch: field)
      grid_cells_m: [100.0, 50.0, 25.0, 12.5]  # learned grids of the user's (x, y) [m]
      grid_features: 4
      hidden: [128, 128]                 # MLP on the link and city features
      jitter_m: 3.0                      # training only: jitter of the grid position [m]
      rays: true                         # + edge and wall rays of blocked links (ckmtool.ckm.rays)
      error_input: cep                   # cep: the query's CEP is an input (flag: the paper's noise flag)
      field_quadrature: 3                # cep: Gauss-Hermite nodes per axis of the field's error average
      kriged_field: true                 # cep: after training the field is the training users' own, kriged (ckm.md)
      kriged_step_m: 2.5                 # its lattice's node spacing [m]
      ray_wedge: wedge                   # rays: utd_loss_db's wedge (wedge: the building's material; pec)
      ray_wall_material: concrete        # rays: the walls' material where the scene names none
      ray_search_m: 1000.0               # rays: edges searched within this of a link (ellipse) [m]
      ray_min_power: 1.0e-09             # rays: knife-edge power floor of the leg-tested edge rays
      ray_two_walls: false               # rays: + the two-wall reflections (the city profile's world has them)
      exact_average: true                # cep, robust: its exact-position network averaged over small errors (ckm.md)
    architecture:                        # ckmtool.ckm.model.CkmArchitecture (arch: paper)
      width: 256
      n_blocks: 3
      scene_dim: 32
      max_buildings: 64
      max_plants: 48
      geometry_features: true            # choice: + log-distance, horizontal distance, elevation sine

eval_ckm:
  ceps_m: [0, 1, 2, 5, 10, 15, 20, 25]
  convention: paper
  methods: [robust, plain, knn, ann, gp, los-fit, los-preset]
  robust_ckm: ckm/robust-cep5
  plain_ckm: ckm/plain
  replicate_seeds: [1, 2]                # + ckm/<map>-seed<s> (train-ckm --seed s): RMSE over 3 training seeds
  los_preset: urban
  knn_neighbors: 10
  ann_hidden: [128, 128]
  baseline_train_rows: 100000
  max_test_rows: 60000
  prediction_samples: 400
  references: [ref-geometry, ref-kriging, ref-kriging-posterior]  # world-model floors, not maps
  reference_neighbors: 32                # kriging: nearest training users
  reference_draws: 32                    # ref-kriging-posterior: draws of the true position per link
  sionna_positions: 0                    # >0: test links of that many UAV positions judged by Sionna RT too
  sionna_samples_per_src: 10000000       # sionna_positions: rays per UAV position

train_policy:                            # paper profile (Table I); `fast` and `small` overlay it
  knowledge: pec                         # oracle, los, ckm, pec, os
  cep_m: 5.0
  convention: paper
  episodes: 40000                        # paper: M = 40 000
  n_envs: 64                             # n_envs, n_steps, batch_size, n_epochs: not fixed by the paper,
  learning_rate: 1.0e-5                  # paper;  chosen for speed (docs/mission.md, "PPO settings")
  n_steps: 160                           # one T_max per roll-out and environment
  batch_size: 256
  n_epochs: 5
  gamma: 0.99                            # paper
  gae_lambda: 0.95
  clip_range: 0.2                        # paper
  ent_coef: 0.0
  log_std_init: 0.0
  net_arch_pi: [256, 256]                # paper: actor 96-256-256-4
  net_arch_vf: [256, 256]                # paper: critic 96-256-256-1
  normalize_obs: false
  normalize_reward: true
  reward_shaping: none                   # the paper's reward; `potential` adds potential-based shaping
  shaping_weight: 1.0
  user_order: index                      # the paper's fixed user order; `priority`: most urgent first
  heading_frame: absolute                # the paper's action; target: heading relative to the target (ckmtool.env.frames)
  link_feedback: false                   # the paper's observation; true: + last slot's bits and link state per user
  imitation_missions: 0                  # warm start off (the paper); see profiles.fast
  imitation_expert: greedy
  dagger_rounds: 0
  dagger_missions: 200
  imitation_epochs: 30
  dagger_epochs: 30                      # passes of each DAgger refit (from the previous round's actor)
  imitation_lr: 1.0e-3
  imitation_batch_size: 512
  dagger_select: best                    # keep the DAgger actor whose own flights succeeded most (or: last)
  critic_warmup_episodes: 0
  home_radius_m: 25.0
  robust_ckm: ckm/robust-cep5
  plain_ckm: ckm/plain
  truth: world                         # who decides delivery: world model, or ckm (paper Sec. III-D)
  truth_ckm: ckm/robust-cep5           # the CKM that decides it with truth: ckm (flag 0, true positions)
  compensation: none                   # online belief correction from link outcomes: none (paper) | offset
  checkpoint_every_episodes: 500
  seed: 0                                # training seed (PPO, warm start, DAgger); s > 0 writes policy/<run>-seed<s>

# The policy runs that train-policy trains, declared once: dvc.yaml loops over them (`foreach`), the
# Makefile reads them, and evaluate.policies flies them (tests/test_dvc.py checks that it lists them
# all, in this order). A name is the run's folder <knowledge>-cep<cep> (ckmtool.config.policy_runs).
train_policy_runs:
  oracle-cep0: {knowledge: oracle, cep: 0}
  los-cep5: {knowledge: los, cep: 5}
  ckm-cep0: {knowledge: ckm, cep: 0}
  ckm-cep1: {knowledge: ckm, cep: 1}
  ckm-cep5: {knowledge: ckm, cep: 5}
  ckm-cep10: {knowledge: ckm, cep: 10}
  pec-cep5: {knowledge: pec, cep: 5}
  os-cep5: {knowledge: os, cep: 5}

evaluate:
  # the two references (planner, greedy), then every run of train_policy_runs
  policies: [planner, greedy, oracle-cep0, los-cep5, ckm-cep0, ckm-cep1, ckm-cep5, ckm-cep10, pec-cep5, os-cep5]
  policy_seeds: []                       # + policy/<run>-seed<s> (train-policy --train-seed s), same layouts; ~1.7 h a seed (2 lanes)
  n_episodes: 500                        # paper: averages over 500 runs
  layout_seed: 1000                      # evaluation layouts, distinct from training
  batch: 50
  dynamic: true                          # also fly the damaged city (paper Fig. 8)
  updated_ckm: ckm/robust-cep5-updated
  dynamic_pec: pec-cep5                  # flown as pec-damaged with the updated map
  dynamic_os: os-cep5                    # flown as os-damaged with the stale map
  truth: world                           # who decides delivery: world model, or ckm (paper Sec. III-D)
  truth_ckm: ckm/robust-cep5             # truth: ckm in the original city (updated_ckm in the damaged one)
  compensation: none                     # online belief correction of every job: none | offset
  compensated: []                        # runs flown again with compensation: offset, as <run>+offset
  bound_layouts: 0                       # layouts whose lower bounds are computed (the first; 0: all)
  folder: eval                           # output folder; another name keeps a second evaluation beside it

validate_world:                          # embedded world vs Sionna RT (needs `make sionna`), docs/validation.md
  n_cities: 2
  scene_files: []                        # scene files (e.g. import-scene crops) instead of random cities
  trace_source: true                     # an imported Sionna scene: trace its own meshes, not the prisms
  n_pairs: 200
  nlos_fraction: 0.5
  n_uavs: 10                             # UAV positions per city (one Sionna source each)
  user_height_m: 1.5                     # [m]
  options_ground_reflection: true        # the `options` world compared beside base.channel
  options_wall_reflections: true
  options_double_wall_reflections: false
  options_diffraction: deygout          # the knife-edge world (docs/validation.md)
  max_depth: 3                           # Sionna path solver
  samples_per_src: 10000000              # 1e6 missed paths on a real city (docs/validation.md); 1e7 and 3e7 agree
  weld_source: true                      # a source scene: each building's wall + roof meshes as one (roof edges diffract)
  keep_source_thickness: false           # a source scene: its materials as half-space layers, not its own 0.1 m slabs

profiles:
  small:                                 # demo and CI: the same stages with smaller numbers
    gen_data:
      n_uav_positions: 2000
      damaged_n_uav_positions: 500
    train_ckm:
      model:
        epochs: 8
        batch_size: 512
        field:
          hidden: [64, 64]
          kriged_step_m: 10.0            # a fraction of its users' spacing (about 30 m)
        architecture:                    # with --set train_ckm.model.arch=paper
          width: 64
          n_blocks: 2
    eval_ckm:
      ceps_m: [0, 5, 10, 25]
      replicate_seeds: [1]               # 2 training seeds (the paper profile: 3)
      baseline_train_rows: 20000
      max_test_rows: 5000
      ann_hidden: [64, 64]
      prediction_samples: 200
      reference_neighbors: 16
      reference_draws: 8
    train_policy:
      episodes: 40
      n_envs: 8
      n_steps: 64
      batch_size: 128
      n_epochs: 2
      learning_rate: 3.0e-4
      checkpoint_every_episodes: 20
      user_order: priority               # a small warm start, so that the demo's policies fly
      imitation_missions: 40
      dagger_rounds: 1
      dagger_missions: 40
      imitation_epochs: 20
      dagger_epochs: 20
      critic_warmup_episodes: 40
    evaluate:
      policy_seeds: [1]                  # 2 training seeds per policy (CI and the demo fly the replicates)
      n_episodes: 20
      batch: 20
  city:                                  # a real city's mission (docs/extending.md): the street-level
    base:                                #   scenario beside the paper's; combine: --profile fast+city
      scenario:
        user_height_m: [1.5, 1.5]        # users at street level, outside buildings [m]
      channel:
        double_wall_reflections: true    # street canyons: the NLoS links' two-wall rays (docs/validation.md)
    train_ckm:
      model:
        field:
          rays: true                     # the edge and wall rays of blocked links (docs/ckm.md, "Cost" on munich)
          ray_two_walls: true            #   and the two-wall rays that the city's world has (docs/ckm.md)
    evaluate:
      bound_layouts: 10                  # a bound costs ~30 s per layout on a thousand buildings
  sionna:                                # eval-ckm judges every map by Sionna RT too (make sionna): the test
    eval_ckm:                            #   links of 60 UAV positions traced at 10^7 rays (munich: 8 positions
      sionna_positions: 60               #   per 3 min beside a policy training, so about 25 min; docs/benchmarks.md)
  one-seed:                              # the seed-0 policies only (e.g. --profile fast+city+one-seed)
    evaluate:
      policy_seeds: []
  fast:                                  # tuned for a 2-core laptop (see docs/mission.md, "Policy training")
    train_policy:
      episodes: 2000                     # PPO episodes after the warm start
      n_envs: 8                          # the settings of docs/results.md (the paper profile's 64 and 5
      n_epochs: 10                       # learn as well here: docs/mission.md, "PPO settings")
      learning_rate: 3.0e-5
      log_std_init: -3.0                 # std 0.05: PPO explores close to the cloned actor
      reward_shaping: potential
      user_order: priority               # most urgent user first (ckmtool.env.observation)
      imitation_missions: 1000           # warm start: clone the greedy policy ...
      imitation_expert: greedy
      dagger_rounds: 5                   # ... then 5 DAgger rounds of 300 missions
      dagger_missions: 300
      imitation_epochs: 20
      dagger_epochs: 5                   # refits continue from the last round's actor
      link_feedback: true                # + last slot's bits and link state per user
      heading_frame: target              # heading relative to the target: the clone does not meet the seam
      critic_warmup_episodes: 400        # PPO trains only the critic first
    evaluate:
      policy_seeds: [1, 2]               # 3 training seeds per policy: claims judged over seeds
      compensated: [pec-cep5]            # pec also flown with the online compensation

