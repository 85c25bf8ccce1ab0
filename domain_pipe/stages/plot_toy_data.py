"""Stage ``plot-toy-data``: paper Fig. 6(a), the toy dataset over the true dynamics."""

from __future__ import annotations

from dataclasses import dataclass

from domain_pipe.data.d4rl import read_d4rl
from domain_pipe.store.stage import RunContext, StageResult, StageSpec


@dataclass(frozen=True)
class PlotToyDataParams:
    bins: int = 40  # histogram bins of the behaviour actions over [-1, 1]
    dpi: int = 120  # resolution of the PNG


def run(ctx: RunContext) -> StageResult:
    from domain_pipe.report.toy_figures import plot_toy_data

    params: PlotToyDataParams = ctx.params
    batch = read_d4rl(ctx.inputs["dataset"].file("dataset"))
    metrics = plot_toy_data(batch, ctx.out_dir / "fig6a.png", params.bins, params.dpi)
    return StageResult(outputs={"figure": "fig6a.png"}, metrics=metrics)


STAGE = StageSpec(
    name="plot-toy-data",
    params_type=PlotToyDataParams,
    inputs=("dataset",),
    run=run,
    module=__name__,
)
