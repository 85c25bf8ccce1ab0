"""The mechanism section (issue 43, docs/design.md §6.4c): does ℓ see the model's error?

DOMAIN's ω is meant to put the penalty where the model is wrong, through ℓ = log T̂/T from two
discriminators. Four measurements answer whether it can, each read here:

- the **oracle** (``--omega oracle``: g is the simulator's true error of each stored model pair)
  beside ω uniform and DOMAIN at the same (state) reading, same engine and models, per seed;
  the three differences are one family (Holm, ``report/stats.py: family_verdicts``), each with
  its own Welch 95 % interval, and "equal" only by TOST at the margin declared in §6.4c;
- the **probe** in the DOMAIN runs (``agents/true_error_probe.py``): Spearman(ℓ, true error)
  and the true error's size, over each run's records whose discriminators had trained;
- the **paired test** (``benchmarks/paired_ell.py``): the AUC of ℓ(s, a, ŝ′) against
  ℓ(s, a, s′_true) on one run's fresh model pairs;
- the **control grid** (``benchmarks/disc_control.py``): the same discriminators on the
  dataset's own pairs with an injected error of known size σ per dimension.

The two benchmarks are not artifacts: their JSON files travel in a results bundle's
``mechanism-checks/`` folder (``ReportContext.checks``). The conclusion is the rule of §6.4c,
declared before the runs, applied by ``decide``. The settings rule 1 named (``VARIANTS``:
targets ``mechanism-noise0``, DOMAIN with ``disc_noise: 0``, and ``mechanism-2layers``, with
2-layer discriminators on standardised inputs, each beside the default DOMAIN runs of the same
dataset and seeds) are read by ``variant_decision``, by the rule declared before their runs.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from domain_pipe.core.errors import UserError
from domain_pipe.envs.registry import get_env_spec
from domain_pipe.report.section import ReportContext, Section, artifact_list
from domain_pipe.report.stats import difference_interval, equivalent, family_verdicts
from domain_pipe.report.tables import Table, rounded, to_markdown
from domain_pipe.store.store import ArtifactRef

TARGET = "mechanism"
CHECKS_DIR = "mechanism-checks"  # in a results bundle: paired-*.json, control-*.json
EQUIVALENCE_MARGIN = 3.0  # normalised points (TOST), declared in §6.4c before the runs
RANKS_AT = 0.3  # a control cell ranks: Spearman(ℓ, u) mean over seeds at least this…
NULL_BELOW = 0.15  # …and its σ = 0 twin's |mean| under this (§6.4c's rule)
OURS = (1, "raw", 0.1)  # (layers, inputs, noise) of the engine's discriminators (cpu profile)
DEFAULT_PREFIX = "t2-domain-"  # the default DOMAIN run of a variant's dataset and seed
SEES_AT = 0.10  # a variant: "ℓ sees the error in the runs": mean probe Spearman at least this…
NOT_WORSE_LEVEL = 0.90  # …and "not worse": Welch's 90 % interval of it − default above −margin

# graph node prefixes of the target's runs -> what they are (stages.yaml: mechanism)
ROLES = (
    ("oracle-", "oracle"),
    ("t2-domain-omega-uniform-", "ω uniform"),
    ("readings-", "DOMAIN (state)"),
    ("worse-model-domain-", "DOMAIN, poorer model"),
    ("t2-domain-", "DOMAIN (batch)"),
)
COMPARED = (("oracle", "ω uniform"), ("oracle", "DOMAIN (state)"), ("DOMAIN (state)", "ω uniform"))


def role_of(node: str) -> str | None:
    """What a ``mechanism`` node's run is, from its graph name (None: not a run of the section)."""
    return next((role for prefix, role in ROLES if node.startswith(prefix)), None)


def _runs(found: Mapping[str, ArtifactRef]) -> list[tuple[str, ArtifactRef]]:
    return sorted(
        ((role_of(node), ref) for node, ref in found.items() if ref.stage == "train-policy"),
        key=lambda pair: (pair[1].manifest["params"]["seed"], pair[0] or ""),
    )


def _dataset(ref: ArtifactRef) -> str:
    data = ref.manifest.get("dataset") or {}
    return f"{data.get('env')}-{data.get('level')}"


def _score(ref: ArtifactRef) -> float:
    return float(ref.manifest["metrics"]["final_score"])


# -- the oracle comparison -----------------------------------------------------------------
def oracle_comparison(runs: list[tuple[str, ArtifactRef]]) -> dict:
    """Per role its seeds' scores on halfcheetah-medium-replay, and the three differences as one
    Holm family: {scores: {role: {seed: score}}, comparisons: [{a, b, difference, low, high,
    verdict, equal}] } (comparisons only where both sides have at least 2 seeds)."""
    scores: dict[str, dict[int, float]] = {}
    for role, ref in runs:
        if role in {"oracle", "ω uniform", "DOMAIN (state)"}:
            scores.setdefault(role, {})[int(ref.manifest["params"]["seed"])] = _score(ref)
    ready = [
        (a, b) for a, b in COMPARED if min(len(scores.get(a, {})), len(scores.get(b, {}))) >= 2
    ]
    arrays = [
        (np.array(list(scores[a].values())), np.array(list(scores[b].values()))) for a, b in ready
    ]
    verdicts = family_verdicts(arrays)
    comparisons = []
    for (a, b), (xa, xb), said in zip(ready, arrays, verdicts):
        low, high = difference_interval(xa, xb)
        comparisons.append(
            {
                "a": a,
                "b": b,
                "difference": rounded(xa.mean() - xb.mean()),
                "low": rounded(low),
                "high": rounded(high),
                "verdict": said,
                "equal": equivalent(xa, xb, EQUIVALENCE_MARGIN),
                "seeds": [len(xa), len(xb)],
            }
        )
    return {"scores": scores, "comparisons": comparisons, "family": len(ready)}


def _comparison_words(c: dict) -> str:
    if c["verdict"] == "holds":
        return f"{c['a']} above {c['b']}"
    if c["verdict"] == "does not hold":
        return f"{c['a']} below {c['b']}"
    if c["equal"]:
        return f"equal within ±{EQUIVALENCE_MARGIN:g} (TOST)"
    return "inconclusive (not shown different, not shown equal)"


# -- the probe ------------------------------------------------------------------------------
def trained_records(ref: ArtifactRef) -> list[dict]:
    """A run's evaluation records whose probe measured trained discriminators: those with
    ``probe_disc_step`` > 0, or, in runs logged before that field, all but the first (the
    rollout of step 0, measured with untrained discriminators, §6.4c). The first rule is
    ``stages/train_policy.py: trained_records``'s (a higher layer: not importable here)."""
    path = ref.file("eval_log")
    if not path.is_file():
        return []
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    records = [r for r in records if r.get("true_error_spearman") is not None]
    if any("probe_disc_step" in r for r in records):
        return [r for r in records if (r.get("probe_disc_step") or 0) > 0]
    return records[1:]


def _mean(records: list[dict], field: str) -> float | None:
    values = [r[field] for r in records if isinstance(r.get(field), (int, float))]
    values = [v for v in values if not math.isnan(v)]
    return float(np.mean(values)) if values else None


def probe_row(ref: ArtifactRef) -> dict:
    """One DOMAIN run's probe over its trained records: the true error's mean ‖ŝ′ − s′‖₂, its
    size per dimension (σ_model = mean / √obs_dim, the control grid's σ), quantiles, and
    Spearman of ℓ and g with it; the classifiers' accuracies."""
    records = trained_records(ref)
    obs_dim = get_env_spec((ref.manifest.get("dataset") or {}).get("env", "")).obs_dim
    error = _mean(records, "true_error_mean")
    return {
        "records": len(records),
        "score": rounded(_score(ref)),
        "true_error_mean": rounded(error, 3),
        "sigma_model": rounded(error / math.sqrt(obs_dim), 3) if error is not None else None,
        "q10": rounded(_mean(records, "true_error_q10"), 3),
        "q90": rounded(_mean(records, "true_error_q90"), 3),
        "spearman_ell": rounded(_mean(records, "true_error_spearman"), 3),
        "spearman_g": rounded(_mean(records, "true_error_spearman_g"), 3),
        "disc_accuracy_sas": rounded(_mean(records, "disc_accuracy"), 3),
        "disc_accuracy_sa": rounded(_mean(records, "disc_accuracy_sa"), 3),
    }


# -- the benchmarks' files ------------------------------------------------------------------
def read_checks(paths: Iterable[Path]) -> dict:
    """{paired: [report], control: [report]} from the bundles' ``mechanism-checks`` files
    (``paired-*.json``: paired_ell.py --json; ``control-*.json``: disc_control.py --json).
    Raises UserError (one line) on a file that is not one of those."""
    out: dict[str, list] = {"paired": [], "control": []}
    for path in sorted(paths):
        kind = "paired" if path.name.startswith("paired-") else "control"
        try:
            report = json.loads(path.read_text())
            needed = (
                ("auc", "auc_ci_delong", "run")
                if kind == "paired"
                else ("cells", "settings", "data")
            )
            if not all(k in report for k in needed):
                raise KeyError(needed)
        except (json.JSONDecodeError, KeyError, TypeError):
            raise UserError(f"{path}: not a {kind} report of benchmarks/ (damaged?)") from None
        out[kind].append({**report, "file": path.name})
    return out


def control_summary(report: dict) -> list[dict]:
    """The grid's cells over seeds: (layers, inputs, noise, σ) -> mean and sd of Spearman(ℓ, u),
    D_sas's AUC, the share of ℓ at ±4, and whether it "ranks" by §6.4c's rule."""
    groups: dict[tuple, list[dict]] = {}
    for c in report["cells"]:
        key = (c.get("layers", 1), c["normalize"], float(c["noise"]), float(c["sigma"]))
        groups.setdefault(key, []).append(c)
    null = {
        key[:3]: np.mean([c["spearman"] for c in cells if c["spearman"] is not None])
        for key, cells in groups.items()
        if key[3] == 0.0
    }
    rows = []
    for key, cells in sorted(groups.items()):
        values = [c["spearman"] for c in cells if c["spearman"] is not None]
        mean = float(np.mean(values)) if values else None
        twin = null.get(key[:3])
        ranks = (  # the rule's: 2 seeds at least, a mean ≥ RANKS_AT, a quiet null twin
            key[3] > 0
            and len(values) >= 2
            and mean is not None
            and mean >= RANKS_AT
            and twin is not None
            and abs(twin) < NULL_BELOW
        )
        rows.append(
            {
                "layers": key[0],
                "inputs": key[1],
                "noise": key[2],
                "sigma": key[3],
                "seeds": len(values),
                "spearman_mean": rounded(mean, 3),
                "spearman_sd": rounded(float(np.std(values, ddof=1)), 3)
                if len(values) > 1
                else None,
                "auc_sas": rounded(float(np.mean([c["auc_sas"] for c in cells])), 3),
                "bound_share": rounded(float(np.mean([c["bound_share"] for c in cells])), 3),
                "ranks": bool(ranks),
            }
        )
    return rows


def seed0_error_size(probes: list[dict]) -> dict[str, float]:
    """dataset -> σ_model of our models (§6.4c's rule: the mean over the seed-0 DOMAIN runs on
    the evidence's model; the poorer model's run is context, not ours)."""
    sizes: dict[str, list[float]] = {}
    for p in probes:
        if p["seed"] == 0 and p["role"] != "DOMAIN, poorer model" and p["sigma_model"] is not None:
            sizes.setdefault(p["dataset"], []).append(p["sigma_model"])
    return {dataset: float(np.mean(values)) for dataset, values in sizes.items()}


def nearest_sigma(sigmas: Iterable[float], size: float) -> float | None:
    """The grid's σ nearest ``size`` on a log scale (σ = 0, the null, never)."""
    positive = [s for s in sigmas if s > 0]
    if not positive or size is None or size <= 0:
        return None
    return min(positive, key=lambda s: abs(math.log(s / size)))


# -- the decision ---------------------------------------------------------------------------
def decide(oracle: dict, grids: dict[str, dict], paired: list[dict]) -> tuple[int, str]:
    """§6.4c's rule as declared: the first of 1–4 that applies, and its sentence.

    Args:
        oracle: ``oracle_comparison``'s result.
        grids: dataset -> {"our_sigma": σ nearest σ_model, "rows": control_summary rows}.
        paired: the paired tests' reports (``auc`` with ``delong``'s interval).
    """
    blind, other = [], []
    for dataset, grid in grids.items():
        at = [r for r in grid["rows"] if r["sigma"] == grid["our_sigma"]]
        ours = [r for r in at if (r["layers"], r["inputs"], r["noise"]) == OURS]
        if ours and not ours[0]["ranks"]:
            blind.append(dataset)
            other += [
                f"{dataset}: {r['layers']} layer(s), {r['inputs']} inputs, noise {r['noise']:g}"
                for r in at
                if r["ranks"]
            ]
    if other:
        return 1, (
            "a setting the paper leaves open makes ℓ see the error: at our models' error size "
            f"the engine's discriminators do not rank it, and {'; '.join(other)} does; it must be "
            "measured with DOMAIN (3 seeds, one dataset) before it can become a default"
        )
    primary = next(
        (c for c in oracle["comparisons"] if c["b"] == "ω uniform" and c["a"] == "oracle"), None
    )
    paired_reaches_half = [p for p in paired if _auc_low(p) is not None and _auc_low(p) <= 0.5]
    if primary and primary["verdict"] == "holds" and (blind or paired_reaches_half):
        return 2, (
            "the estimator misses an error the method could use: the oracle scores above ω "
            "uniform, and ℓ does not see the error at our models' error size"
        )
    if primary and primary["equal"]:
        return 3, (
            "the method's signal does not pay at this budget: the oracle's score equals ω "
            f"uniform's within ±{EQUIVALENCE_MARGIN:g} points (TOST)"
        )
    if primary is None:
        why = "the oracle comparison is not built"
    elif primary["verdict"] == "holds":
        why = "the oracle scores above ω uniform, but ℓ is not shown blind at our error size"
    elif primary["verdict"] == "does not hold":
        why = "the oracle scores below ω uniform: weighing by the true error did not help here"
    else:
        why = (
            f"oracle − ω uniform is {primary['difference']:+.1f} "
            f"[{primary['low']:+.1f}, {primary['high']:+.1f}] over "
            f"{primary['seeds'][0]} and {primary['seeds'][1]} seeds: neither above nor shown "
            f"equal within ±{EQUIVALENCE_MARGIN:g}; more seeds (or a longer budget) would decide"
        )
    return 4, f"undecided at this budget: {why}"


def poorer_model_note(probes: list[dict], paired: list[dict]) -> str:
    """Item 5's context sentence: ℓ on the poorer model's run beside the evidence models' ("" if
    it is not built)."""
    poorer = [p for p in probes if p["role"] == "DOMAIN, poorer model"]
    if not poorer or poorer[0]["spearman_ell"] is None:
        return ""
    p = poorer[0]
    ours = [q for q in probes if q["dataset"] == p["dataset"] and q["role"] not in CONTEXT]
    spread = [q["spearman_ell"] for q in ours if q["spearman_ell"] is not None]
    auc = next((r for r in paired if r["run"] == p["key"]), None)
    text = (
        f"\nContext, not a term of the rule: on a poorer model of {p['dataset']} (‖ŝ′ − s′‖₂ "
        f"{p['true_error_mean']:.2f}, σ_model {p['sigma_model']:.2f}) DOMAIN scores "
        f"{p['score']:.1f} and Spearman(ℓ, true error) is {p['spearman_ell']:+.3f}"
    )
    if spread:
        text += f" (the evidence's models: {min(spread):+.3f} to {max(spread):+.3f})"
    if auc is not None:
        low, high = auc["auc_ci_delong"]
        text += f"; its paired AUC {auc['auc']:.3f} [{low:.3f}, {high:.3f}]"
    return text + "."


# -- rule 1's settings, each measured with DOMAIN ---------------------------------------------
@dataclass(frozen=True)
class Variant:
    """A setting rule 1 named, measured with DOMAIN beside the default runs by §6.4c's rule
    for it (declared before its runs): the same rule for every variant, its words its own."""

    target: str  # stages.yaml's target of its runs
    prefix: str  # its nodes: PREFIX-ENV-LEVEL-sSEED
    numbers_key: str  # its entry in the section's numbers (results.json)
    role: str  # its runs' name in the paired table (read beside the rule, CONTEXT)
    label: str  # its score row
    default_label: str  # the default runs' score row
    short: str  # its name in a difference: "noise 0 − default"
    setting: str  # its config, as the sentences say it
    phrase: str  # what it changes, after "DOMAIN" / "ℓ sees the error in the runs"
    kept: str  # what stays the default when it is not adopted
    heading: str  # the bold lead of its paragraph and its table's title


VARIANTS = (
    Variant(
        target="mechanism-noise0",
        prefix="noise0-domain-",
        numbers_key="noise0",
        role="DOMAIN, noise 0",
        label="DOMAIN (noise 0)",
        default_label="DOMAIN (noise 0.1, default)",
        short="noise 0",
        setting="`disc_noise: 0`",
        phrase="without input noise",
        kept="0.1",
        heading="Rule 1's next step",
    ),
    Variant(
        target="mechanism-2layers",
        prefix="layers2-domain-",
        numbers_key="layers2",
        role="DOMAIN, 2 layers",
        label="DOMAIN (2 layers, standardised inputs)",
        default_label="DOMAIN (1 layer, raw inputs, default)",
        short="2 layers",
        setting="`disc_layers: 2` and `disc_normalize: true`",
        phrase="with 2-layer discriminators on standardised inputs",
        kept="1 layer on raw inputs",
        heading="Rule 1's second setting",
    ),
)
CONTEXT = ("DOMAIN, poorer model", *(v.role for v in VARIANTS))  # read beside the rule, not by it


def variant_pairs(
    variant: Variant, found: Mapping[str, Mapping[str, ArtifactRef]]
) -> tuple[dict, dict]:
    """({seed: run}, {seed: run}): the variant's DOMAIN runs of its target and, for each, the
    default DOMAIN run of its dataset and seed (node ``t2-domain-ENV-LEVEL-sSEED``), wherever a
    report target found it (the evidence's bundle holds seeds 0-2)."""
    every = {node: ref for nodes in found.values() for node, ref in nodes.items()}
    runs, default = {}, {}
    for node, ref in found.get(variant.target, {}).items():
        if node.startswith(variant.prefix) and ref.stage == "train-policy":
            seed = int(ref.manifest["params"]["seed"])
            runs[seed] = ref
            twin = every.get(DEFAULT_PREFIX + node[len(variant.prefix) :])
            if twin is not None:
                default[seed] = twin
    return runs, default


def variant_decision(variant: Variant, runs: Mapping[int, ArtifactRef],
                     default: Mapping[int, ArtifactRef], paired: list[dict]) -> dict:  # fmt: skip
    """§6.4c's rule for a setting rule 1 named, as declared: (A) ℓ sees the error in the runs
    (the variant's seed-0 run's paired AUC with its DeLong interval above 0.5, and the mean over
    its runs of the probe's Spearman(ℓ, true error) ≥ SEES_AT); (B) not worse (variant −
    default, Welch's 90 % interval above −EQUIVALENCE_MARGIN). A and B: adopt; A alone: keep,
    it sees the error; not A: keep, it does not. Needs 2 seeds a side."""
    scores = {
        variant.default_label: {s: _score(r) for s, r in sorted(default.items())},
        variant.label: {s: _score(r) for s, r in sorted(runs.items())},
    }
    spearman = {s: probe_row(r)["spearman_ell"] for s, r in sorted(runs.items())}
    seed0 = runs.get(0)
    report = next((p for p in paired if seed0 is not None and p["run"] == seed0.key), None)
    out: dict = {"scores": scores, "spearman_ell": spearman, "paired_auc": None,
                 "paired_low": None, "decision": "not built"}  # fmt: skip
    if report is not None:
        out["paired_auc"], out["paired_low"] = rounded(report["auc"], 3), _auc_low(report)
    if min(len(runs), len(default)) < 2:
        out["text"] = "not built: it needs 2 seeds a side (3 planned)"
        return out
    a = np.array(list(scores[variant.label].values()))
    b = np.array(list(scores[variant.default_label].values()))
    low95, high95 = difference_interval(a, b)
    low90, high90 = difference_interval(a, b, level=NOT_WORSE_LEVEL)
    values = [v for v in spearman.values() if v is not None]
    mean_spearman = float(np.mean(values)) if values else None
    sees = (
        out["paired_low"] is not None
        and out["paired_low"] > 0.5
        and mean_spearman is not None
        and mean_spearman >= SEES_AT
    )
    not_worse = low90 > -EQUIVALENCE_MARGIN
    out |= {
        "difference": rounded(a.mean() - b.mean(), 2),
        "interval_95": [rounded(low95, 2), rounded(high95, 2)],
        "interval_90": [rounded(low90, 2), rounded(high90, 2)],
        "spearman_mean": rounded(mean_spearman, 3),
        "sees": bool(sees),
        "not_worse": bool(not_worse),
        "decision": "adopt" if sees and not_worse else ("keep: sees" if sees else "keep: blind"),
    }
    out["text"] = _variant_text(variant, out, len(values), (len(a), len(b)))
    return out


def _variant_text(v: Variant, out: dict, runs: int, seeds: tuple[int, int]) -> str:
    """The decision's sentence from ``variant_decision``'s numbers."""
    auc = "no paired test" if out["paired_auc"] is None else (
        f"paired AUC {out['paired_auc']:.3f} (DeLong low {out['paired_low']:.3f})"
    )  # fmt: skip
    if out["spearman_mean"] is not None:
        auc += f", mean Spearman(ℓ, true error) {out['spearman_mean']:+.3f} over {runs} runs"
    (l90, h90), (l95, h95) = out["interval_90"], out["interval_95"]
    gap = (
        f"{v.short} − default {out['difference']:+.2f} (90 % [{l90:+.2f}, {h90:+.2f}], "
        f"95 % [{l95:+.2f}, {h95:+.2f}], {seeds[0]} and {seeds[1]} seeds)"
    )
    if out["decision"] == "adopt":
        return (
            f"adopt: {v.phrase} ℓ sees the error in the runs ({auc}) and the score is "
            f"not worse ({gap}, above −{EQUIVALENCE_MARGIN:g}): {v.setting} becomes the "
            f"default, {v.kept} stays selectable"
        )
    if out["decision"] == "keep: sees":
        return (
            f"keep {v.kept}: {v.phrase} ℓ sees the error in the runs ({auc}), but the "
            f"score is not shown not worse ({gap}: its 90 % interval reaches "
            f"−{EQUIVALENCE_MARGIN:g})"
        )
    return (
        f"keep {v.kept}: the grid's setting did not make ℓ see the error in the runs ({auc}; "
        f"the rule needs the AUC's interval above 0.5 and a mean ≥ {SEES_AT:g}); score {gap}"
    )


def _variant_table(v: Variant, out: dict, dataset: str) -> Table:
    seeds = sorted({s for by_seed in out["scores"].values() for s in by_seed})
    rows = [
        [role, *(rounded(by_seed.get(s), 2) for s in seeds), _mean_sd(list(by_seed.values()), 2)]
        for role, by_seed in out["scores"].items()
    ]
    rows.append(
        [f"Spearman(ℓ, true error), {v.short}", *(out["spearman_ell"].get(s) for s in seeds),
         "" if out.get("spearman_mean") is None else f"{out['spearman_mean']:+.3f}"]
    )  # fmt: skip
    if out.get("interval_90"):
        (l90, h90), (l95, h95) = out["interval_90"], out["interval_95"]
        interval = f"[90 %: {l90:+.2f}, {h90:+.2f}; 95 %: {l95:+.2f}, {h95:+.2f}]"
        rows.append(
            [f"{v.short} − default", *([""] * len(seeds)), f"{out['difference']:+.2f} {interval}"]
        )
    return Table(
        v.target,
        [dataset, *(f"seed {s}" for s in seeds), "mean ± sd / difference"],
        rows,
        [
            f"DOMAIN (default reading, the paper's H and λ) {v.phrase} ({v.setting}), beside "
            "the default DOMAIN runs on the same seeds' models. Spearman: the probe's, over "
            "each run's trained records. The rule (§6.4c, declared before the runs): adopt when "
            "the seed-0 paired AUC's DeLong interval is above 0.5, the mean Spearman ≥ "
            f"{SEES_AT:g} and the 90 % interval of the difference is above "
            f"−{EQUIVALENCE_MARGIN:g}."
        ],
        title=f"{v.heading}: DOMAIN {v.phrase}",
        tex=False,  # not a table of the paper: README and results.json only
        digits=2,
    )


def _auc_low(report: dict) -> float | None:
    interval = report.get("auc_ci_delong")
    return float(interval[0]) if interval else None


# -- the section ----------------------------------------------------------------------------
def mechanism_section(ctx: ReportContext) -> Section:
    """``mechanism``'s runs and the bundles' ``mechanism-checks`` as one section."""
    found = ctx.found.get(TARGET, {})
    runs = _runs(found)
    oracle = oracle_comparison(runs)
    checks = read_checks(ctx.checks.get(CHECKS_DIR, []))
    probes = [
        {
            "role": role,
            "dataset": _dataset(ref),
            "seed": ref.manifest["params"]["seed"],
            "key": ref.key,
            **probe_row(ref),
        }
        for role, ref in runs
        if role is not None and role.startswith("DOMAIN")
    ]
    sigma_of = seed0_error_size(probes)
    grids = {}
    for report in checks["control"]:
        dataset = grid_dataset(report)
        grid = grids.setdefault(dataset, {"rows": [], "files": []})
        grid["rows"] += control_summary(report)
        grid["files"].append(report["file"])
        grid["our_sigma"] = nearest_sigma({r["sigma"] for r in grid["rows"]}, sigma_of.get(dataset))
    variants = [(v, *variant_pairs(v, ctx.found)) for v in VARIANTS]
    run_of = {ref.key: (role, _dataset(ref)) for role, ref in runs}
    for v, measured, _ in variants:
        run_of |= {ref.key: (v.role, _dataset(ref)) for ref in measured.values()}
    # the rule reads the paired tests of the evidence's models at the engine's setting; the
    # poorer model's and the variants' runs are context (§6.4c)
    ruled = [p for p in checks["paired"] if run_of.get(p["run"], ("",))[0] not in CONTEXT]
    number, conclusion = decide(oracle, grids, ruled)
    tables = [_oracle_table(oracle), _probe_table(probes)]
    if checks["paired"]:
        tables.append(_paired_table(checks["paired"], run_of))
    tables += [_grid_table(dataset, grid) for dataset, grid in sorted(grids.items())]
    md = [
        "DOMAIN's ω is meant to put the penalty where the model is wrong (ℓ from the two "
        "discriminators, Eqs. 12–13). The oracle gives DOMAIN the simulator's true error of each "
        "model pair in ℓ's place; the probe, the paired test and the control grid ask whether ℓ "
        "sees the error (docs/design.md §6.4c).",
        "",
        *(part for t in tables for part in (to_markdown(t), "")),
        f"**Conclusion (rule {number} of docs/design.md §6.4c, declared before the runs):** "
        f"{conclusion}.",
        poorer_model_note(probes, checks["paired"]),
        ctx.missing_note(TARGET),
        "",
    ]
    numbers = {
        "oracle": oracle,
        "probes": probes,
        "paired": [_paired_numbers(p) for p in checks["paired"]],
        "grids": grids,
        "conclusion": {"rule": number, "text": conclusion},
    }
    measured_refs = []
    for v, measured, default in variants:
        out = variant_decision(v, measured, default, checks["paired"])
        numbers[v.numbers_key] = out
        if measured:
            dataset = _dataset(next(iter(measured.values())))
            table = _variant_table(v, out, dataset)
            tables.append(table)
            md += [to_markdown(table), ""]
        md += [
            f"**{v.heading} (DOMAIN with {v.setting}, its rule declared in §6.4c before its "
            f"runs):** {out['text']}.",
            ctx.missing_note(v.target),
            "",
        ]
        measured_refs += [*measured.values(), *default.values()]
    md.append(artifact_list([*(ref for _, ref in runs), *measured_refs]))
    built = bool(runs) or bool(checks["paired"]) or bool(checks["control"])
    keys = [r.key for _, r in runs] + list(dict.fromkeys(r.key for r in measured_refs))
    return Section(
        TITLE, "\n".join(md), tables, numbers, {"keys": keys}, built or bool(measured_refs)
    )


TITLE = "Does ℓ see the model's error? (docs/design.md §6.4c)"


def grid_dataset(report: dict) -> str:
    """The grid's dataset: the ``(env-level)`` its source label ends with (a store's dataset
    artifact, ``disc_control.py --store``), else the source itself (a file, ``synthetic:N``)."""
    source = str(report["data"]["source"])
    named = re.search(r"\(([^()]+)\)$", source)
    return named.group(1) if named else source


def _oracle_table(oracle: dict) -> Table:
    seeds = sorted({s for by_seed in oracle["scores"].values() for s in by_seed})
    rows = [
        [role, *(rounded(by_seed.get(s)) for s in seeds), _mean_sd(list(by_seed.values()))]
        for role, by_seed in oracle["scores"].items()
    ]
    rows += [
        [
            f"{c['a']} − {c['b']}",
            *([""] * len(seeds)),
            f"{c['difference']:+.1f} [{c['low']:+.1f}, {c['high']:+.1f}]: {_comparison_words(c)}",
        ]
        for c in oracle["comparisons"]
    ]
    return Table(
        "mechanism-oracle",
        [
            "halfcheetah-medium-replay",
            *(f"seed {s}" for s in seeds),
            "mean ± sd / difference [95 %]",
        ],
        rows,
        [
            "Normalised score of each run (the mean of its last evaluations), the same seed's "
            "model for every method. Differences: Welch's 95 % t interval each; the verdicts "
            f"read the {oracle['family']} comparisons as one family (Holm, family-wise 5 %); "
            f"'equal' only by TOST within ±{EQUIVALENCE_MARGIN:g} points (declared before the "
            "runs)."
        ],
        title="The oracle beside ω uniform and DOMAIN",
        tex=False,  # not a table of the paper: README and results.json only
        digits=1,
    )


def _mean_sd(values: list[float], digits: int = 1) -> str:
    if not values:
        return "missing"
    sd = f" ± {np.std(values, ddof=1):.{digits}f}" if len(values) > 1 else ""
    return f"{np.mean(values):.{digits}f}{sd}"


def _probe_table(probes: list[dict]) -> Table:
    rows = [
        [
            p["dataset"],
            p["role"],
            p["seed"],
            p["records"],
            p["true_error_mean"],
            p["sigma_model"],
            p["spearman_ell"],
            p["spearman_g"],
            p["disc_accuracy_sas"],
            p["disc_accuracy_sa"],
        ]
        for p in probes
    ]
    return Table(
        "mechanism-probe",
        [
            "dataset",
            "run",
            "seed",
            "records",
            "‖ŝ′ − s′‖₂",
            "σ_model",
            "Spearman(ℓ)",
            "Spearman(g)",
            "acc D_sas",
            "acc D_sa",
        ],
        rows,
        [
            "Means over each run's evaluation records whose discriminators had trained (1000 fresh "
            "model pairs each, agents/true_error_probe.py). σ_model = ‖ŝ′ − s′‖₂ / √obs_dim, the "
            "error per dimension, the control grid's σ. Spearman(g): the weight g = exp(ℓ) clipped "
            "(ties at the floor share their rank; '-' where a run predates the field)."
        ],
        title="ℓ against the simulator's error in the runs (the probe)",
        tex=False,  # not a table of the paper: README and results.json only
        digits=3,
    )


PAIRED_FIELDS = ("file", "run", "env", "auc", "auc_ci_delong", "paired_win_share", "pairs")


def _paired_numbers(p: dict) -> dict:
    return {k: p.get(k) for k in PAIRED_FIELDS}


def _paired_table(paired: list[dict], run_of: Mapping[str, tuple[str, str]]) -> Table:
    rows = []
    for p in paired:
        role, dataset = run_of.get(p["run"], ("", p.get("env", "")))
        low, high = p["auc_ci_delong"]
        ell = p.get("log_ratio") or {}
        rows.append(
            [
                dataset,
                f"{role} `{str(p['run'])[:8]}`".strip(),
                p.get("pairs"),
                f"{p['auc']:.3f} [{low:.3f}, {high:.3f}]",
                rounded(p.get("paired_win_share"), 3),
                rounded((ell.get("model") or {}).get("mean"), 2),
                rounded((ell.get("true") or {}).get("mean"), 2),
                rounded((ell.get("model") or {}).get("share_at_plus4"), 3),
            ]
        )
    return Table(
        "mechanism-paired",
        [
            "dataset",
            "run",
            "pairs",
            "AUC [DeLong 95 %]",
            "own ŝ′ higher",
            "ℓ mean, model s′",
            "ℓ mean, true s′",
            "ℓ at +4, model s′",
        ],
        rows,
        [
            "benchmarks/paired_ell.py on the run's fresh model pairs: P(ℓ(s, a, ŝ′) > ℓ(s, a, "
            "s′_true)) over all couples (0.5: ℓ cannot tell the model's next state from the "
            "world's); own ŝ′ higher: the share of pairs whose own model next state scores higher."
        ],
        title="The paired test",
        tex=False,  # not a table of the paper: README and results.json only
        digits=3,
    )


def _grid_table(dataset: str, grid: dict) -> Table:
    rows = [
        [
            r["layers"],
            r["inputs"],
            f"{r['noise']:g}",
            f"{r['sigma']:g}" + (" ◀ our error" if r["sigma"] == grid.get("our_sigma") else ""),
            r["seeds"],
            f"{r['spearman_mean']:+.2f}"
            + (f" ± {r['spearman_sd']:.2f}" if r["spearman_sd"] is not None else ""),
            r["auc_sas"],
            r["bound_share"],
            "ranks" if r["ranks"] else "",
        ]
        for r in grid["rows"]
    ]
    return Table(
        f"mechanism-control-{dataset}",
        ["layers", "inputs", "noise", "σ", "seeds", "Spearman(ℓ, u)", "AUC D_sas", "ℓ at ±4", ""],
        rows,
        [
            f"benchmarks/disc_control.py on {dataset}'s own pairs ({', '.join(grid['files'])}): "
            "the discriminators at the cpu budget, model rows = the data's s′ + σ·u(s, a)·ε. "
            f"A cell ranks when its mean over seeds is ≥ {RANKS_AT:g} and its σ = 0 twin's |mean| "
            f"< {NULL_BELOW:g} (§6.4c). ◀: the σ nearest our models' σ_model (the seed-0 "
            "DOMAIN runs'). The engine's setting: 1 layer, raw inputs, noise 0.1."
        ],
        title=f"The control grid ({dataset})",
        tex=False,  # not a table of the paper: README and results.json only
        digits=3,
    )
