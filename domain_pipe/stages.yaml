# The pipeline's dependency graph. `domain-pipe repro TARGET` builds a target's nodes,
# upstream first, reusing every artifact whose key (params, inputs, code, versions) exists.
#
#   stages:  implementations (a module exposing STAGE) and their parameters per profile,
#            applied over the defaults of the stage's params dataclass (the one source of
#            defaults; `paper` keeps them). A stage's params are {its engine config(s), seed}:
#            nested mappings (`method: {total_steps: ...}`), or dotted in --set
#            (`--set toy-domain-s0.method.cql_lambda=1`)
#   nodes:   uses of a stage in the graph, with node-level params and inputs from other nodes;
#            `foreach: {var: [values]}` makes one node per value, `{var}` substituted
#   targets: named sets of nodes (one per table/figure of the paper, plus `toy` and `paper`)

default_profile: cpu
profiles:
  paper: the paper's budgets (1M gradient steps, 1M-sample datasets, 5 seeds); needs a GPU
  cpu: a reduced budget (data to D4RL's medium level, 16k gradient steps at the paper's network and ensemble sizes, policies at precision auto = bf16 where the hardware multiplies it natively (a CPU with amx_bf16 or avx512_bf16, a CUDA device with bf16), else fp32, chosen when a run is planned, so keys hold the value); the evidence target measured 5.4 core-hours on a 2-core Zen 5 with avx512_bf16 at bf16 (13.7 at fp32, docs/design.md §7.2); emulated bf16 would be 16-24x slower than fp32
  smoke: minutes; what CI runs end to end (its numbers show that the pipeline runs, not how the methods compare)

stages:
  make-dataset-toy:
    module: domain_pipe.stages.make_dataset_toy
  plot-toy-data:
    module: domain_pipe.stages.plot_toy_data
  plot-toy-model:
    module: domain_pipe.stages.plot_toy_model
  toy-q-analysis:
    module: domain_pipe.stages.toy_q_analysis
  toy-ablation:
    module: domain_pipe.stages.toy_ablation
  train-sac-online:
    module: domain_pipe.stages.train_sac_online
    params:
      # cpu: until the level (mean of the last 3 evaluations) reaches D4RL's medium level for
      # the env (normalised 44 hopper, 40 halfcheetah, 62 walker2d), or 300k steps: the data of
      # the medium and medium-replay levels, no expert (docs/design.md §2.4, issue 33)
      cpu: {online: {total_steps: 300000, target_level: medium, start_steps: 5000, eval_every: 5000,
                     eval_episodes: 5}}
      smoke: {online: {total_steps: 3000, start_steps: 1000, eval_every: 1000, eval_episodes: 2,
                       checkpoint_every: 1000,
                       sac: {actor_hidden: [64, 64], critic_hidden: [64, 64]}}}
  make-dataset-random:
    module: domain_pipe.stages.make_dataset_random
    params:
      cpu: {transitions: 100000}
      smoke: {transitions: 5000}
  make-dataset-mujoco:
    module: domain_pipe.stages.make_dataset_mujoco
    params:
      cpu: {transitions: 100000}
      smoke: {transitions: 5000}
  import-dataset:
    module: domain_pipe.stages.import_dataset
  export-minari:
    module: domain_pipe.stages.export_minari
  fit-model:
    module: domain_pipe.stages.fit_model
    params:
      # cpu: 60 epochs at lr 1e-3 (MBPO's, and the published baselines' code): at the paper's
      # 1e-4 the cap leaves the model at twice the holdout MSE, still falling, and MOPO does not
      # learn on it (halfcheetah-medium-replay: 1.155 vs 0.533, score -2.1 vs 36.3; docs/design.md §5.3)
      cpu: {ensemble: {max_epochs: 60, lr: 0.001}}
      smoke: {ensemble: {max_epochs: 3, hidden: [64, 64, 64, 64]}}
  train-policy:
    module: domain_pipe.stages.train_policy
    params:
      # cpu: 16k steps at the paper's sizes, within the evidence's 12 core-hours (issue 33):
      # smaller networks lost MOPO 6-14 points at every step count (the sizing check,
      # docs/design.md §7.2); precision auto: bf16 matmuls where the hardware has bf16 units
      # (2.2-3.5x faster updates on a bf16 CPU; at fp32 the build measured 13.7 core-hours), fp32
      # elsewhere (emulated bf16 is 16-24x slower), chosen at plan time: keys hold fp32 or bf16
      # (docs/design.md §7.2, issue 42); evaluated every 1000 steps, so a score is its last 4k steps'
      cpu: {precision: auto, method: {total_steps: 16000, rollout_batch: 5000, eval_every: 1000, eval_episodes: 5,
                     checkpoint_every: 4000}}
      smoke: {method: {total_steps: 300, rollout_every: 100, rollout_batch: 500, eval_every: 100,
                       eval_episodes: 1, checkpoint_every: 100, disc_hidden: 64,
                       sac: {actor_hidden: [64, 64], critic_hidden: [64, 64]}}}
  train-bc:
    module: domain_pipe.stages.train_bc
    params:
      # behaviour cloning, a reference of Table 2 (docs/design.md §5.6): train-policy's steps
      # and evaluation schedule per profile, so its score is read as theirs
      cpu: {method: {total_steps: 16000, eval_every: 1000, eval_episodes: 5}}
      smoke: {method: {total_steps: 300, eval_every: 100, eval_episodes: 1, hidden: [64, 64]}}
  sweep-table:
    module: domain_pipe.stages.sweep_table
  eval-robustness:
    module: domain_pipe.stages.eval_robustness
    params:
      cpu: {episodes: 5}
      smoke: {episodes: 1, ad_steps: 3}
  robustness:
    module: domain_pipe.stages.robustness
  report:
    module: domain_pipe.stages.report
  eval-model-error:
    module: domain_pipe.stages.eval_model_error
    params:
      smoke: {starts: 20, bc_steps: 300}

nodes:
  # The toy MDP (paper §5, Fig. 6)
  toy-dataset:
    stage: make-dataset-toy
  toy-fig6a:
    stage: plot-toy-data
    inputs: {dataset: toy-dataset}
  toy-model:
    stage: fit-model
    inputs: {dataset: toy-dataset}
    # 1000 transitions: an epoch is 4 steps at batch 256, and at the paper's lr 1e-4 the
    # 5-epoch patience ends the fit long before it fits (measured: elite holdout MSE 0.016,
    # |error| 0.13 at s=0 in the data region); lr 1e-3 (MBPO's) with batch 32 fits (MSE 8e-4,
    # |error| 0.016). Trained to early stopping under every profile.
    # 4 x 64, not the D4RL model's 4 x 200, for a one-dimensional MDP: a toy DOMAIN update runs
    # about 4x faster and both toy claims hold (docs/design.md §6.10b); pinned so that the toy
    # target is the same under every profile, as its policy nodes are.
    params: {ensemble: {lr: 0.001, batch_size: 32, max_epochs: null,
                        hidden: [64, 64, 64, 64]}}
  toy-fig6b:
    stage: plot-toy-model
    inputs: {model: toy-model}
  # DOMAIN vs COMBO on the toy MDP, 3 seeds each: 3000 iterations as in the paper's Fig. 6;
  # 64-unit networks (a 1-D problem; the whole toy target stays within minutes on 2 cores);
  # fp32 under every profile, as every toy policy node (the cpu profile's auto is its MuJoCo runs')
  toy-{algo}-s{seed}:
    foreach: {algo: [domain, combo], seed: [0, 1, 2]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32,
             method: &toy_method {algo: "{algo}", total_steps: 3000, rollout_every: 1000,
                      rollout_batch: 1000, rollout_length: 5, cql_lambda: 5.0, eval_every: 1000,
                      eval_episodes: 10, checkpoint_every: 1000, disc_hidden: 64,
                      sac: {actor_hidden: [64, 64], critic_hidden: [64, 64]}}}
  toy-fig6cd:
    stage: toy-q-analysis
    inputs: {dataset: toy-dataset, model: toy-model,
             policy_domain_s0: toy-domain-s0, policy_domain_s1: toy-domain-s1, policy_domain_s2: toy-domain-s2,
             policy_combo_s0: toy-combo-s0, policy_combo_s1: toy-combo-s1, policy_combo_s2: toy-combo-s2}

  # Which reading of the paper reproduces its toy claims (docs/design.md §6.4): 5 seeds per
  # variant, the toy runs' settings (&toy_method) with one thing changed per variant. The
  # variant is the node name between toy-abl- and -s{seed}; toy-ablation reads the config from
  # each agent. domain-batch-kl is the default (ω over the batch's pairs, Eq. 9), so its seeds
  # 0-2 are the toy target's DOMAIN runs (same key); the ω estimators (kl3, ratio), the
  # normalised discriminators and the deterministic backup are measured against domain-state-kl,
  # the state reading, because a state run takes ~1 min on 2 cores and a batch run ~3.5.
  # uniform-state (COMBO's penalty on DOMAIN's engine; -det with the deterministic backup) is
  # the baseline every verdict is measured against, combo is COMBO as published (every row's
  # state, π(·|s′) actions, deterministic backup) and domain-lambda0 the control without any
  # penalty.
  toy-abl-domain-batch-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain}}
  toy-abl-domain-action-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: action}}
  # the factored reading (ĝ's mass weighs each state, its shape the actions) and the uniform-ω
  # controls of the pair readings (ĝ ≡ 1: what the reading does without the discriminators)
  toy-abl-domain-factored-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: factored}}
  toy-abl-uniform-batch-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega: uniform,
                                      omega_at: batch}}
  toy-abl-uniform-factored-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega: uniform,
                                      omega_at: factored}}
  toy-abl-domain-state-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state}}
  toy-abl-domain-state-kl3-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state, omega: kl3}}
  toy-abl-domain-state-ratio-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state, omega: ratio}}
  toy-abl-domain-state-kl-norm-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state,
                                      disc_normalize: true}}
  toy-abl-domain-state-kl-det-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state,
                                      sac: {actor_hidden: [64, 64], critic_hidden: [64, 64],
                                            backup_entropy: false}}}
  toy-abl-domain-lambda0-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega_at: state,
                                      cql_lambda: 0.0}}
  toy-abl-uniform-state-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega: uniform}}
  toy-abl-uniform-state-det-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: domain, omega: uniform,
                                      sac: {actor_hidden: [64, 64], critic_hidden: [64, 64],
                                            backup_entropy: false}}}
  toy-abl-combo-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", precision: fp32, method: {<<: *toy_method, algo: combo}}
  toy-ablation:
    stage: toy-ablation
    inputs: {dataset: toy-dataset, model: toy-model, "run_*": "toy-abl-*"}
  # The toy target's first claim, what ω alone does: the ablation's default (domain-batch-kl)
  # against its baseline (uniform-state: ω uniform at state, COMBO's penalty on DOMAIN's engine),
  # 5 seeds each, on the same runs (keys) and at the stage's defaults, so its claims.json holds
  # the full ablation's numbers for that comparison (docs/design.md §6.10c). The default's seeds
  # 0-2 are the toy target's toy-domain-s0..2 (the same keys as toy-abl-domain-batch-kl-s0..2).
  toy-omega:
    stage: toy-ablation
    inputs: {dataset: toy-dataset, model: toy-model,
             run_domain-batch-kl-s0: toy-domain-s0, run_domain-batch-kl-s1: toy-domain-s1,
             run_domain-batch-kl-s2: toy-domain-s2, run_domain-batch-kl-s3: toy-abl-domain-batch-kl-s3,
             run_domain-batch-kl-s4: toy-abl-domain-batch-kl-s4,
             "run_uniform-state-s*": "toy-abl-uniform-state-s*"}

  # D4RL-style MuJoCo datasets: one online SAC run per env feeds every level
  sac-{env}:
    foreach: {env: [hopper, halfcheetah, walker2d]}
    stage: train-sac-online
    params: {env: "{env}"}
  "{env}-random":
    foreach: {env: [hopper, halfcheetah, walker2d]}
    stage: make-dataset-random
    params: {env: "{env}"}
  "{env}-{level}":
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, expert, medium-expert]}
    stage: make-dataset-mujoco
    params: {env: "{env}", level: "{level}"}
    inputs: {sac: "sac-{env}"}

  # The dynamics models of the paper's nine datasets, one per seed: a policy seed seeds its own
  # model (as OfflineRL-Kit's scripts fit one per run), so the spread over seeds and the rliable
  # intervals include the model's fitting variance. Fig. 4 measures the seed-0 models.
  model-{env}-{level}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              seed: [0, 1, 2, 3, 4]}
    stage: fit-model
    inputs: {dataset: "{env}-{level}"}
    params: {seed: "{seed}"}
  model-error-{env}-{level}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert]}
    stage: eval-model-error
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s0"}

  # Table 5: λ ∈ {0.5, 5} × H ∈ {1, 5} on the nine datasets; Table 44: λ ∈ {0.1, 0.5, 1, 5} at
  # the dataset's H, and H ∈ {1, 3, 5, 7} at the dataset's λ (paper §5.1, the stage's defaults).
  # Cells are ordinary train-policy nodes (`domain-pipe sweep table5` runs them in parallel);
  # cells of the two tables with the same parameters have the same key and are built once.
  # Per profile: paper 5 seeds, cpu 3 (seeds 0-2), smoke hopper-medium-replay with seed 0.
  t5-{env}-{level}-l{lam}-h{h}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              lam: [0.5, 5], h: [1, 5], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {cql_lambda: "{lam}", rollout_length: "{h}"}}
  t44lam-{env}-{level}-l{lam}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              lam: [0.1, 0.5, 1, 5], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {cql_lambda: "{lam}"}}
  t44h-{env}-{level}-h{h}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              h: [1, 3, 5, 7], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {rollout_length: "{h}"}}
  # the tables, one sweep-table node per profile's cells (a list of patterns wires one input
  # per matched node, named cell_<node>)
  table5-paper:
    stage: sweep-table
    inputs: {"cell_*": "t5-*"}
  table5-cpu:
    stage: sweep-table
    inputs: {"cell_*": ["t5-*-s0", "t5-*-s1", "t5-*-s2"]}
  table5-smoke:
    stage: sweep-table
    inputs: {"cell_*": "t5-hopper-medium-replay-*-s0"}
  table44-paper:
    stage: sweep-table
    inputs: {"cell_*": ["t44lam-*", "t44h-*"]}
  table44-cpu:
    stage: sweep-table
    inputs: {"cell_*": ["t44lam-*-s0", "t44lam-*-s1", "t44lam-*-s2", "t44h-*-s0", "t44h-*-s1",
                        "t44h-*-s2"]}
  table44-smoke:
    stage: sweep-table
    inputs: {"cell_*": ["t44lam-hopper-medium-replay-*-s0", "t44h-hopper-medium-replay-*-s0"]}

  # Table 2 (and Fig. 7, the cost table): DOMAIN, COMBO and MOPO on the nine datasets, COMBO
  # and MOPO as their authors ran them (their published settings and per-dataset H and β / c),
  # DOMAIN with the paper's per-dataset H and λ; and COMBO's penalty on DOMAIN's engine (DOMAIN
  # with ω uniform), the same-engine ablation. Per profile: paper 5 seeds, cpu seeds 0-2,
  # smoke seed 0.
  t2-{algo}-{env}-{level}-s{seed}:
    foreach: {algo: [domain, combo, mopo], env: [hopper, halfcheetah, walker2d],
              level: [medium, medium-replay, medium-expert], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: "{algo}"}}
  t2-domain-omega-uniform-{env}-{level}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain, omega: uniform}}
  # DOMAIN's other penalty readings (docs/design.md §6.4) on hopper-medium-replay, beside the
  # default (batch: the t2-domain node), the runs that choose the default reading by their
  # scores and diagnostics (penalty_states_effective, Spearman(ℓ, true error)).
  readings-{env}-{level}-{at}-s{seed}:
    foreach: {env: [hopper, halfcheetah], level: [medium-replay], at: [state, action, factored],
              seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain, omega_at: "{at}"}}
  # DOMAIN with a perfect error signal (issue 43, docs/design.md §6.4c): g at each stored model
  # pair is the simulator's true error of that pair, at the state reading, no discriminators; a
  # control no published method has. Not named t2-*: Table 2's globs would take it in.
  oracle-{env}-{level}-s{seed}:
    foreach: {env: [halfcheetah], level: [medium-replay], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain, omega: oracle, omega_at: state}}
  # A deliberately poorer model of the same data (issue 43 item 5, docs/design.md §6.4c): the
  # paper's model lr 1e-4 under the cpu profile's 60-epoch cap (holdout MSE about 1.15 on
  # halfcheetah-medium-replay against 0.53 at the profile's 1e-3, §5.3), and DOMAIN (its default
  # reading) on it, one seed: does ℓ rank the model's error once the error is larger?
  model-lr1e-4-{env}-{level}-s{seed}:
    foreach: {env: [halfcheetah], level: [medium-replay], seed: [0]}
    stage: fit-model
    inputs: {dataset: "{env}-{level}"}
    params: {seed: "{seed}", ensemble: {lr: 0.0001}}
  worse-model-domain-{env}-{level}-s{seed}:
    foreach: {env: [halfcheetah], level: [medium-replay], seed: [0]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-lr1e-4-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain}}

  # Rule 1's next step (issue 43, docs/design.md §6.4c): DOMAIN (its default reading) with the
  # discriminators' input noise off, the setting under which the control grid's discriminators
  # rank an injected error of our model's size on hopper; 3 seeds, measured before any default
  # changes (the paper-literal 0.1 stays the default until then).
  noise0-domain-{env}-{level}-s{seed}:
    foreach: {env: [hopper], level: [medium-replay], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain, disc_noise: 0}}

  # Rule 1's second setting (issue 43, docs/design.md §6.4c): DOMAIN (its default reading) with
  # two hidden layers in each discriminator and standardised inputs (noise 0.1), the other
  # setting under which the control grid's discriminators rank an injected error of our
  # model's size on hopper; 3 seeds, measured by its rule before any default changes (the
  # paper's Table states 1 hidden layer: that stays the default until then).
  layers2-domain-{env}-{level}-s{seed}:
    foreach: {env: [hopper], level: [medium-replay], seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}-s{seed}"}
    params: {seed: "{seed}", method: {algo: domain, disc_layers: 2, disc_normalize: true}}

  # Behaviour cloning on the same data for the same steps, a policy-level reference of Table 2
  # (issue 44 item 2, docs/design.md §5.6): no model. Not named t2-*: Table 2's globs take
  # train-policy nodes; the report reads these through the references target.
  ref-bc-{env}-{level}-s{seed}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert],
              seed: [0, 1, 2, 3, 4]}
    stage: train-bc
    inputs: {dataset: "{env}-{level}"}
    params: {seed: "{seed}"}

  # the named grids of Table 2's hopper rows and of the readings, one per profile (as table5)
  table2-hopper-paper:
    stage: sweep-table
    inputs: {"cell_*": ["t2-domain-hopper-*", "t2-combo-hopper-*", "t2-mopo-hopper-*",
                        "t2-domain-omega-uniform-hopper-*"]}
  table2-hopper-cpu:
    stage: sweep-table
    inputs: {"cell_*": ["t2-domain-hopper-*-s0", "t2-combo-hopper-*-s0", "t2-mopo-hopper-*-s0",
                        "t2-domain-omega-uniform-hopper-*-s0", "t2-domain-hopper-*-s1",
                        "t2-combo-hopper-*-s1", "t2-mopo-hopper-*-s1",
                        "t2-domain-omega-uniform-hopper-*-s1", "t2-domain-hopper-*-s2",
                        "t2-combo-hopper-*-s2", "t2-mopo-hopper-*-s2",
                        "t2-domain-omega-uniform-hopper-*-s2"]}
  table2-hopper-smoke:
    stage: sweep-table
    inputs: {"cell_*": ["t2-domain-hopper-*-s0", "t2-combo-hopper-*-s0", "t2-mopo-hopper-*-s0",
                        "t2-domain-omega-uniform-hopper-*-s0"]}
  readings-table-hopper-paper:
    stage: sweep-table
    inputs: {"cell_*": ["readings-hopper-*", "t2-domain-hopper-medium-replay-*"]}
  readings-table-hopper-cpu:
    stage: sweep-table
    inputs: {"cell_*": ["readings-hopper-*-s0", "readings-hopper-*-s1", "readings-hopper-*-s2",
                        "t2-domain-hopper-medium-replay-s0", "t2-domain-hopper-medium-replay-s1",
                        "t2-domain-hopper-medium-replay-s2"]}
  readings-table-hopper-smoke:
    stage: sweep-table
    inputs: {"cell_*": ["readings-hopper-*-s0", "t2-domain-hopper-medium-replay-s0"]}

  # Fig. 8: Table 2's DOMAIN policy on each env's medium data (seed 0), evaluated under physics
  # changes (halfcheetah and hopper, gravity 0.5-5× × friction 0.5-1.5×) and observation
  # attacks (RA, AD, ε 0-0.2, all three envs). Smoke: hopper, gravity 1-2×, every attack scale.
  rob-physics-{env}-g{g}-f{f}:
    foreach: {env: [halfcheetah, hopper], g: [0.5, 1, 2, 3, 4, 5], f: [0.5, 0.75, 1, 1.25, 1.5]}
    stage: eval-robustness
    inputs: {policy: "t2-domain-{env}-medium-s0", dataset: "{env}-medium"}
    params: {gravity: "{g}", friction: "{f}"}
  rob-{attack}-{env}-e{eps}:
    foreach: {attack: [ra, ad], env: [hopper, halfcheetah, walker2d], eps: [0, 0.05, 0.1, 0.15, 0.2]}
    stage: eval-robustness
    inputs: {policy: "t2-domain-{env}-medium-s0", dataset: "{env}-medium"}
    params: {attack: "{attack}", epsilon: "{eps}"}
  fig8-all:
    stage: robustness
    inputs: {"cell_*": ["rob-physics-*", "rob-ra-*", "rob-ad-*"]}
  fig8-smoke:
    stage: robustness
    inputs: {"cell_*": ["rob-physics-hopper-g1-*", "rob-physics-hopper-g2-*", "rob-ra-hopper-*",
                        "rob-ad-hopper-*"]}

targets:
  toy: [toy-fig6a, toy-fig6b, toy-fig6cd, toy-omega]
  toy-ablation: [toy-ablation]
  fig6: [toy]
  datasets-hopper: [hopper-random, hopper-medium, hopper-medium-replay, hopper-expert, hopper-medium-expert]
  datasets-halfcheetah: [halfcheetah-random, halfcheetah-medium, halfcheetah-medium-replay, halfcheetah-expert, halfcheetah-medium-expert]
  datasets-walker2d: [walker2d-random, walker2d-medium, walker2d-medium-replay, walker2d-expert, walker2d-medium-expert]
  datasets: [datasets-hopper, datasets-halfcheetah, datasets-walker2d]
  fig4-hopper: [model-error-hopper-medium, model-error-hopper-medium-replay, model-error-hopper-medium-expert]
  fig4-halfcheetah: [model-error-halfcheetah-medium, model-error-halfcheetah-medium-replay, model-error-halfcheetah-medium-expert]
  fig4-walker2d: [model-error-walker2d-medium, model-error-walker2d-medium-replay, model-error-walker2d-medium-expert]
  fig4: [fig4-hopper, fig4-halfcheetah, fig4-walker2d]
  # cpu: the medium and medium-replay rows (its SAC runs stop at the medium level: no expert data)
  table2: {paper: ["t2-*"], cpu: ["t2-*-medium-s0", "t2-*-medium-s1", "t2-*-medium-s2",
                                  "t2-*-medium-replay-s0", "t2-*-medium-replay-s1",
                                  "t2-*-medium-replay-s2"], smoke: ["t2-*-s0"]}
  # the hopper rows of Table 2 and the penalty readings on hopper-medium-replay (issue 23), each
  # a named grid: `sweep table2-hopper --workers 2` trains its cells in parallel
  table2-hopper: {paper: [table2-hopper-paper], cpu: [table2-hopper-cpu], smoke: [table2-hopper-smoke]}
  readings-hopper: {paper: [readings-table-hopper-paper], cpu: [readings-table-hopper-cpu],
                    smoke: [readings-table-hopper-smoke]}
  fig7: [table2]
  cost: [table2]
  table5: {paper: [table5-paper], cpu: [table5-cpu], smoke: [table5-smoke]}
  table44: {paper: [table44-paper], cpu: [table44-cpu], smoke: [table44-smoke]}
  fig8: {smoke: [fig8-smoke], default: [fig8-all]}
  # The locomotion evidence (issue 33, docs/design.md §7.2): on halfcheetah- and
  # hopper-medium-replay, DOMAIN (default reading), DOMAIN ω uniform, COMBO and MOPO as
  # published x seeds 0-2, a model per seed; on halfcheetah-medium-replay also the state and
  # factored readings. Built in pieces of at most 2.5 h on 2 cores (`--jobs 2 --threads 1`),
  # each exported as a results bundle under reports/runs/: evidence-data (each env's SAC run and
  # dataset, 0.6 core-h), evidence-halfcheetah and evidence-hopper (models and the four methods,
  # about 4.5 core-h each), evidence-readings (halfcheetah's two other readings, 1.7 core-h).
  evidence-data: [halfcheetah-medium-replay, hopper-medium-replay]
  evidence-halfcheetah: ["t2-*-halfcheetah-medium-replay-s0", "t2-*-halfcheetah-medium-replay-s1",
                         "t2-*-halfcheetah-medium-replay-s2"]
  evidence-readings: ["readings-halfcheetah-medium-replay-state-s0",
                      "readings-halfcheetah-medium-replay-state-s1",
                      "readings-halfcheetah-medium-replay-state-s2",
                      "readings-halfcheetah-medium-replay-factored-s0",
                      "readings-halfcheetah-medium-replay-factored-s1",
                      "readings-halfcheetah-medium-replay-factored-s2"]
  evidence-hopper: ["t2-*-hopper-medium-replay-s0", "t2-*-hopper-medium-replay-s1",
                    "t2-*-hopper-medium-replay-s2"]
  # the readings on hopper-medium-replay at the evidence budget (issue 44 item 5): state and
  # factored × seeds 0-2 as on halfcheetah (evidence-readings), beside evidence-hopper's batch
  # runs (the same seeds' models); `repro readings-hopper` adds action, the batch runs and the
  # readings table
  evidence-readings-hopper: ["readings-hopper-medium-replay-state-s0",
                             "readings-hopper-medium-replay-state-s1",
                             "readings-hopper-medium-replay-state-s2",
                             "readings-hopper-medium-replay-factored-s0",
                             "readings-hopper-medium-replay-factored-s1",
                             "readings-hopper-medium-replay-factored-s2"]
  # the readings table of the evidence: state and factored beside the batch default (Table 2's
  # DOMAIN runs), on halfcheetah-medium-replay; the report reads it (docs/design.md §6.4e)
  readings-halfcheetah: [evidence-readings, "t2-domain-halfcheetah-medium-replay-s0",
                         "t2-domain-halfcheetah-medium-replay-s1",
                         "t2-domain-halfcheetah-medium-replay-s2"]
  # the oracle control beside evidence-halfcheetah's runs (same models): seeds 0-2, about 250 s
  # each at the cpu profile (ω uniform's ~200 s and the simulator's ~3 s per rollout, 16 of them)
  oracle-halfcheetah: ["oracle-halfcheetah-medium-replay-s0", "oracle-halfcheetah-medium-replay-s1",
                       "oracle-halfcheetah-medium-replay-s2"]
  # issue 43's runs (docs/design.md §6.4c), one piece of about 2.3 core-hours at bf16: the oracle
  # beside ω uniform and the state reading (seeds 0-2, the same models), DOMAIN's seed-0 runs on
  # both datasets (the paired test's), and DOMAIN on the poorer model
  mechanism: [oracle-halfcheetah, "t2-domain-omega-uniform-halfcheetah-medium-replay-s0",
              "t2-domain-omega-uniform-halfcheetah-medium-replay-s1",
              "t2-domain-omega-uniform-halfcheetah-medium-replay-s2",
              "readings-halfcheetah-medium-replay-state-s0", "readings-halfcheetah-medium-replay-state-s1",
              "readings-halfcheetah-medium-replay-state-s2", "t2-domain-halfcheetah-medium-replay-s0",
              "t2-domain-hopper-medium-replay-s0", "worse-model-domain-halfcheetah-medium-replay-s0"]
  evidence: [evidence-halfcheetah, evidence-readings, evidence-hopper]
  # rule 1's runs (issue 43): DOMAIN without input noise on hopper-medium-replay, seeds 0-2
  # (two more hopper models; about 1 core-hour at bf16), read beside the default DOMAIN runs
  # of evidence-hopper (the same seeds' models; t2-domain-hopper-medium-replay-s0 is the
  # paired test's). `repro evidence-hopper` rebuilds those too.
  mechanism-noise0: ["noise0-domain-hopper-medium-replay-s0", "noise0-domain-hopper-medium-replay-s1",
                     "noise0-domain-hopper-medium-replay-s2", "t2-domain-hopper-medium-replay-s0"]
  # rule 1's second setting (issue 43): DOMAIN with 2-layer discriminators on standardised
  # inputs, hopper-medium-replay, seeds 0-2 (about 45 core-min at bf16), read beside the
  # default DOMAIN runs of evidence-hopper (the same seeds' models)
  mechanism-2layers: ["layers2-domain-hopper-medium-replay-s0",
                      "layers2-domain-hopper-medium-replay-s1",
                      "layers2-domain-hopper-medium-replay-s2"]
  # Table 2's policy-level references on the evidence's datasets (issue 44 item 2): BC seeds
  # 0-2 on halfcheetah- and hopper-medium-replay (the medium policy's score is in each dataset's
  # manifest, built by evidence-data); smoke: seed 0 on hopper-medium-replay
  references: {smoke: ["ref-bc-hopper-medium-replay-s0"],
               default: ["ref-bc-halfcheetah-medium-replay-s0", "ref-bc-halfcheetah-medium-replay-s1",
                         "ref-bc-halfcheetah-medium-replay-s2", "ref-bc-hopper-medium-replay-s0",
                         "ref-bc-hopper-medium-replay-s1", "ref-bc-hopper-medium-replay-s2"]}
  paper: [toy, toy-ablation, datasets, fig4, table2, readings-hopper, table5, table44, fig8]
