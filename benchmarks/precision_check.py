"""bf16 against fp32 on the same runs: for every train-policy node built at both precisions
(the same node, so the same dataset, model, method, seed and steps), the difference of the
final scores bf16 − fp32 over its seeds with Welch's 95 % interval and its verdict, and the
ratio of the mean walls, from results bundles (``export-results``). This is how the ``cpu``
profile's move to bf16 (docs/design.md §7.2) is checked: the evidence built both ways.

Usage: python benchmarks/precision_check.py BUNDLE_DIR... [--json OUT]
A node family is the node name without its ``-s{seed}``; families with fewer than 2 seeds at
either precision are listed, not judged.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
from pathlib import Path

from domain_pipe.report.stats import difference_interval, verdict


def records(bundles: list[Path]) -> dict[str, dict]:
    """key -> record.json of every train-policy run in ``bundles`` (a key once)."""
    out = {}
    for bundle in bundles:
        for path in sorted(bundle.glob("train-policy/*/record.json")):
            record = json.loads(path.read_text())
            out.setdefault(record["key"], record)
    return out


def families(runs: dict[str, dict]) -> dict[str, dict[str, list[dict]]]:
    """node family -> precision -> its runs (sorted by seed)."""
    out: dict[str, dict[str, list[dict]]] = {}
    for record in runs.values():
        family = re.sub(r"-s\d+$", "", record["node"])
        precision = record["params"].get("precision", "fp32")
        out.setdefault(family, {}).setdefault(precision, []).append(record)
    for by_precision in out.values():
        for group in by_precision.values():
            group.sort(key=lambda r: r["params"]["seed"])
    return out


def compare(runs: dict[str, dict]) -> list[dict]:
    """One row per family with runs at both precisions."""
    rows = []
    for family, by_precision in sorted(families(runs).items()):
        fp32, bf16 = by_precision.get("fp32", []), by_precision.get("bf16", [])
        if not (fp32 and bf16):
            continue
        a = [r["metrics"]["final_score"] for r in bf16]
        b = [r["metrics"]["final_score"] for r in fp32]
        row = {
            "family": family,
            "seeds_bf16": [r["params"]["seed"] for r in bf16],
            "seeds_fp32": [r["params"]["seed"] for r in fp32],
            "score_bf16": a,
            "score_fp32": b,
            "difference": statistics.fmean(a) - statistics.fmean(b),
            "wall_ratio": statistics.fmean(r["wall_s"] for r in bf16)
            / statistics.fmean(r["wall_s"] for r in fp32),
            "cpus": sorted({r["machine"]["cpu"] for r in bf16 + fp32}),
        }
        if min(len(a), len(b)) >= 2:
            low, high = difference_interval(a, b)
            row.update(interval=[low, high], verdict=verdict(low, high))
        rows.append(row)
    return rows


def print_table(rows: list[dict]) -> None:
    judged = sum("verdict" in r for r in rows)
    print(f"bf16 − fp32, final score (Welch 95 %), {judged} comparisons:")
    print("| node family | bf16 | fp32 | bf16 − fp32 | interval | verdict | wall bf16 / fp32 |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        both = (
            " / ".join(f"{s:.2f}" for s in r["score_bf16"]),
            " / ".join(f"{s:.2f}" for s in r["score_fp32"]),
        )
        interval = "[{:+.1f}, {:+.1f}]".format(*r["interval"]) if "interval" in r else "—"
        print(
            f"| {r['family']} | {both[0]} | {both[1]} | {r['difference']:+.2f} | {interval} | "
            f"{r.get('verdict', 'too few seeds')} | {r['wall_ratio']:.2f} |"
        )


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundles", nargs="+", type=Path, help="results bundle directories")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    options = parser.parse_args(argv)
    missing = [str(b) for b in options.bundles if not b.is_dir()]
    if missing:
        parser.exit(2, f"precision_check: not a bundle directory: {', '.join(missing)}\n")
    rows = compare(records(options.bundles))
    print_table(rows)
    if options.json:
        options.json.write_text(json.dumps(rows, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
