"""Hardware bundles: bundles/<task>/<run_id>/ holds what a person carries to the lab, verified.

Every bundle has manifest.json (schema version, provenance, test metrics, and every file with its
SHA-256, size and meaning), policy.parquet (the run's repaired policy, byte for byte),
failures.parquet (one row per predicted failure scenario: phi, cost, log-density, and the
simulated outcome of the repaired and the nominal policy as fixed-size list columns with shapes
and units in the schema metadata) and README.md. A task with a hardware target (see TARGETS)
adds the target's own files (the Robotarium's main.py and .npy files for search3v5, the car's
ONNX policies and scenario files for highway_car). A target that sets `prior_sample_size` also
gets prior_sample.parquet: that many i.i.d. prior scenarios drawn with a fixed key derived from
the run's seed (prior_sample_key), simulated with both policies like the failure scenarios, so
the lab can compare the policies on the paper's unbiased hardware sample as well.

The bundle is built in a hidden temporary folder next to its destination, checked with
`load_bundle`, and renamed into place: a reader never sees half a bundle. `load_bundle` checks
the schema version, that the manifest lists every file of its target (Target.files) and that its
config_hash matches its config, every checksum and every column and array shape, and raises
BundleError naming the file; nothing is loaded with pickle.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Mapping, Protocol

import numpy as np

from hardware_export.atomic import write_json
from hardware_export.provenance import config_hash, git_revision, versions
from hardware_export.parquet import (ArrayColumn, BundleError, read_failure_set, read_policy,
                                     write_failure_set)

BUNDLE_SCHEMA_VERSION = "1"
MANIFEST = "manifest.json"
REQUIRED_FILES = ("policy.parquet", "failures.parquet", "README.md")
PRIOR_SAMPLE_FILE = "prior_sample.parquet"  # required where the target sets prior_sample_size
# fold_in tag of the prior sample's key under PRNGKey(seed): apart from radium_core.keys' streams
# (0 and 1), so the hardware sample shares no draws with the run's chains or its test set.
PRIOR_SAMPLE_STREAM = 0x4857
SCENARIO_KINDS = ("predicted_failure", "prior_sample")  # failures.parquet rows, then the sample's
# task name -> "module:attribute" of its hardware target (imported only when a bundle needs it).
TARGETS: dict[str, str] = {"search3v5": "hardware_export.robotarium:RobotariumTarget",
                           "highway_car": "hardware_export.car:CarTarget"}
POLICIES = ("repaired", "nominal")  # the simulated outcome of each, per failure scenario


@dataclass
class BundleContext:
    """What a target needs to write its files: the run, its task, and the simulated scenarios."""

    run_dir: Path
    summary: dict[str, Any]
    task: Any                              # envs.task.Task
    thetas: dict[str, np.ndarray]          # "repaired" / "nominal" -> (theta_dim,)
    failures: dict[str, Any]               # read_failure_set of the run (phi, cost, ...)
    simulations: dict[str, dict[str, np.ndarray]]  # policy -> simulate output, (scenarios, ...)
    prior_phis: np.ndarray | None = None   # (prior scenarios, phi_dim): the fixed prior sample
    prior_simulations: dict[str, dict[str, np.ndarray]] | None = None  # as simulations

    @property
    def scenarios(self) -> int:
        """How many predicted failure scenarios (rows of failures.parquet)."""
        return int(self.failures["phi"].shape[0])

    @property
    def prior_scenarios(self) -> int:
        """How many prior-sample scenarios (0 for a target without a prior sample)."""
        return 0 if self.prior_phis is None else int(self.prior_phis.shape[0])

    def labels(self) -> list[tuple[int, str, int]]:
        """(scenario id, kind, index within kind) of every scenario: the predicted failures
        first (id = index), then the prior sample (id = failures + index)."""
        return ([(i, SCENARIO_KINDS[0], i) for i in range(self.scenarios)]
                + [(self.scenarios + i, SCENARIO_KINDS[1], i) for i in range(self.prior_scenarios)])

    def all_phis(self) -> np.ndarray:
        """(all scenarios, phi_dim) in the order of labels()."""
        parts = [np.asarray(self.failures["phi"], np.float32)]
        if self.prior_phis is not None:
            parts.append(np.asarray(self.prior_phis, np.float32))
        return np.concatenate(parts)

    def all_simulations(self, policy: str) -> dict[str, np.ndarray]:
        """One policy's simulate outputs over all scenarios, in the order of labels()."""
        own = self.simulations[policy]
        if not self.prior_simulations:
            return own
        prior = self.prior_simulations[policy]
        return {k: np.concatenate([own[k], prior[k]]) for k in own}


@dataclass
class BundleFile:
    """One file of a bundle written by a target: its path relative to the bundle, and meaning."""

    path: str
    meaning: str


class Target(Protocol):
    """A hardware target: extra files and a README section for the tasks it serves."""

    name: str
    files: tuple[str, ...]                 # what write_files adds: load_bundle requires them all
    units: Mapping[str, tuple[str, str]]   # simulate output name -> (unit, one-line meaning)
    # Optional attribute `failure_outputs: tuple[str, ...]`: the simulate outputs that go into
    # failures.parquet (default: all; a vision task would leave out its rendered images).
    # Optional attribute `prior_sample_size: int`: how many fixed prior scenarios the bundle
    # adds (prior_sample.parquet, BundleContext.prior_*; default 0: none).

    def write_files(self, ctx: BundleContext, folder: Path) -> list[BundleFile]: ...

    def readme(self, ctx: BundleContext) -> str: ...


@dataclass
class Bundle:
    """A loaded, checked bundle."""

    path: Path
    manifest: dict[str, Any]
    theta: np.ndarray
    policy_metadata: dict[str, str]
    failures: dict[str, Any]
    failures_metadata: dict[str, str]
    files: dict[str, Path] = field(default_factory=dict)   # manifest path -> absolute path
    prior: dict[str, Any] | None = None    # read_failure_set of prior_sample.parquet, if any

    def array(self, name: str) -> np.ndarray:
        """A .npy file of the bundle, loaded without pickle (checked by load_bundle)."""
        return np.load(self.files[name], allow_pickle=False)

    def json(self, name: str) -> Any:
        return json.loads(self.files[name].read_text())


def target_for(task_name: str) -> Target | None:
    spec = TARGETS.get(task_name)
    if spec is None:
        return None
    module, attr = spec.split(":")
    return getattr(importlib.import_module(module), attr)()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def nominal_theta(task, config: Mapping[str, Any]) -> np.ndarray:
    """The run's initial policy: chain 0 of task.init_theta under the run's seed (as the coordinator)."""
    from radium_core.keys import init_keys

    thetas = task.init_theta(init_keys(int(config["seed"])).init_theta, int(config["chains"]))
    return np.asarray(thetas, np.float32)[0]


def prior_sample_size(target: Target | None) -> int:
    """How many fixed prior scenarios a bundle of this target holds (0: none)."""
    return int(getattr(target, "prior_sample_size", 0) or 0)


def prior_sample_key(seed: int):
    """The prior sample's key: fold_in(PRNGKey(seed), PRIOR_SAMPLE_STREAM), fixed per seed."""
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(int(seed)), PRIOR_SAMPLE_STREAM)


def prior_sample(task, seed: int, size: int) -> np.ndarray:
    """(size, phi_dim) i.i.d. prior scenarios task.sample_phi(prior_sample_key(seed), size):
    the same for every bundle of a run, and reproducible from the seed alone."""
    return np.asarray(task.sample_phi(prior_sample_key(seed), int(size)), np.float32)


def simulate_scenarios(task, thetas: Mapping[str, np.ndarray],
                       phis: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """task.simulate(theta, phi) for every policy and every row of phis (one compilation):
    policy -> {output: (rows, ...)}."""
    import jax

    names = list(thetas)
    stacked = np.stack([np.asarray(thetas[n], np.float32) for n in names])
    batched = jax.vmap(jax.vmap(task.simulate, in_axes=(None, 0)), in_axes=(0, None))
    out = jax.jit(batched)(stacked, np.asarray(phis, np.float32))
    return {n: {k: np.asarray(v[i]) for k, v in out.items()} for i, n in enumerate(names)}


def _failure_arrays(simulations: Mapping[str, Mapping[str, np.ndarray]],
                    target: Target | None) -> dict[str, ArrayColumn]:
    units = dict(getattr(target, "units", {}) or {})
    keep = getattr(target, "failure_outputs", None)
    arrays = {}
    for policy, outputs in simulations.items():
        for key, values in outputs.items():
            if keep is not None and key not in keep:
                continue
            unit, meaning = units.get(key, ("", key))
            arrays[f"{policy}.{key}"] = ArrayColumn(
                values, unit, f"{meaning}, simulated with the {policy} policy")
    return arrays


def _verdict(summary: Mapping[str, Any]) -> dict[str, Any] | None:
    """The run's repair verdict (older summaries lack it: then it is computed from their metrics)."""
    if summary.get("repair_verdict"):
        return summary["repair_verdict"]
    if summary.get("initial") and summary.get("repaired"):
        from radium_core.evaluation import repair_verdict

        return repair_verdict(summary["initial"], summary["repaired"])
    return None


def _readme(ctx: BundleContext, manifest: dict[str, Any], target: Target | None) -> str:
    s = ctx.summary
    rows = "\n".join(f"| `{f['path']}` | {f['meaning']} |" for f in manifest["files"])
    metrics = []
    for part in ("initial", "repaired"):
        m = s.get(part) or {}
        if m:
            ci = m.get("failure_rate_ci", [float("nan")] * 2)
            metrics.append(f"| {part} | {100 * m['failure_rate']:.1f}% "
                           f"[{100 * ci[0]:.1f}%, {100 * ci[1]:.1f}%] | {m['mean_cost']:.4f} | "
                           f"{m.get('p99_cost', float('nan')):.4f} |")
    metrics_text = "\n".join(metrics)
    verdict = manifest.get("repair_verdict") or {}
    if verdict.get("verdict") == "worse":
        metrics_text += ("\n\n**Warning: the repaired policy fails more often than the initial one "
                         "in simulation** (95% intervals disjoint). Do not take it to hardware "
                         "before a look at the run's repair settings.")
    elif verdict:
        metrics_text += (f"\n\nRepair verdict: {verdict['verdict']} ({verdict['rule']}).")
    section = target.readme(ctx) if target is not None else ""
    code = (f"the run's code at commit {manifest['run_git']}" if manifest.get("run_git") else
            "the run's code commit unrecorded")
    if manifest.get("run_git") != manifest["git"]:
        code += f", bundle written at commit {manifest['git']}"
    return f"""# RADIUM bundle: {s['task']} run {s['run_id']}

Written from `runs/{s['task']}/{s['run_id']}/` (at the end of the run, or again by `python -m
pipeline export {s['run_id']}`): method {s['method']}, seed {s['seed']}, {code}.
{ctx.task.description}

## Test metrics (simulation, {s['config']['evaluation']['test_set_size']} test scenarios)

| policy | failure rate [95% CI] | mean cost | 99th pct cost |
| --- | --- | --- | --- |
{metrics_text}

Failure: cost J > {ctx.task.failure_level}. failures.parquet holds the {ctx.scenarios} predicted
failure scenarios of the run (column `is_failure` marks those above J* against the repaired policy).
{_prior_readme(ctx, manifest)}

## Files

`manifest.json` lists every file below with its SHA-256 and size.

| file | meaning |
| --- | --- |
{rows}

## Checking and reading the bundle

In this project: `hardware_export.load_bundle("path/to/bundle")` checks the schema version,
that the manifest lists every file of this bundle's target and holds the config its hash names,
every checksum and every column's type, shape and nulls, and raises BundleError naming a bad
file and field. Without it:
`sha256sum` against manifest.json, and `pyarrow.parquet.read_table("failures.parquet")`; the
array columns are flat fixed-size lists, reshaped with the `shape` in the schema metadata
`radium.arrays` (row-major; units there too).
{section}"""


def _prior_readme(ctx: BundleContext, manifest: dict[str, Any]) -> str:
    sample = manifest.get("prior_sample")
    if not sample:
        return ""
    return (f"\n{PRIOR_SAMPLE_FILE} holds a fixed test set of {ctx.prior_scenarios} i.i.d. prior "
            "scenarios (the hardware sample), with the same columns (cost and `is_failure` against "
            f"the repaired policy, log-density = the prior's log-density). They are drawn as "
            f"`{sample['draw']}` (JAX {manifest['versions'].get('jax', '?')}, default threefry "
            "PRNG): the same for every bundle of the run, and independent of the run's chains "
            "and its test set.\n")


def write_bundle(run_dir: str | Path, out_dir: str | Path = "bundles", *,
                 created: str | None = None) -> Path:
    """Write bundles/<task>/<run_id>/ for the finished run in `run_dir`; returns the bundle path.

    An existing bundle of the same run is replaced (by rename, never half-written)."""
    from envs import make_task

    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise BundleError(f"{summary_path}: no such file (not a finished run folder)")
    summary = json.loads(summary_path.read_text())
    theta, policy_meta = read_policy(run_dir / "policy.parquet")
    failures, failures_meta = read_failure_set(run_dir / "failures.parquet")
    task = make_task(summary["task"])
    target = target_for(task.name)
    thetas = {"repaired": theta, "nominal": nominal_theta(task, summary["config"])}
    n_prior = prior_sample_size(target)
    if n_prior:
        # one compilation for the failure scenarios and the prior sample together
        prior_phis = prior_sample(task, summary["config"]["seed"], n_prior)
        n_fail = failures["phi"].shape[0]
        both = simulate_scenarios(task, thetas, np.concatenate(
            [np.asarray(failures["phi"], np.float32), prior_phis]))
        simulations = {p: {k: v[:n_fail] for k, v in out.items()} for p, out in both.items()}
        prior_sims = {p: {k: v[n_fail:] for k, v in out.items()} for p, out in both.items()}
        ctx = BundleContext(run_dir, summary, task, thetas, failures, simulations,
                            prior_phis, prior_sims)
    else:
        simulations = simulate_scenarios(task, thetas, failures["phi"])
        ctx = BundleContext(run_dir, summary, task, thetas, failures, simulations)

    final = Path(out_dir) / task.name / summary["run_id"]
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".partial", dir=final.parent))
    try:
        shutil.copyfile(run_dir / "policy.parquet", tmp / "policy.parquet")
        provenance = {k[len("radium."):]: v for k, v in failures_meta.items()
                      if k in ("radium.task", "radium.run_id", "radium.method", "radium.seed",
                               "radium.git")}
        write_failure_set(tmp / "failures.parquet", failures["phi"], failures["cost"],
                          failures["logdensity"], task.failure_level, task.phi_blocks,
                          provenance, arrays=_failure_arrays(ctx.simulations, target))
        files = [BundleFile("policy.parquet", "the repaired policy theta (one row; flat and one "
                            "column per named block), copied from the run"),
                 BundleFile("failures.parquet", "one row per predicted failure scenario: phi, cost "
                            "against the repaired policy, log-density, and the simulated outcome of "
                            "the repaired and nominal policies")]
        prior_info = None
        if n_prior:
            draw = (f"task.sample_phi(jax.random.fold_in(jax.random.PRNGKey({summary['config']['seed']}), "
                    f"{PRIOR_SAMPLE_STREAM}), {n_prior})")
            prior_info = {"file": PRIOR_SAMPLE_FILE, "size": n_prior, "draw": draw,
                          "stream": PRIOR_SAMPLE_STREAM}
            logprior = np.asarray(_batched_logprior(task, ctx.prior_phis), np.float32)
            write_failure_set(tmp / PRIOR_SAMPLE_FILE, ctx.prior_phis,
                              ctx.prior_simulations["repaired"]["cost"], logprior,
                              task.failure_level, task.phi_blocks,
                              {**provenance, "sample": "prior", "draw": draw},
                              arrays=_failure_arrays(ctx.prior_simulations, target))
            files.append(BundleFile(PRIOR_SAMPLE_FILE, f"{n_prior} i.i.d. prior scenarios drawn "
                                    "with a fixed key from the run's seed (see README): phi, cost "
                                    "against the repaired policy, prior log-density, and the "
                                    "simulated outcome of the repaired and nominal policies"))
        if target is not None:
            written = target.write_files(ctx, tmp)
            if sorted(f.path for f in written) != sorted(target.files):
                raise BundleError(f"target {target.name!r} wrote {[f.path for f in written]}, but "
                                  f"its `files` declares {list(target.files)}, which load_bundle "
                                  "requires: make them agree")
            files += written
        files.append(BundleFile("README.md", "what this bundle is and how to use it at the lab"))
        manifest = {
            "bundle_schema_version": BUNDLE_SCHEMA_VERSION,
            "kind": "radium.bundle",
            "task": task.name, "target": getattr(target, "name", None),
            "run_id": summary["run_id"], "method": summary["method"], "seed": summary["seed"],
            "config": summary["config"], "config_hash": config_hash(summary["config"]),
            "git": git_revision() or "unknown", "run_git": summary.get("git"),
            "created_utc": created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "failure_level": task.failure_level, "scenarios": ctx.scenarios,
            "prior_scenarios": ctx.prior_scenarios, "prior_sample": prior_info,
            "test_metrics": {"initial": summary.get("initial"), "repaired": summary.get("repaired")},
            "repair_verdict": _verdict(summary),
            "mlflow": summary.get("mlflow"), "versions": versions(),
            "files": [{"path": f.path, "meaning": f.meaning} for f in files],
        }
        (tmp / "README.md").write_text(_readme(ctx, manifest, target))
        manifest["files"] = [_file_entry(tmp, f) for f in files]
        write_json(tmp / MANIFEST, manifest)
        load_bundle(tmp)  # verified before it leaves
        for f in tmp.iterdir():
            f.chmod(0o644)  # temporary files are private; a bundle is for others to read
        tmp.chmod(0o755)
        _replace_dir(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return final


def _batched_logprior(task, phis: np.ndarray) -> np.ndarray:
    import jax

    return np.asarray(jax.vmap(task.phi_logprior)(np.asarray(phis, np.float32)))


def _file_entry(folder: Path, f: BundleFile) -> dict[str, Any]:
    path = folder / f.path
    entry = {"path": f.path, "sha256": sha256(path), "bytes": path.stat().st_size,
             "meaning": f.meaning}
    if f.path.endswith(".npy"):
        a = np.load(path, allow_pickle=False, mmap_mode="r")
        entry.update(shape=list(a.shape), dtype=str(a.dtype))
    return entry


def _replace_dir(tmp: Path, final: Path) -> None:
    """Move the finished folder into place; an older bundle of the same run is renamed away first."""
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old", dir=final.parent))
        os.replace(final, old / final.name)
    os.replace(tmp, final)
    if old is not None:
        shutil.rmtree(old)


def _expected_files(root: Path, manifest: dict[str, Any]) -> tuple[str, ...]:
    """The files a bundle of this manifest's task and target must list: REQUIRED_FILES and the
    target's files; manifest 'target' must be the task's target (None without one)."""
    manifest_path = root / MANIFEST
    task, target = manifest.get("task"), manifest.get("target")
    if not isinstance(task, str) or not task:
        raise BundleError(f"{manifest_path}: 'task' is {task!r}, expected a task name")
    own = target_for(task)
    if target != getattr(own, "name", None):
        known = sorted({target_for(t).name for t in TARGETS})  # every target: only to say so
        if target is not None and target not in known:
            raise BundleError(f"{manifest_path}: 'target' {target!r} is unknown; allowed: "
                              f"{known} or null (a task without a hardware target)")
        raise BundleError(f"{manifest_path}: 'target' is {target!r}, but a {task} bundle's target "
                          f"is {getattr(own, 'name', None)!r}")
    prior = (PRIOR_SAMPLE_FILE,) if prior_sample_size(own) else ()
    return REQUIRED_FILES + prior + (tuple(own.files) if own is not None else ())


def _check_config(root: Path, manifest: dict[str, Any]) -> None:
    """manifest 'config_hash' is config_hash('config'), and 'seed' / 'method' agree with it."""
    manifest_path = root / MANIFEST
    config = manifest.get("config")
    if not isinstance(config, dict):
        raise BundleError(f"{manifest_path}: 'config' must be the run's config object, got "
                          f"{type(config).__name__}")
    actual, stored = config_hash(config), manifest.get("config_hash")
    if stored != actual:
        raise BundleError(f"{manifest_path}: 'config_hash' {stored!r} does not match 'config' "
                          f"(its hash is {actual!r}): config or config_hash was edited")
    for key in ("seed", "method"):
        if key in config and manifest.get(key) != config[key]:
            raise BundleError(f"{manifest_path}: '{key}' is {manifest.get(key)!r}, but "
                              f"config.{key} is {config[key]!r}")


def _checked_files(root: Path, manifest: dict[str, Any]) -> dict[str, Path]:
    manifest_path = root / MANIFEST
    entries = manifest.get("files")
    if not isinstance(entries, list):
        raise BundleError(f"{manifest_path}: 'files' must be a list of file entries")
    expected = _expected_files(root, manifest)
    out = {}
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise BundleError(f"{manifest_path}: files[{i}] is {type(entry).__name__} "
                              f"{entry!r:.60}, expected an object with path, sha256, bytes and "
                              "meaning")
        name = entry.get("path", "")
        rel = PurePosixPath(name) if isinstance(name, str) else None
        if not name or rel is None or rel.is_absolute() or ".." in rel.parts:
            raise BundleError(f"{manifest_path}: files[{i}]: bad file path {name!r}")
        if name in out:
            raise BundleError(f"{manifest_path}: files[{i}]: {name} is listed twice")
        path = root / rel
        if not path.is_file():
            raise BundleError(f"{path}: missing (listed in {MANIFEST})")
        size = path.stat().st_size
        if size != entry.get("bytes"):
            raise BundleError(f"{path}: {size} bytes, {MANIFEST} says {entry.get('bytes')} "
                              "(changed or truncated)")
        if sha256(path) != entry.get("sha256"):
            raise BundleError(f"{path}: SHA-256 does not match {MANIFEST} (the file was changed)")
        out[name] = path
    kind = f"a {manifest.get('target')} bundle" if manifest.get("target") else "a bundle"
    for name in expected:
        if name not in out:
            state = "present but" if (root / name).exists() else "missing and"
            raise BundleError(f"{root / name}: {state} not listed in {MANIFEST} 'files'; {kind} "
                              f"must list all of {list(expected)}")
    return out


def _check_npy(path: Path, entry: Mapping[str, Any]) -> None:
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r")
    except (ValueError, OSError) as err:
        raise BundleError(f"{path}: not a plain .npy array ({err})") from None
    if "shape" in entry and list(a.shape) != list(entry["shape"]):
        raise BundleError(f"{path}: shape {list(a.shape)}, {MANIFEST} says {entry['shape']}")
    if "dtype" in entry and str(a.dtype) != entry["dtype"]:
        raise BundleError(f"{path}: dtype {a.dtype}, {MANIFEST} says {entry['dtype']}")


def _check_onnx(path: Path) -> None:
    import onnx

    try:
        onnx.checker.check_model(onnx.load_model(str(path)), full_check=True)
    except Exception as err:  # onnx raises DecodeError, ValidationError, ...: name the file
        raise BundleError(f"{path}: not a valid ONNX model ({type(err).__name__}: {err})") from None


def load_bundle(path: str | Path) -> Bundle:
    """Read a bundle folder and check it; BundleError names the first bad file.

    The manifest must list every file of a bundle of its task's target (REQUIRED_FILES and the
    target's files), and its config_hash must match its config. Every file the manifest lists must
    be there with its size and SHA-256; Parquet files are checked against their schema metadata
    and .npy files (loaded without pickle) against the shape and dtype in the manifest. Other
    files the manifest does not list (poses brought back from a run, say) are ignored."""
    root = Path(path)
    manifest_path = root / MANIFEST
    if not manifest_path.is_file():
        raise BundleError(f"{manifest_path}: missing (not a bundle folder)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BundleError(f"{manifest_path}: not JSON ({err})") from None
    version = manifest.get("bundle_schema_version") if isinstance(manifest, dict) else None
    if version != BUNDLE_SCHEMA_VERSION:
        raise BundleError(f"{manifest_path}: bundle_schema_version {version!r} is unknown; this "
                          f"reader understands {BUNDLE_SCHEMA_VERSION!r}")
    _check_config(root, manifest)
    files = _checked_files(root, manifest)
    theta, policy_meta = read_policy(files["policy.parquet"])
    failures, failures_meta = read_failure_set(files["failures.parquet"])
    if failures["phi"].shape[0] != manifest.get("scenarios"):
        raise BundleError(f"{files['failures.parquet']}: {failures['phi'].shape[0]} rows, "
                          f"{MANIFEST} says {manifest.get('scenarios')} scenarios")
    prior = None
    if PRIOR_SAMPLE_FILE in files:
        prior, _ = read_failure_set(files[PRIOR_SAMPLE_FILE])
        if prior["phi"].shape[0] != manifest.get("prior_scenarios"):
            raise BundleError(f"{files[PRIOR_SAMPLE_FILE]}: {prior['phi'].shape[0]} rows, "
                              f"{MANIFEST} says {manifest.get('prior_scenarios')} prior scenarios")
        if prior["phi"].shape[1] != failures["phi"].shape[1]:
            raise BundleError(f"{files[PRIOR_SAMPLE_FILE]}: phi has {prior['phi'].shape[1]} "
                              f"entries, failures.parquet's {failures['phi'].shape[1]}")
    for entry in manifest["files"]:
        p = files[entry["path"]]
        if p.suffix == ".npy":
            _check_npy(p, entry)
        elif p.suffix == ".onnx":
            _check_onnx(p)
        elif p.suffix == ".json":
            try:
                json.loads(p.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise BundleError(f"{p}: not JSON ({err})") from None
    return Bundle(root, manifest, theta, policy_meta, failures, failures_meta, files, prior)

