# The pipeline's dependency graph. `domain-pipe repro TARGET` builds a target's nodes,
# upstream first, reusing every artifact whose key (params, inputs, code, versions) exists.
#
#   stages:  implementations (a module exposing STAGE) and their parameters per profile,
#            applied over the defaults of the stage's params dataclass
#   nodes:   uses of a stage in the graph, with node-level params and inputs from other nodes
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

nodes:
  toy-dataset:
    stage: make-dataset-toy
  toy-fig6a:
    stage: plot-toy-data
    inputs: {dataset: toy-dataset}

targets:
  toy: [toy-fig6a]
  fig6: [toy-fig6a]
  paper: [toy]
