"""The paper's published numbers, transcribed once, exactly as printed.

Source: Liu et al., "DOMAIN: milDly cOnservative Model-bAsed offlINe reinforcement learning"
(IEEE TSMC; arXiv:2309.08925), Tables 2, 5, 44 and the cost table (labels ``tab_2``,
``tab_5``, ``tab_44``, ``tab_cost``; printed III, IV, VII, VI). Nothing here is computed: the
report recomputes every derived number (the averages) from these cells and says where it
differs from the printed one.
"""

from __future__ import annotations

ENVS = ("halfcheetah", "hopper", "walker2d")  # the paper's row order within a data type
LEVELS = ("medium", "medium-replay", "medium-expert")
DATASETS = tuple(f"{env}-{level}" for level in LEVELS for env in ENVS)  # Table 2's row order

# Table 2: normalised D4RL scores, last 5 evaluations averaged over 5 seeds; DOMAIN ± std.
TABLE2_METHODS = ("DOMAIN", "ARMOR", "RAMBO", "COMBO", "MOReL", "MAPLE", "MOAC", "IQL", "GORL")
TABLE2_MODEL_BASED = ("ARMOR", "RAMBO", "COMBO", "MOReL", "MAPLE")
TABLE2_MODEL_FREE = ("MOAC", "IQL", "GORL")
# dataset: (DOMAIN mean, DOMAIN std, ARMOR, RAMBO, COMBO, MOReL, MAPLE, MOAC, IQL, GORL)
_T2_ROWS = {
    "halfcheetah-medium": (72.7, 4.7, 54.2, 77.6, 54.2, 42.1, 63.5, 54.3, 47.4, 51.7),
    "hopper-medium": (70.3, 8.9, 101.4, 92.8, 97.2, 95.4, 21.1, 83.4, 66.3, 64.2),
    "walker2d-medium": (81.5, 1.0, 90.7, 86.9, 81.9, 77.8, 56.3, 86.7, 78.3, 83.5),
    "halfcheetah-medium-replay": (67.8, 3.9, 50.5, 68.9, 55.1, 40.2, 50.3, 46.5, 45.4, 59.0),
    "hopper-medium-replay": (102.7, 2.3, 97.1, 96.6, 89.5, 93.6, 87.5, 98.0, 94.7, 74.7),
    "walker2d-medium-replay": (90.4, 3.6, 85.6, 85.0, 56.0, 49.8, 76.7, 90.1, 73.9, 79.3),
    "halfcheetah-medium-expert": (97.7, 0.7, 93.5, 93.7, 90.0, 53.3, 63.5, 87.2, 86.7, 88.2),
    "hopper-medium-expert": (109.7, 2.2, 103.4, 83.3, 111.1, 108.7, 42.5, 111.4, 91.5, 88.8),
    "walker2d-medium-expert": (110.1, 0.1, 112.2, 68.3, 103.3, 95.6, 73.8, 102.1, 109.6, 109.6),
}
TABLE2 = {  # dataset -> method -> score (DOMAIN's mean)
    dataset: dict(zip(TABLE2_METHODS, (row[0], *row[2:]))) for dataset, row in _T2_ROWS.items()
}
TABLE2_DOMAIN_STD = {dataset: row[1] for dataset, row in _T2_ROWS.items()}
# The "Average Score" row as printed (DOMAIN 89.2 ± 3.0).
TABLE2_PRINTED_AVERAGE = dict(
    zip(TABLE2_METHODS, (89.2, 87.6, 83.7, 82.0, 72.9, 60.4, 84.8, 77.0, 76.3))
)
TABLE2_PRINTED_DOMAIN_AVERAGE_STD = 3.0

# Table 5: DOMAIN's score for λ ∈ {0.5, 5} × H ∈ {1, 5}.
TABLE5_CELLS = ((0.5, 1), (0.5, 5), (5.0, 1), (5.0, 5))  # (λ, H), the printed column order
_T5_ROWS = {
    "halfcheetah-medium": (68.49, 72.69, 51.12, 49.08),
    "hopper-medium": (0.85, 69.94, 64.62, 70.29),
    "walker2d-medium": (37.44, 78.57, 81.46, -0.10),
    "halfcheetah-medium-replay": (54.40, 67.75, 50.00, 46.18),
    "hopper-medium-replay": (84.35, 102.68, 90.53, 100.6),
    "walker2d-medium-replay": (90.36, 85.08, 87.35, 52.69),
    "halfcheetah-medium-expert": (33.24, 50.31, 87.82, 97.74),
    "hopper-medium-expert": (1.84, 55.50, 101.1, 109.67),
    "walker2d-medium-expert": (10.72, 105.78, 110.12, 109.02),
}
TABLE5 = {dataset: dict(zip(TABLE5_CELLS, row)) for dataset, row in _T5_ROWS.items()}

# Table 44: λ ∈ {0.1, 0.5, 1, 5} at the dataset's H, and H ∈ {1, 3, 5, 7} at the dataset's λ.
TABLE44_LAMBDAS = (0.1, 0.5, 1.0, 5.0)
TABLE44_HORIZONS = (1, 3, 5, 7)
_T44_ROWS = {  # dataset: (H, 4 scores over λ, λ, 4 scores over H)
    "halfcheetah-medium": (5, (70.1, 72.7, 65.1, 49.1), 0.5, (68.5, 72.5, 72.7, 74.5)),
    "hopper-medium": (5, (13.6, 69.9, 24.3, 70.3), 5.0, (64.6, 81.6, 70.3, 68.1)),
    "walker2d-medium": (1, (16.3, 37.4, 64.3, 81.5), 5.0, (81.5, 11.3, 46.2, 22.2)),
    "halfcheetah-medium-replay": (5, (68.3, 67.8, 64.4, 46.2), 0.5, (54.4, 65.9, 67.8, 65.0)),
    "hopper-medium-replay": (5, (13.8, 102.7, 77.2, 100.6), 0.5, (84.4, 103.8, 102.7, 103.7)),
    "walker2d-medium-replay": (1, (44.4, 90.4, 86.0, 87.4), 0.5, (90.4, 83.5, 85.1, 81.0)),
    "halfcheetah-medium-expert": (5, (56.7, 50.3, 100.9, 97.7), 5.0, (87.8, 98.0, 97.7, 97.6)),
    "hopper-medium-expert": (5, (10.2, 55.5, 104.2, 109.7), 5.0, (101.1, 109.3, 109.7, 111.2)),
    "walker2d-medium-expert": (1, (8.6, 10.7, 0.9, 110.1), 5.0, (110.1, 103.5, 109.0, 83.0)),
}
TABLE44_LAMBDA = {  # dataset -> (the fixed H, {λ: score})
    dataset: (row[0], dict(zip(TABLE44_LAMBDAS, row[1]))) for dataset, row in _T44_ROWS.items()
}
TABLE44_HORIZON = {  # dataset -> (the fixed λ, {H: score})
    dataset: (row[2], dict(zip(TABLE44_HORIZONS, row[3]))) for dataset, row in _T44_ROWS.items()
}

# The cost table: computation time in seconds (model training + policy learning).
COST_ENVS = ("walker2d", "hopper", "halfcheetah")  # the printed column order
COST = {
    "COMBO": dict(zip(COST_ENVS, (44422.1, 41477.9, 49271.5))),
    "RAMBO": dict(zip(COST_ENVS, (91853.9, 86531.3, 96766.3))),
    "DOMAIN": dict(zip(COST_ENVS, (46957.7, 46930.9, 48244.5))),
}
COST_PRINTED_AVERAGE = {"COMBO": 43908.6, "RAMBO": 91717.2, "DOMAIN": 47377.7}
