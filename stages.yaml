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
  cpu: a reduced but meaningful budget that a 2-core machine finishes in hours
  smoke: minutes; what CI runs end to end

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
      cpu: {online: {total_steps: 120000, start_steps: 5000, eval_every: 5000, eval_episodes: 5}}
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
      cpu: {ensemble: {max_epochs: 60}}
      smoke: {ensemble: {max_epochs: 3, hidden: [64, 64, 64, 64]}}
  train-policy:
    module: domain_pipe.stages.train_policy
    params:
      cpu: {method: {total_steps: 20000, rollout_batch: 5000, eval_every: 2000, eval_episodes: 5,
                     checkpoint_every: 2000}}
      smoke: {method: {total_steps: 300, rollout_every: 100, rollout_batch: 500, eval_every: 100,
                       eval_episodes: 1, checkpoint_every: 100, disc_hidden: 64,
                       sac: {actor_hidden: [64, 64], critic_hidden: [64, 64]}}}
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
    params: {ensemble: {lr: 0.001, batch_size: 32, max_epochs: null}}
  toy-fig6b:
    stage: plot-toy-model
    inputs: {model: toy-model}
  # DOMAIN vs COMBO on the toy MDP, 3 seeds each: 3000 iterations as in the paper's Fig. 6;
  # 64-unit networks (a 1-D problem; the whole toy target stays within minutes on 2 cores)
  toy-{algo}-s{seed}:
    foreach: {algo: [domain, combo], seed: [0, 1, 2]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}",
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
  # the state reading, because a state run takes ~1 min on 2 cores and a batch run ~3.5; combo
  # (combo-det for the deterministic backup) is the baseline and domain-lambda0 the control
  # without any penalty.
  toy-abl-domain-batch-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain}}
  toy-abl-domain-action-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: action}}
  toy-abl-domain-state-kl-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state}}
  toy-abl-domain-state-kl3-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state, omega: kl3}}
  toy-abl-domain-state-ratio-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state, omega: ratio}}
  toy-abl-domain-state-kl-norm-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state,
                                      disc_normalize: true}}
  toy-abl-domain-state-kl-det-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state,
                                      sac: {actor_hidden: [64, 64], critic_hidden: [64, 64],
                                            backup_entropy: false}}}
  toy-abl-domain-lambda0-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: domain, omega_at: state,
                                      cql_lambda: 0.0}}
  toy-abl-combo-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: combo}}
  toy-abl-combo-det-s{seed}:
    foreach: {seed: [0, 1, 2, 3, 4]}
    stage: train-policy
    inputs: {dataset: toy-dataset, model: toy-model}
    params: {seed: "{seed}", method: {<<: *toy_method, algo: combo,
                                      sac: {actor_hidden: [64, 64], critic_hidden: [64, 64],
                                            backup_entropy: false}}}
  toy-ablation:
    stage: toy-ablation
    inputs: {dataset: toy-dataset, model: toy-model, "run_*": "toy-abl-*"}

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

  # Fig. 4: the dynamics model of each of the paper's nine datasets and its cumulative error
  model-{env}-{level}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert]}
    stage: fit-model
    inputs: {dataset: "{env}-{level}"}
  model-error-{env}-{level}:
    foreach: {env: [hopper, halfcheetah, walker2d], level: [medium, medium-replay, medium-expert]}
    stage: eval-model-error
    inputs: {dataset: "{env}-{level}", model: "model-{env}-{level}"}

targets:
  toy: [toy-fig6a, toy-fig6b, toy-fig6cd]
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
  paper: [toy, datasets, fig4]
