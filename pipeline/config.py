"""Typed experiment configuration: YAML in conf/, `key=value` overrides, validation at load.

Every field is declared here with its type and allowed values; an unknown key, a wrong type
or an impossible value raises ConfigError naming the field before any work starts.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

import yaml

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

from radium_core.methods import METHODS

METHOD_NAMES = tuple(METHODS)
# the paper's five methods, what sweeps and studies compare by default (not ula or predict alone)
COMPARED_METHODS = ("r1", "r0", "gd_a", "gd_r", "l2c")
QUENCHING_METHODS = tuple(name for name, m in METHODS.items() if m.quench)
EXECUTOR_NAMES = ("local", "ray")

# A count of at least 1, or "auto" (the executor picks); checked by _coerce.
PositiveIntOrAuto = Union[int, Literal["auto"]]
# true, false or "auto" (the executor decides); checked by _coerce.
BoolOrAuto = Union[bool, Literal["auto"]]
# A positive number, or "auto" (tuned during the run); checked by _coerce.
FloatOrAuto = Union[float, Literal["auto"]]
PRECONDITIONERS = ("none", "block")
THETA_PRIORS = ("auto", "task", "gaussian")


class ConfigError(ValueError):
    """A configuration problem, naming the field and what is allowed."""


@dataclass(frozen=True)
class SamplerConfig:
    """Step settings of one population's chains (repair = theta, predict = phi)."""

    # "auto": adapted by dual averaging toward target_acceptance in the warm-up rounds
    # (adaptation.warmup_rounds), starting from initial_step_size, then held fixed; or a number
    step_size: FloatOrAuto = "auto"
    initial_step_size: float = 1e-3  # where step_size auto starts (ignored for a number)
    # what step_size auto aims at: null = 0.23 for random-walk kernels (r0), else 0.57 (MALA's
    # optimum; ULA and L2C: the probability MALA would accept their move; GD: that of a MALA
    # proposal from the chain's state)
    target_acceptance: Optional[float] = None
    # "block": a fixed diagonal scale per block (a network layer, a named parameter block): the
    # policy's per-layer RMS, or the prior's per-block spread; "none": one scale for all coordinates
    preconditioner: str = "block"
    grad_clip: float = math.inf  # clip the (preconditioned) gradient norm at grad_clip * |noise|
    potential_scale: float = 1.0  # L in -L * elu(...)
    # w in w * log prior + tau * potential (1: the paper). On the vision tasks' block-mean Gaussian
    # prior around theta0 (scale 1), w = 1 / s^2 is the research code's dp_logprior_scale s.
    prior_weight: float = 1.0

    def validate(self, prefix: str) -> None:
        if self.step_size != "auto":
            _positive(f"{prefix}.step_size", self.step_size)
        _positive(f"{prefix}.initial_step_size", self.initial_step_size)
        if self.target_acceptance is not None and not 0.0 < self.target_acceptance < 1.0:
            raise ConfigError(f"{prefix}.target_acceptance must be null (the kernel's) or in (0, 1), "
                              f"got {self.target_acceptance!r}")
        if self.preconditioner not in PRECONDITIONERS:
            raise ConfigError(f"{prefix}.preconditioner must be one of {', '.join(PRECONDITIONERS)}, "
                              f"got {self.preconditioner!r}")
        _positive(f"{prefix}.grad_clip", self.grad_clip, allow_inf=True)
        _positive(f"{prefix}.potential_scale", self.potential_scale)
        _positive(f"{prefix}.prior_weight", self.prior_weight)


@dataclass(frozen=True)
class AdaptationConfig:
    """When step_size auto adapts: the first warmup_rounds rounds; afterwards it is fixed."""

    # rounds of adaptation: "auto" = 30 % of the rounds (at least 1, and at most rounds - 1)
    warmup_rounds: PositiveIntOrAuto = "auto"

    def validate(self, prefix: str) -> None:
        pass

    def rounds_for(self, rounds: int) -> int:
        """The number of warm-up rounds of a run of `rounds` rounds."""
        if self.warmup_rounds == "auto":
            return max(1, min(math.ceil(0.3 * rounds), rounds - 1))
        return min(int(self.warmup_rounds), rounds)


@dataclass(frozen=True)
class ThetaPriorConfig:
    """The repair chains' prior over theta.

    "gaussian": N(theta0, (relative_scale * s_b)^2) per weight, summed over all weights, where s_b
    is the RMS of theta0's layer b, so the hold on a network grows with its size; "task": the
    task's own prior (the research code's block mean of log N(theta - theta0; 0, 1) for networks);
    "auto": gaussian for tasks with a trained policy (theta_center), else the task's.
    """

    kind: str = "auto"
    relative_scale: float = 0.05

    def validate(self, prefix: str) -> None:
        if self.kind not in THETA_PRIORS:
            raise ConfigError(f"{prefix}.kind must be one of {', '.join(THETA_PRIORS)}, got {self.kind!r}")
        _positive(f"{prefix}.relative_scale", self.relative_scale)


@dataclass(frozen=True)
class PolicyConfig:
    """The policy a run starts from (every repair chain), or that method predict attacks.

    Neither set: the task's initial policy (chain 0 of its init_theta draws for method predict).
    """

    from_run: Optional[str] = None  # a finished run's id: its runs/<task>/<run_id>/policy.parquet
    from_bundle: Optional[str] = None  # a bundle folder (checked by load_bundle): its policy.parquet

    def validate(self, prefix: str) -> None:
        if self.from_run is not None and self.from_bundle is not None:
            raise ConfigError(f"{prefix}.from_run and {prefix}.from_bundle name two policies; set one")
        for name in ("from_run", "from_bundle"):
            value = getattr(self, name)
            if value is not None and not str(value).strip():
                raise ConfigError(f"{prefix}.{name} must be null or a non-empty run id / path")


@dataclass(frozen=True)
class L2CConfig:
    """REINFORCE settings of the L2C baseline."""

    perturbation_stddev: float = 0.1
    baseline_update_rate: float = 0.5

    def validate(self, prefix: str) -> None:
        _positive(f"{prefix}.perturbation_stddev", self.perturbation_stddev)
        if not 0.0 < self.baseline_update_rate <= 1.0:
            raise ConfigError(f"{prefix}.baseline_update_rate must be in (0, 1], "
                              f"got {self.baseline_update_rate!r}")


@dataclass(frozen=True)
class EvaluationConfig:
    test_set_size: int = 1000  # i.i.d. prior samples of phi
    test_every: int = 1  # evaluate the current best policy every k rounds (and the last)
    # rollouts per compiled call when a policy is evaluated (0: all in one batch); the vision
    # tasks loop over small batches, as one batch of 1000 rendered rollouts is slow
    batch_size: int = 0
    # threads that evaluate equal shards of failures + test set side by side, one compiled call
    # each (one XLA call keeps about one core busy): 2 on a 2-core laptop for the vision tasks.
    # The shard shape follows from this value, not from the machine, so results do not either.
    workers: int = 1

    def validate(self, prefix: str) -> None:
        _positive(f"{prefix}.test_set_size", self.test_set_size)
        _positive(f"{prefix}.test_every", self.test_every)
        _positive(f"{prefix}.workers", self.workers)
        if self.batch_size < 0:
            raise ConfigError(f"{prefix}.batch_size must be 0 (one batch) or a positive count, "
                              f"got {self.batch_size!r}")


@dataclass(frozen=True)
class TrackingConfig:
    enabled: bool = True
    uri: Optional[str] = None  # default: sqlite:///<project dir>/mlflow.db
    experiment: Optional[str] = None  # default: radium-<task>

    def validate(self, prefix: str) -> None:
        pass


@dataclass(frozen=True)
class OutputConfig:
    runs_dir: str = "runs"  # relative paths are taken from the project dir
    progress: bool = True  # a per-round progress display on the terminal
    # `python -m pipeline experiment` ends by writing the hardware bundle (bundles/<task>/<run_id>/)
    # and logging it to the MLflow run under bundle/; sweeps and library calls never do
    export_bundle: bool = True
    # a vision task's run ends by rendering its worst failure before and after repair
    # (views/*.png, in MLflow too); false skips that (one rollout compile and two rollouts)
    views: bool = True

    def validate(self, prefix: str) -> None:
        if not self.runs_dir:
            raise ConfigError(f"{prefix}.runs_dir must be a non-empty path")


@dataclass(frozen=True)
class RayConfig:
    """Where and how executor=ray runs the chains (ignored by executor=local)."""

    address: Optional[str] = None  # a running cluster; null: $RAY_ADDRESS, else a new local Ray
    # chains per ChainActor (each holds its chains of both populations): n >= 1 (1 = one actor
    # per chain), or "auto": the chains spread over min(chains, cluster CPUs) actors (2 on 2 cores)
    chains_per_actor: PositiveIntOrAuto = "auto"
    # actor failures (process deaths) a run survives: Ray restarts the actor, the coordinator
    # re-seeds it from the last completed round and runs that round again
    max_restarts: int = 3
    # bind actor k of each population to core k after start-up: "auto" = only on a local Ray
    # this run started (a shared node is the scheduler's business). Off by default: whole runs
    # gain nothing where the coordinator's own work needs the same cores (docs/cluster.md)
    pin_cpus: BoolOrAuto = False

    def validate(self, prefix: str) -> None:
        if self.max_restarts < 0:
            raise ConfigError(f"{prefix}.max_restarts must be an integer >= 0, got {self.max_restarts!r}")
        if self.address is not None and not self.address.strip():
            raise ConfigError(f"{prefix}.address must be null or a Ray address such as "
                              f"'ray://host:10001' or 'auto', got {self.address!r}")


@dataclass(frozen=True)
class ExperimentConfig:
    """One RADIUM run: the task, the method, the loop sizes and the per-population samplers."""

    task: str
    method: str = "r1"
    seed: int = 0
    executor: str = "ray"
    rounds: int = 50  # N
    steps_per_round: int = 10  # K
    chains: int = 10  # n per population
    quench_rounds: int = 0  # n_q: last rounds without noise (methods that quench)
    quench_dps_only: bool = True  # quench only the repair chains
    tempering_alpha: Optional[float] = 5.0  # tau_i = 1 - exp(-alpha i / N); null = no tempering
    repair: SamplerConfig = field(default_factory=SamplerConfig)
    predict: SamplerConfig = field(default_factory=SamplerConfig)
    adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)
    theta_prior: ThetaPriorConfig = field(default_factory=ThetaPriorConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    l2c: L2CConfig = field(default_factory=L2CConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    ray: RayConfig = field(default_factory=RayConfig)

    def validate(self) -> "ExperimentConfig":
        from envs.registry import task_names

        if self.task not in task_names():
            raise ConfigError(f"task must be one of {', '.join(task_names())}; got {self.task!r}")
        if self.method not in METHOD_NAMES:
            raise ConfigError(f"method must be one of {', '.join(METHOD_NAMES)}; got {self.method!r}")
        if self.executor not in EXECUTOR_NAMES:
            raise ConfigError(f"executor must be one of {', '.join(EXECUTOR_NAMES)}; "
                              f"got {self.executor!r}")
        check_seed(self.seed)
        for name in ("rounds", "steps_per_round", "chains"):
            _positive(name, getattr(self, name))
        if self.quench_rounds < 0:
            raise ConfigError(f"quench_rounds must be >= 0, got {self.quench_rounds}")
        if self.method in QUENCHING_METHODS and self.quench_rounds > self.rounds:
            raise ConfigError(f"quench_rounds must be between 0 and rounds={self.rounds} for method "
                              f"{self.method} (it quenches), got {self.quench_rounds}; e.g. "
                              f"rounds={self.rounds} quench_rounds={self.rounds // 2}")
        if self.tempering_alpha is not None:
            _positive("tempering_alpha", self.tempering_alpha)
        for name in ("repair", "predict", "adaptation", "theta_prior", "policy", "l2c", "evaluation",
                     "tracking", "output", "ray"):
            getattr(self, name).validate(name)
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def flat_params(self) -> dict[str, Any]:
        """Dotted `section.field` -> value, for MLflow params."""
        out: dict[str, Any] = {}

        def walk(prefix, value):
            if isinstance(value, dict):
                for k, v in value.items():
                    walk(f"{prefix}.{k}" if prefix else k, v)
            else:
                out[prefix] = value

        walk("", self.to_dict())
        return out


def check_seed(seed: int, name: str = "seed") -> int:
    """`seed` if it is an integer in [0, 2**32 - 1], else a ConfigError naming `name`.
    PRNGKey keeps 32 bits, so seed 2**32 would silently be seed 0 again."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= seed < 2**32:
        raise ConfigError(f"{name} must be an integer in [0, 2**32 - 1], got {seed!r}")
    return seed


def _positive(name: str, value, allow_inf: bool = False) -> None:
    """value > 0 and finite (`allow_inf`: inf too, where it means "no limit")."""
    if not (isinstance(value, (int, float)) and value > 0
            and (allow_inf or math.isfinite(value))):
        limit = " (or inf: no limit)" if allow_inf else ", finite"
        raise ConfigError(f"{name} must be > 0{limit}; got {value!r}")


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(path: str, value: Any, tp: Any) -> Any:
    """Check `value` against annotation `tp` (after YAML parsing); ints widen to floats."""
    if tp == PositiveIntOrAuto:
        if value == "auto" or (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            return value
        raise ConfigError(f"{path} must be a positive integer or 'auto', got {value!r}")
    if tp == FloatOrAuto:
        if value == "auto":
            return value
        return _coerce(path, value, float)
    if tp == BoolOrAuto:
        if value == "auto" or isinstance(value, bool):
            return value
        raise ConfigError(f"{path} must be true, false or 'auto', got {value!r}")
    origin = typing.get_origin(tp)
    if origin is typing.Union:  # Optional[X]
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(path, value, args[0])
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{path} must be a mapping with keys "
                              f"{', '.join(f.name for f in dataclasses.fields(tp))}; got {value!r}")
        return _build(tp, value, path + ".")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-5" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{path} must be a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} must be a number, got {value!r}")
        value = float(value)
        if math.isnan(value):
            raise ConfigError(f"{path} must be a number, got NaN")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} must be a string, got {value!r}")
        return value
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{path} must be one of {typing.get_args(tp)}, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported type {_type_name(tp)}")  # pragma: no cover


def _build(cls, data: dict[str, Any], prefix: str = ""):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown config key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(prefix + u for u in unknown)}; allowed keys"
                          f"{' in ' + prefix.rstrip('.') if prefix else ''}: {', '.join(sorted(names))}")
    kwargs = {k: _coerce(prefix + k, v, hints[k]) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as err:  # a required field is missing
        raise ConfigError(f"{prefix or 'config'}: {err}") from None


def parse_override(text: str) -> tuple[str, Any]:
    """`a.b=value` -> ("a.b", yaml-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key=value (e.g. rounds=5)")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as err:
        raise ConfigError(f"override {key}: cannot parse value {raw!r}: {err}") from None
    return key, value


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set data[a][b][c] = value for key "a.b.c", making the sections it needs."""
    parts = key.split(".")
    node = data
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"override {key}: {part} is not a section")
        node = child
    node[parts[-1]] = value


def config_path(task: str) -> Path:
    return CONF_DIR / f"{task}.yaml"


def load_config(task: str, overrides: list[str] | tuple[str, ...] = (),
                path: str | Path | None = None) -> ExperimentConfig:
    """Read conf/<task>.yaml (or `path`), apply `key=value` overrides, type-check and validate."""
    from envs.registry import task_names

    file = Path(path) if path is not None else config_path(task)
    if not file.exists():
        known = sorted(p.stem for p in CONF_DIR.glob("*.yaml"))
        if path is None and task not in task_names():
            raise ConfigError(f"unknown task {task!r}; known tasks: {', '.join(task_names())}")
        raise ConfigError(f"no config file {file}; configs in {CONF_DIR}: {', '.join(known)}")
    try:
        data = yaml.safe_load(file.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{file}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: the top level must be a mapping")
    data.setdefault("task", task)
    if data["task"] != task and path is None:
        raise ConfigError(f"{file}: task is {data['task']!r} but the file is for {task!r}")
    for text in overrides:
        key, value = parse_override(text)
        if key == "task" and value != data["task"] and config_path(str(value)).exists():
            # a task without a conf file of its own (a test task) may borrow this file's settings
            raise ConfigError(f"{text!r}: task {value!r} has its own settings in "
                              f"{config_path(str(value)).name}, and this run would take {file.name}'s; "
                              f"run it by its name (make experiment TASK={value})")
        set_dotted(data, key, value)
    return _build(ExperimentConfig, data).validate()


def config_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    """Rebuild (and re-validate) a config, e.g. from a run's summary.json."""
    return _build(ExperimentConfig, dict(data)).validate()
