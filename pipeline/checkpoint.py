"""Per-round checkpoints of a run: everything needed to continue it from its last completed round.

The RADIUM chains carry no state between rounds but their positions (the samplers re-initialise
against each round's target) and every key derives from (seed, population, chain, round), so a
checkpoint is the two populations, their log-densities, the best chain, the metric history and
the config. It is one `.npz` (arrays plus a JSON header, no pickle), replaced atomically after
every round: a reader sees the previous round's checkpoint or this one, never half of one. Its
JSON header also holds the run's resume header (pipeline.resume): a run's parts are its rounds.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hardware_export.atomic import atomic_path, json_default
from hardware_export.provenance import config_hash
from pipeline.resume import HEADER_KEY, RECORD_FILES, RecordHeader, ResumeError

CHECKPOINT_FILE = RECORD_FILES["run"]
SCHEMA_VERSION = 1
# Checkpoint.extra key of a run saved before its initial evaluation: there is no round 0 yet,
# so resuming it starts over from round 0 (same run id, same MLflow run).
BEFORE_ROUND_0 = "before_round_0"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not belong to the run being resumed."""


@dataclass
class Checkpoint:
    """The state of a run after round `round_index` (0: after set-up, before the first round)."""

    round_index: int
    thetas: np.ndarray  # (chains, theta_dim)
    phis: np.ndarray  # (chains, phi_dim)
    theta_logdensity: np.ndarray  # (chains,)
    phi_logdensity: np.ndarray  # (chains,)
    best_chain: int
    initial: dict[str, Any]  # test metrics of the initial policy
    repaired: dict[str, Any]  # latest test metrics of the best policy
    history: list[dict[str, float]]  # one metrics row per completed round
    config: dict[str, Any]  # ExperimentConfig.to_dict()
    run_id: str
    mlflow_run_id: str | None = None
    elapsed_seconds: float = 0.0  # wall time spent on this run so far, over all sessions
    extra: dict[str, Any] = field(default_factory=dict)  # counters such as actor restarts

    _ARRAYS = ("thetas", "phis", "theta_logdensity", "phi_logdensity")

    def header(self) -> dict[str, Any]:
        return {"schema_version": SCHEMA_VERSION, "round_index": self.round_index,
                "best_chain": self.best_chain, "initial": self.initial, "repaired": self.repaired,
                "history": self.history, "config": self.config,
                "config_hash": config_hash(self.config), "run_id": self.run_id,
                "mlflow_run_id": self.mlflow_run_id, "elapsed_seconds": self.elapsed_seconds,
                "extra": self.extra, HEADER_KEY: run_header(self).to_json()}


def run_part_names(rounds: int) -> tuple[str, ...]:
    """A run's parts: "0" (the initial evaluation), then its rounds "1" to str(rounds)."""
    return tuple(str(i) for i in range(rounds + 1))


def run_header(checkpoint: Checkpoint, finished: bool = False) -> RecordHeader:
    """The resume header of the run `checkpoint` is of: the rounds up to its round done (none
    before its initial evaluation); finished once its summary.json is written."""
    before_round_0 = bool(checkpoint.extra.get(BEFORE_ROUND_0, False))
    done = () if before_round_0 else run_part_names(checkpoint.round_index)
    return RecordHeader(kind="run", id=checkpoint.run_id, task=checkpoint.config.get("task"),
                        plan=checkpoint.config, parts_total=int(checkpoint.config["rounds"]) + 1,
                        parts_done=done, status="finished" if finished else "running")


@dataclass(frozen=True)
class RunRecord:
    """A run as resuming sees it (a pipeline.resume.ResumableJob): its folder and checkpoint.

    Why: the checkpoint is not written after the last round, so summary.json says it finished."""

    run_dir: Path
    checkpoint: Checkpoint

    @classmethod
    def load(cls, run_dir: Path) -> RunRecord:
        return cls(Path(run_dir), load_checkpoint(run_dir))

    @property
    def header(self) -> RecordHeader:
        return run_header(self.checkpoint, finished=(self.run_dir / "summary.json").exists())

    def part_names(self) -> tuple[str, ...]:
        return run_part_names(int(self.checkpoint.config["rounds"]))


def save_checkpoint(run_dir: Path, checkpoint: Checkpoint) -> Path:
    """Write run_dir/checkpoint.npz atomically (temporary sibling, then rename)."""
    path = Path(run_dir) / CHECKPOINT_FILE
    header = json.dumps(checkpoint.header(), default=json_default)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, header=np.array(header),
                     **{name: np.asarray(getattr(checkpoint, name), np.float32)
                        for name in Checkpoint._ARRAYS})
    return path


def load_checkpoint(run_dir: Path) -> Checkpoint:
    """Read and check run_dir/checkpoint.npz; CheckpointError names the file and what is wrong
    (missing, not an npz written by save_checkpoint, another schema, edited, of another size)."""
    path = Path(run_dir) / CHECKPOINT_FILE
    if not path.is_file():
        raise CheckpointError(f"no checkpoint {path}: the run never completed its set-up, or the "
                              "folder is not a run folder")
    expected = ("header", *Checkpoint._ARRAYS)
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != b"PK\x03\x04":  # numpy would guess a pickle and suggest loading it unsafely
        raise CheckpointError(f"{path}: not a checkpoint this pipeline wrote, or a damaged one "
                              f"(not an .npz archive); the run cannot be resumed from it")
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with data:
            missing = [name for name in expected if name not in data.files]
            if missing:
                raise ValueError(f"no {', '.join(missing)} in it (it holds "
                                 f"{', '.join(data.files) or 'nothing'})")
            header = json.loads(str(data["header"]))
            arrays = {name: np.array(data[name], np.float32) for name in Checkpoint._ARRAYS}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # JSON: ValueError
        raise CheckpointError(f"{path}: not a checkpoint this pipeline wrote, or a damaged one "
                              f"({type(err).__name__}: {err}); the run cannot be resumed from "
                              f"it") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: its header is {type(header).__name__}, not a JSON object")
    if header.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(f"{path}: schema_version {header.get('schema_version')!r}, this "
                              f"version reads {SCHEMA_VERSION}")
    missing = [key for key in _HEADER_KEYS if key not in header]
    if missing:
        raise CheckpointError(f"{path}: its header has no {', '.join(missing)}")
    if not isinstance(header["config"], dict) or header.get("config_hash") != config_hash(header["config"]):
        raise CheckpointError(f"{path}: the stored config does not match its hash (edited by hand?)")
    chains = header["config"].get("chains")
    for name, value in arrays.items():
        if value.ndim == 0 or value.shape[0] != chains:
            raise CheckpointError(f"{path}: {name} has shape {value.shape}, config.chains={chains}")
    checkpoint = Checkpoint(
        round_index=int(header["round_index"]), best_chain=int(header["best_chain"]),
        initial=header["initial"], repaired=header["repaired"], history=header["history"],
        config=header["config"], run_id=header["run_id"], mlflow_run_id=header.get("mlflow_run_id"),
        elapsed_seconds=float(header.get("elapsed_seconds", 0.0)), extra=header.get("extra", {}),
        **arrays)
    _check_resume_header(path, header, checkpoint)
    return checkpoint


def _check_resume_header(path: Path, header: dict[str, Any], checkpoint: Checkpoint) -> None:
    """CheckpointError unless the stored resume header is the one the checkpoint's fields give
    (a checkpoint written before resume headers existed has none: its fields give it)."""
    if HEADER_KEY not in header:
        return
    try:
        stored = RecordHeader.from_json(header[HEADER_KEY], path)
    except ResumeError as err:
        raise CheckpointError(str(err).removeprefix("resume: ")) from None
    if stored != run_header(checkpoint):
        raise CheckpointError(f"{path}: its resume header ({len(stored.parts_done)} parts done) "
                              f"disagrees with its round {checkpoint.round_index} (edited by hand?)")


# the header fields load_checkpoint needs (the others have defaults)
_HEADER_KEYS = ("round_index", "best_chain", "initial", "repaired", "history", "config",
                "config_hash", "run_id")


def find_run_dir(runs_root: Path, run_id: str, task: str | None = None) -> Path:
    """runs_root/<task>/<run_id>; with no task, the one task folder holding `run_id`."""
    if not run_id or "/" in run_id or run_id.startswith("."):
        raise CheckpointError(f"resume: {run_id!r} is not a run id (the folder name under runs/<task>/)")
    candidates = ([runs_root / task / run_id] if task else
                  sorted(p for p in runs_root.glob(f"*/{run_id}") if p.is_dir()))
    candidates = [p for p in candidates if p.is_dir()]
    if not candidates:
        raise CheckpointError(f"resume: no run {run_id!r} under {runs_root}")
    if len(candidates) > 1:
        raise CheckpointError(f"resume: run id {run_id!r} exists for several tasks: "
                              f"{', '.join(p.parent.name for p in candidates)}; name the task")
    return candidates[0]

