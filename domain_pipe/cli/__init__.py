"""The ``domain-pipe`` command line: parse options, call the pipeline, print the result.

Results go to stdout (one JSON object with --json, also on failure); logs and progress go to
stderr. Exit codes: 0 success or up to date, 1 a stage failed, 2 a usage or input error (found
before anything runs). The commands live in one module per group; this module names them.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from domain_pipe.cli import (
    dataset_commands,
    graph_commands,
    stage_commands,
    store_commands,
    sweep_commands,
    ui,
)
from domain_pipe.cli.options import fill_profile_defaults
from domain_pipe.store.provenance import package_version

__all__ = ["app", "main"]

app = typer.Typer(
    name="domain-pipe",
    help="DOMAIN (mildly conservative model-based offline RL) as a content-hashed pipeline. "
    "Every table and figure of the paper is a target of stages.yaml; `repro TARGET` "
    "rebuilds only what changed. Start with: domain-pipe repro toy",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        print(f"domain-pipe {package_version('domain-pipe') or 'unknown (not installed)'}")
        raise typer.Exit()


@app.callback()
def global_options(
    graph: Annotated[
        Optional[Path],
        typer.Option(
            "--graph",
            help="The pipeline graph [default: $DOMAIN_PIPE_GRAPH, else ./stages.yaml, else "
            "the copy shipped in the package].",
        ),
    ] = None,
    show_version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Options that go before the command: domain-pipe --graph my.yaml repro toy."""
    ui.GlobalOptions.graph = graph


for _name, _command in {
    "make-dataset": stage_commands.make_dataset,
    "fit-model": stage_commands.fit_model,
    "eval-model-error": stage_commands.eval_model_error,
    "train-policy": stage_commands.train_policy,
    "sweep": sweep_commands.sweep_command,
    "robustness": sweep_commands.robustness_command,
    "repro": graph_commands.repro,
    "status": graph_commands.status,
    "dag": graph_commands.dag,
    "report": graph_commands.report,
    "list": store_commands.list_artifacts,
    "show": store_commands.show,
    "compare": store_commands.compare,
    "verify": store_commands.verify,
    "gc": store_commands.gc,
    "export-results": store_commands.export_results,
}.items():
    app.command(_name)(_command)
app.add_typer(dataset_commands.dataset_app, name="dataset")


def main(argv: list[str] | None = None) -> int:
    """Run one command line, in this process: the console script and in-process tests.

    Usage errors become one line and exit code 2 (with --json, also a JSON object on stdout); a
    closed stdout pipe exits quietly.

    Args:
        argv: the arguments after ``domain-pipe`` [default: ``sys.argv[1:]``].
    Raises:
        SystemExit: always, with the exit code (0, 1 a stage failed, 2 usage, 130 interrupted).
    """
    args = sys.argv[1:] if argv is None else list(argv)
    usage_error = typer.BadParameter.__mro__[1]  # click's UsageError (vendored by new typers)
    ui.GlobalOptions.graph = None  # a second in-process call starts from the defaults
    try:
        command = typer.main.get_command(app)
        if "-h" in args or "--help" in args:
            fill_profile_defaults(command, args)
        code = command.main(args=args, prog_name="domain-pipe", standalone_mode=False)
        sys.stdout.flush()  # a closed pipe shows here, inside the try, not at exit
    except usage_error as e:
        cmd = e.ctx.command_path if e.ctx else "domain-pipe"
        ui.fail(f"{e.format_message()} (see '{cmd} --help')", 2, "--json" in args)
    except typer.Abort:
        raise SystemExit(130) from None
    except BrokenPipeError:
        ui.quiet_broken_pipe()
    raise SystemExit(code if isinstance(code, int) else 0)
