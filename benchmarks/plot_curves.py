"""Learning curves of named train-policy runs in one figure, each under a label of your own
(``compare --plot`` names variants by their params; runs that differ only in an input, such as
their dynamics model, need a label). Reads a store or a results bundle alike: both keep
``train-policy/KEY/eval.jsonl``.

    python benchmarks/plot_curves.py reports/runs/evidence-checks \\
        1ee316aa="model lr 1e-4" f512a8df="model lr 1e-3" \\
        --title "MOPO on halfcheetah-medium-replay" --out docs/mopo-model-lr.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def run_dir(root: Path, prefix: str) -> Path:
    """The train-policy record or artifact whose key starts with ``prefix`` (unique)."""
    found = [p for p in (root / "train-policy").glob(f"{prefix}*") if (p / "eval.jsonl").is_file()]
    if len(found) != 1:
        raise SystemExit(f"error: {prefix!r} names {len(found)} train-policy runs in {root}")
    return found[0]


def main(argv: list[str] | None = None) -> int:
    from domain_pipe.report.runs import Curve, overlay_figure

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=Path, help="a store or a results bundle")
    p.add_argument("runs", nargs="+", metavar="KEY=LABEL")
    p.add_argument("--metric", default="normalized_score")
    p.add_argument("--title", required=True)
    p.add_argument("--out", type=Path, required=True, help=".png or .svg")
    args = p.parse_args(argv)
    curves = []
    for item in args.runs:
        key, sep, label = item.partition("=")
        if not sep or not label:
            raise SystemExit(f"error: {item!r}: give KEY=LABEL")
        lines = (run_dir(args.root, key) / "eval.jsonl").read_text().splitlines()
        curves.append(Curve(label, [json.loads(line) for line in lines if line]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    overlay_figure(curves, args.metric, args.title, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
