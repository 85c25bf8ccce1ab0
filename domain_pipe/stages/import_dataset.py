"""Stage ``import-dataset``: a user's D4RL file or Minari dataset, checked and stored in the
project's layout, so every downstream stage reads one kind of dataset artifact.

The file's sha256 is a parameter: a changed file is a new key, and the manifest records which
file (and which bytes) every downstream result came from.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from domain_pipe.core.errors import UserError
from domain_pipe.data.checks import require_choice
from domain_pipe.data.minari_paths import MAIN_DATA
from domain_pipe.data.validate import check_dims
from domain_pipe.stages.summaries import dataset_summary
from domain_pipe.store.hashing import file_sha256
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class ImportDatasetParams:
    path: str = ""  # the D4RL .hdf5 file or the Minari dataset directory (absolute)
    format: str = "d4rl"  # d4rl | minari
    sha256: str = ""  # digest of the data file's bytes (Minari: data/main_data.hdf5)
    env: str = ""  # the env the data is for (dims are checked); "" when unknown
    level: str = ""  # dataset level when known (e.g. medium), for reports

    def __post_init__(self) -> None:
        require_choice(self, "format", ("d4rl", "minari"))


def data_file(path: Path, fmt: str) -> Path:
    """The file whose bytes identify the dataset."""
    return path / MAIN_DATA if fmt == "minari" else path


def run(ctx: RunContext) -> StageResult:
    from domain_pipe.data.d4rl import read_d4rl
    from domain_pipe.data.minari_io import read_minari
    from domain_pipe.stages.dataset_output import publish_dataset

    params: ImportDatasetParams = ctx.params
    path = Path(params.path)
    if file_sha256(data_file(path, params.format)) != params.sha256:
        raise UserError(f"{path} changed since it was resolved; rerun the command")
    batch = read_minari(path) if params.format == "minari" else read_d4rl(path)
    if params.env:
        check_dims(batch, params.env)
    return publish_dataset(
        ctx,
        batch,
        params.env or None,
        params.level or None,
        metadata={"imported_from": str(path), "sha256": params.sha256},
    )


STAGE = StageSpec(
    name="import-dataset",
    params_type=ImportDatasetParams,
    inputs=(),
    run=run,
    module=__name__,
    main_params=("format", "env", "level"),
    summarise=dataset_summary,
)
