"""Have the learning curves flattened where they are scored? (issue 44 item 1, docs/design.md
§7.2's flattening rule.)

Reads the train-policy records of results bundles (or a store's artifacts through a bundle
exported from it), groups the runs by dataset and method (the graph node's name without its
seed: ``t2-mopo-halfcheetah-medium-replay-s1`` → ``t2-mopo-halfcheetah-medium-replay``; a node
named after its stage, as the sizing check's, groups by its params instead), averages each
group's curves over seeds at each evaluation step, and fits a least-squares line through the
mean curve's last ``--window`` evaluations up to each step: its slope in normalised points per
1000 gradient steps. The rule (declared in §7.2 before the runs it judges; applied by
``domain_pipe/report/flattening.py``, which the report's Table 2 reads too): a dataset's scores
are taken where the curves have flattened at step N when, for every method of the dataset,
that slope at N is below ``--threshold``.

Prints, per dataset and method: seeds, the last step, the score there (the mean of the last 5
evaluations, as every score of the report), the slope at the last step, and the slope's
standard error from the line's residuals; then per dataset whether the rule holds at its last
common step. ``--json`` prints the same as one object.

Usage: python benchmarks/flattening.py BUNDLE [BUNDLE ...] [--window 8] [--threshold 0.5]
       [--json]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from domain_pipe.report.flattening import THRESHOLD, WINDOW, measure


def read_runs(bundles: list[Path]) -> list[dict]:
    """Every train-policy record of the bundles: node, dataset, method label, seed, curve
    [(step, normalised score)]; a key in two bundles counts once (the first)."""
    runs, seen = [], set()
    for bundle in bundles:
        for manifest_path in sorted((bundle / "train-policy").glob("*/manifest.json")):
            manifest = json.loads(manifest_path.read_text())
            if manifest["key"] in seen:
                continue
            seen.add(manifest["key"])
            log = manifest_path.parent / "eval.jsonl"
            records = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
            data = manifest.get("dataset") or {}
            runs.append(
                {
                    "node": manifest.get("node", ""),
                    "dataset": f"{data.get('env')}-{data.get('level')}",
                    "group": group_of(manifest),
                    "seed": manifest["params"]["seed"],
                    "curve": [(r["step"], r["normalized_score"]) for r in records],
                }
            )
    return runs


def group_of(manifest: dict) -> str:
    """The node without its seed suffix; a stage command's run (node = stage name) by its
    method's params that are not the seed's."""
    node = manifest.get("node", "")
    if node and node != manifest.get("stage"):
        return re.sub(r"-s\d+$", "", node)
    method = manifest["params"].get("method", {})
    sac = method.get("sac", {})
    return (
        f"{method.get('algo')}{'-omega-' + method['omega'] if method.get('omega') else ''}"
        f" {method.get('total_steps')} steps, actor {sac.get('actor_hidden')}, "
        f"{manifest['params'].get('precision', 'fp32')}"
    )


def table(result: dict) -> str:
    lines = [
        f"slope: least-squares line through the mean curve's last {result['window']} "
        f"evaluations, points per 1000 steps; flat: slope < {result['threshold']:g}"
    ]
    for dataset, entry in result["datasets"].items():
        lines.append(
            f"\n{dataset}: {'flattened' if entry['flat'] else 'NOT flattened'} (every method)"
        )
        lines.append(
            f"  {'method':<58} {'seeds':>7} {'step':>6} {'score':>6} {'slope':>6} {'± se':>5}"
        )
        for group, g in entry["groups"].items():
            lines.append(
                f"  {group[:58]:<58} {','.join(map(str, g['seeds'])):>7} {g['last_step']:>6} "
                f"{g['score']:>6.1f} {g['slope']:>+6.2f} {g['slope_se']:>5.2f}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundles", nargs="+", type=Path)
    parser.add_argument("--window", type=int, default=WINDOW)
    parser.add_argument("--threshold", type=float, default=THRESHOLD)
    parser.add_argument("--json", action="store_true")
    options = parser.parse_args(argv)
    if options.window < 3:
        parser.error("--window must be >= 3 (a line through fewer points has no residual)")
    missing = [str(b) for b in options.bundles if not (b / "bundle.json").is_file()]
    if missing:
        raise SystemExit(f"error: not a results bundle: {', '.join(missing)}")
    result = measure(read_runs(options.bundles), options.window, options.threshold)
    print(json.dumps(result, indent=2) if options.json else table(result), file=sys.stdout)
    return result


if __name__ == "__main__":
    main()
