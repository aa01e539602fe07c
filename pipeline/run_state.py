"""A run's state between rounds: its config, its checkpoint and each population's step sizes.

The coordinator and the round pipeline share this one object, and saving it writes the run's
checkpoint, so what is on disk is always the state of the last completed round.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.checkpoint import BEFORE_ROUND_0, Checkpoint, RunRecord, save_checkpoint
from pipeline.config import ExperimentConfig
from pipeline.runtime import project_dir
from pipeline.tuning import tuning_to_json
from radium_core.methods import Method
from radium_core.rounds import ChainTuning

__all__ = ["BEFORE_ROUND_0", "RunOutcome", "RunState", "run_dir_for", "runs_root"]


def runs_root(config: ExperimentConfig) -> Path:
    """The runs folder (output.runs_dir; a relative path is taken from the project dir)."""
    runs_dir = Path(config.output.runs_dir)
    return runs_dir if runs_dir.is_absolute() else project_dir() / runs_dir


def run_dir_for(config: ExperimentConfig, run_id: str) -> Path:
    return runs_root(config) / config.task / run_id


@dataclass
class RunState:
    """What a run is (config, task, method, folder) and where it stands (checkpoint, step sizes)."""

    config: ExperimentConfig
    task: Any  # envs task
    method: Method
    run_dir: Path
    checkpoint: Checkpoint  # the state after the last completed round
    tunings: dict[str, ChainTuning]  # each population's step sizes after that round
    earlier_seconds: float = 0.0  # wall time of the run's earlier sessions
    session_start: float = field(default_factory=time.perf_counter)

    @property
    def run_id(self) -> str:
        return self.checkpoint.run_id

    @property
    def record(self) -> RunRecord:
        """The run as resuming sees it (its header: the rounds done so far)."""
        return RunRecord(self.run_dir, self.checkpoint)

    @property
    def before_round_0(self) -> bool:
        """Saved before the initial evaluation: nothing of the run is computed yet."""
        return bool(self.checkpoint.extra.get(BEFORE_ROUND_0, False))

    def elapsed_seconds(self) -> float:
        """The run's wall time so far, over all its sessions."""
        return self.earlier_seconds + time.perf_counter() - self.session_start

    def save_before_round_0(self) -> None:
        """Checkpoint the run as started (config, run id, MLflow run) before anything is computed."""
        self.checkpoint.extra[BEFORE_ROUND_0] = True
        self._write(0, restarts=0)

    def save(self, round_index: int, restarts: int) -> None:
        """Checkpoint round `round_index` as complete (0: the initial evaluation)."""
        self.checkpoint.extra.pop(BEFORE_ROUND_0, None)
        self._write(round_index, restarts)

    def _write(self, round_index: int, restarts: int) -> None:
        state = self.checkpoint
        state.round_index = round_index
        state.elapsed_seconds = self.elapsed_seconds()
        state.extra["actor_restarts"] = int(restarts)
        state.extra["tuning"] = {name: tuning_to_json(t) for name, t in self.tunings.items()}
        self.run_dir.mkdir(parents=True, exist_ok=True)
        save_checkpoint(self.run_dir, state)


@dataclass
class RunOutcome:
    """A finished run's results beyond its final checkpoint, for summary.json and MLflow."""

    final_theta: np.ndarray  # (theta_dim,) the best chain's policy
    failure_costs: np.ndarray  # (chains,) the final policy's cost on each predicted failure
    wall_time: float  # the run's wall time over all sessions, without its views
    timing: dict[str, Any]  # set-up, round loop, executor start-up
    step_sizes: dict[str, Any]  # pipeline.tuning.StepSizes.summary of the last round
    git: str  # the code revision the run started with
    resumed_from: int | None = None  # the round a resumed session continued after
    git_resumed: str | None = None  # the code revision a resumed session ran
