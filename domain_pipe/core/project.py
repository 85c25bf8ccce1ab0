"""This project as the store sees it: ``PROJECT`` decides what enters every key and manifest.

The store (``domain_pipe.store``) knows nothing of this project; every caller hands it this
``Project``.
"""

from __future__ import annotations

from domain_pipe.core.graph_file import source_root
from domain_pipe.core.host import Host
from domain_pipe.core.runtime import runtime_info
from domain_pipe.store.project import Project

PROJECT = Project(
    package="domain_pipe",
    # plumbing above and below the stages: never part of a stage's key
    exclude=("domain_pipe.store", "domain_pipe.cli", "domain_pipe.orchestration"),
    keyed_packages=("torch", "mujoco", "gymnasium"),  # major versions enter every key
    recorded_packages=(
        "torch",
        "numpy",
        "mujoco",
        "gymnasium",
        "h5py",
        "minari",
        "pandas",
        "pyarrow",
        "matplotlib",
        "typer",
        "rich",
        "pyyaml",
        "domain-pipe",
    ),
    repo_root=source_root(),  # None in site-packages: no git state to record
    command="domain-pipe",
    verify_hint="run `domain-pipe verify --repair` to rebuild it",
    hang_env="DOMAIN_PIPE_TEST_HANG_AT",  # test hook: block at a named point so a test can kill -9
    runtime=runtime_info,  # torch's thread count in every manifest
    host=Host,  # precision: auto -> bf16 where the device multiplies it natively, else fp32
)
"""What enters keys and manifests, and the store's messages, for domain-pipe."""
