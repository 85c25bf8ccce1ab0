"""``python -m domain_pipe.cli``: the same as the ``domain-pipe`` console script."""

from domain_pipe.cli import main

main()
