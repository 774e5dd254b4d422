"""Benchmark specs and their jobs.

A benchmark (`config.BenchmarkSpec`, shipped in drake_riskview/models/benchmarks/) lists scenes (a
scenario file plus YAML overrides), seeds, presets and closed-loop variants (variants.py; default
one preset, "ours" only). `make_jobs` expands it into one picklable `Job` per (preset, scene,
variant, seed): the scenario as run (the scene's file, its overrides, the spec's, the preset, the
variant's override, the job seed as ``mapping.seed``, ``nbv.seed`` and ``sensing.seed``) and
where it writes (``<out>/runs/<scene>_s<seed>/``, or ``<scene>_<variant>_<preset>_s<seed>/``
with several presets or variants).
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_riskview.config import (
    MODELS_DIR,
    BenchmarkSpec,
    EvalConfig,
    Scenario,
    apply_preset,
    as_preset,
    dump_scenario,
    load_scenario,
    one_of,
    parse_yaml_strict,
    resolve_path,
    shipped_file,
    shipped_names,
    validate_spec,
)
from drake_riskview.errors import ConfigError, cut
from drake_riskview.evaluation.variants import BASELINE, VARIANT_OVERRIDES, as_variant, baseline_pairs

BENCHMARKS_DIR = MODELS_DIR / "benchmarks"
DEFAULT_SPEC = BENCHMARKS_DIR / "paper.yaml"


def load_spec(path=None) -> BenchmarkSpec:
    """Read a `BenchmarkSpec` YAML or a shipped spec's name (``quick``, ``paper``; unknown keys
    are errors); default the shipped ``paper`` spec."""
    path = shipped_file(path, BENCHMARKS_DIR, DEFAULT_SPEC)
    if not path.is_file():
        raise ConfigError(f"benchmark spec {path} does not exist; give a YAML file or a shipped "
                          f"spec's name ({one_of(shipped_names(BENCHMARKS_DIR))})")
    try:
        text = path.read_text()
        parse_yaml_strict(text, f"benchmark spec {path}")
        spec = yaml_load_typed(schema=BenchmarkSpec, data=text)
    except ConfigError:
        raise
    except Exception as e:
        raise ConfigError(f"cannot read benchmark spec {path}: {cut(str(e))}\n(check the keys against "
                          f"BenchmarkSpec / BenchmarkScene / EvalConfig in drake_riskview/config.py)") from None
    validate_spec(spec, str(path))
    _check_diagnosis(spec, str(path))
    spec_dir = str(path.resolve().parent)
    for s in spec.scenes:  # scenario paths are relative to the spec file
        if s.scenario and not s.scenario.startswith("package://") and not Path(s.scenario).is_absolute():
            s.scenario = str(Path(spec_dir) / s.scenario)
    return spec


def _check_diagnosis(spec: BenchmarkSpec, where: str) -> None:
    """``diagnosis: true`` needs an NBV variant and its baseline (`variants.BASELINE`) in the spec;
    ``diagnosis_seeds`` is a count of seeds (0: all)."""
    if spec.diagnosis_seeds < 0:
        raise ConfigError(f"benchmark spec {where}: diagnosis_seeds must be >= 0 (0 = every seed), "
                          f"got {spec.diagnosis_seeds}")
    if spec.diagnosis and not baseline_pairs(spec.variants):
        pairs = ", ".join(f"{v.value} with {b.value}" for v, b in BASELINE.items())
        raise ConfigError(f"benchmark spec {where}: diagnosis: true compares an NBV variant with its baseline "
                          f"({pairs}), but variants are {spec.variants}; add a pair or set diagnosis: false")


def merge_yaml(obj, schema, text: str, what: str):
    """`obj` with the YAML overrides `text` (yaml_load_typed with obj as the defaults, after
    parse_yaml_strict's checks: no aliases, no duplicate keys)."""
    if not text.strip():
        return obj
    parse_yaml_strict(text, f"overrides for {what}")
    try:
        return yaml_load_typed(schema=schema, data=text, defaults=obj)
    except Exception as e:
        raise ConfigError(f"bad overrides for {what}: {cut(str(e))}") from None


@dataclass
class Job:
    """One (scene, seed) run: everything a worker needs, picklable (no Drake objects)."""

    scene: str
    seed: int
    out_dir: str
    variant: str = "ours"  # variants.Variant value
    preset: str = "default"  # config.Preset value
    scenario_yaml: str = ""  # the scenario as run (dump_scenario); empty when `error` is set
    source_dir: str = ""
    eval_cfg: EvalConfig = field(default_factory=EvalConfig)
    max_wall_time: float | None = None
    error: str = ""  # set when the scenario could not even be built (the job is recorded as failed)
    # A digest of what the job reads besides its scenario (a diagnosis job: its source runs'
    # records), part of its cache key (cache.job_key).
    inputs: str = ""


def _seed_list(spec: BenchmarkSpec, seeds: int | None) -> list[int]:
    """The first `seeds` of spec.seeds, or 0..seeds−1 added when the spec lists fewer."""
    seed_list = list(spec.seeds)
    if seeds is None:
        return seed_list
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    if len(seed_list) < seeds:
        return (seed_list + [s for s in range(seeds) if s not in seed_list])[:seeds]
    return seed_list[:seeds]


def make_jobs(spec: BenchmarkSpec, out_dir, *, seeds: int | None = None, quick: bool = False) -> list[Job]:
    """The jobs of `spec` (presets × scenes × variants × seeds; ``seeds`` = N takes the first N
    of spec.seeds, or 0..N−1 when the spec lists fewer). Scenario errors become failed jobs,
    never exceptions; an unknown preset or variant is a ConfigError."""
    seed_list = _seed_list(spec, seeds)
    bad = {v: n for v, n in spec.variant_seeds.items() if v not in spec.variants or n < 1}
    if bad:
        raise ConfigError(f"variant_seeds {bad}: name variants of the spec ({spec.variants}) with >= 1 seed each")
    ev = spec.eval
    if quick:
        ev = merge_yaml(dataclasses.replace(ev), EvalConfig, spec.quick_eval, "quick_eval")
    out = Path(out_dir).resolve()  # absolute: a Ray worker's working directory never matters
    presets = [as_preset(p) for p in spec.presets]
    variants = [as_variant(v) for v in spec.variants]
    jobs = []
    scenes = [e for e in spec.scenes if not (quick and spec.quick_scenes) or e.name in spec.quick_scenes]
    for preset, entry, variant, seed in itertools.product(presets, scenes, variants, seed_list):
        if seed not in seed_list[:spec.variant_seeds.get(variant.value, len(seed_list))]:
            continue
        name = f"{entry.name}_s{seed}" if (len(presets), len(variants)) == (1, 1) \
            else f"{entry.name}_{variant.value}_{preset.value}_s{seed}"
        job = Job(scene=entry.name, seed=int(seed), out_dir=str(out / "runs" / name),
                  variant=variant.value, preset=preset.value,
                  eval_cfg=ev, max_wall_time=spec.max_wall_time_per_run or None)
        try:
            sc = _job_scenario(spec, entry, preset, variant, int(seed), quick)
            job.scenario_yaml, job.source_dir = dump_scenario(sc), sc.source_dir
        except Exception as e:
            job.error = f"{type(e).__name__}: {e}"
        jobs.append(job)
    return jobs


def _job_scenario(spec: BenchmarkSpec, entry, preset, variant, seed: int, quick: bool) -> Scenario:
    """The scenario of one job: the scene's file, its overrides, the spec's (and quick)
    overrides, the preset (apply_preset), the variant's override, the job seed."""
    sc = load_scenario(resolve_path(Scenario(), entry.scenario) if entry.scenario else None)
    sc = merge_yaml(sc, Scenario, entry.overrides, f"scene {entry.name}")
    sc = merge_yaml(sc, Scenario, spec.overrides, "spec overrides")
    if quick:
        sc = merge_yaml(sc, Scenario, spec.quick_overrides, "quick_overrides")
    sc = apply_preset(sc, preset)
    sc = merge_yaml(sc, Scenario, VARIANT_OVERRIDES.get(variant, ""), f"variant {variant.value}")
    sc.name = entry.name
    sc.mapping.seed = seed
    sc.nbv.seed = seed
    sc.sensing.seed = seed
    return sc


def job_scenario(job: Job) -> Scenario:
    """The scenario a job runs (its YAML, read back with its source folder)."""
    sc = load_scenario(data=job.scenario_yaml)
    sc.source_dir = job.source_dir
    return sc
