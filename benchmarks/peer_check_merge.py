"""Peer check (``peer_check.py --merge``): one check from the JSONs of several runs of it (other
seeds, same settings), refused with one line where they ran other settings or data."""

from __future__ import annotations

import json
from pathlib import Path

from peer_check_report import by_step, print_final, print_table, to_bundle, write_outputs
from peer_check_settings import CheckError, KitSettings, check_name

MERGED_SAME = (
    "algo",
    "settings",
    "profile",
    "steps",
    "eval_every",
    "eval_episodes",
)  # must agree to merge


def _data_of(part: dict) -> dict:
    """What a part's dataset was, but where its file lay: its key names the code and inputs,
    not the bytes (a rebuild on another CPU keeps the key; its behaviour and rows differ)."""
    return {k: v for k, v in part["dataset"].items() if k != "path"}


def merge(paths: list[Path], out: Path, json_out: Path | None, bundle: Path | None) -> None:
    """One check from several runs of it (e.g. one seed per process, or per session): the
    table, the scores with their interval and the plot over all their seeds. The parts must
    have run the same algorithm, dataset file, schedule and settings on both sides, and no seed
    twice."""
    parts = []
    for path in paths:
        try:
            parts.append(json.loads(path.read_text()))
        except (OSError, ValueError) as e:
            raise CheckError(f"--merge {path}: not a peer-check JSON ({e})") from None
    first = parts[0]
    for path, part in zip(paths, parts, strict=True):
        try:
            same = [k for k in MERGED_SAME if part.get(k) != first.get(k)]
            same += ["dataset"] * (_data_of(part) != _data_of(first))
            same += ["our settings"] * (part["ours"]["settings"] != first["ours"]["settings"])
            same += ["Kit's settings"] * (part["kit"]["settings"] != first["kit"]["settings"])
        except (AttributeError, KeyError, TypeError) as e:
            raise CheckError(f"--merge {path}: not a peer-check JSON (no {e})") from None
        if same:
            raise CheckError(f"--merge {path} ran another {', '.join(same)} than {paths[0]}")
    seeds = [seed for part in parts for seed in part["seeds"]]
    if len(set(seeds)) < len(seeds):
        raise CheckError(f"--merge: a seed appears twice in {sorted(seeds)}")
    merged = {**first, "seeds": seeds, "merged_from": [str(p) for p in paths]}
    merged["ours"] = {**first["ours"], "runs": [r for p in parts for r in p["ours"]["runs"]]}
    merged["kit"] = {**first["kit"], "runs": [k for p in parts for k in p["kit"]["runs"]]}
    merged["wall_s"] = {"total": sum(p["wall_s"]["total"] for p in parts)}
    ours = [r["curve"] for r in merged["ours"]["runs"]]
    kit = [k["curve"] for k in merged["kit"]["runs"]]
    print(f"{first['algo'].upper()} on {first['dataset']['name']}, seeds {seeds}, merged")
    difference = print_table(by_step(ours), by_step(kit))
    difference["final"] = print_final(ours, kit)
    merged["difference_ours_minus_kit"] = difference
    settings = KitSettings(**first["kit"]["settings"])
    json_path = write_outputs(merged, out, json_out, seeds, settings)
    if bundle:
        name = check_name(first["algo"], first["dataset"]["name"], first.get("settings", "kit"))
        to_bundle(bundle, json_path, out, name)
