"""A checkpoint that is damaged or not ours is refused with a CheckpointError naming the file, and
`experiment --resume` turns it into one `error:` line and exit status 2, as for other bad input."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.checkpoint import (CHECKPOINT_FILE, Checkpoint, CheckpointError, load_checkpoint,
                                 save_checkpoint)
from pipeline.cli import main

CHAINS = 3


def _checkpoint() -> Checkpoint:
    return Checkpoint(round_index=2, thetas=np.zeros((CHAINS, 4)), phis=np.ones((CHAINS, 2)),
                      theta_logdensity=np.zeros(CHAINS), phi_logdensity=np.zeros(CHAINS),
                      best_chain=1, initial={}, repaired={}, history=[],
                      config={"task": "power14", "chains": CHAINS, "rounds": 4}, run_id="run-a")


def _truncated(path):
    path.write_bytes(path.read_bytes()[:200])


def _random_bytes(path):
    path.write_bytes(np.random.default_rng(0).bytes(4096))


def _foreign_npz(path):
    with open(path, "wb") as f:
        np.savez(f, weights=np.zeros(3))


def _single_npy(path):
    with open(path, "wb") as f:
        np.save(f, np.zeros(3))


def _header_not_json(path):
    with open(path, "wb") as f:
        np.savez(f, header=np.array("{not json"),
                 **{name: np.zeros(CHAINS, np.float32) for name in Checkpoint._ARRAYS})


CORRUPTIONS = {"truncated": _truncated, "random bytes": _random_bytes,
               "npz without the checkpoint's keys": _foreign_npz, "a single .npy": _single_npy,
               "header not JSON": _header_not_json}


def test_a_saved_checkpoint_loads_back(tmp_path):
    save_checkpoint(tmp_path, _checkpoint())
    loaded = load_checkpoint(tmp_path)
    assert loaded.round_index == 2 and loaded.best_chain == 1 and loaded.thetas.shape == (CHAINS, 4)


@pytest.mark.parametrize("corrupt", CORRUPTIONS.values(), ids=CORRUPTIONS.keys())
def test_a_damaged_or_foreign_checkpoint_is_a_checkpoint_error_naming_the_file(tmp_path, corrupt):
    path = save_checkpoint(tmp_path, _checkpoint())
    corrupt(path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(tmp_path)
    assert str(path) in str(err.value)


def test_a_foreign_npz_says_which_keys_are_missing(tmp_path):
    _foreign_npz(tmp_path / CHECKPOINT_FILE)
    with pytest.raises(CheckpointError, match=r"no header, thetas, .* \(it holds weights\)"):
        load_checkpoint(tmp_path)


def test_a_header_without_its_fields_is_a_checkpoint_error(tmp_path):
    with open(tmp_path / CHECKPOINT_FILE, "wb") as f:
        np.savez(f, header=np.array('{"schema_version": 1}'),
                 **{name: np.zeros(CHAINS, np.float32) for name in Checkpoint._ARRAYS})
    with pytest.raises(CheckpointError, match="its header has no round_index, best_chain"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("corrupt", [_truncated, _random_bytes, _foreign_npz],
                         ids=["truncated", "random bytes", "foreign npz"])
def test_resuming_from_a_corrupt_checkpoint_prints_one_error_line(isolated_project, corrupt, capsys):
    run_dir = isolated_project / "runs" / "power14" / "run-a"
    corrupt(save_checkpoint(run_dir, _checkpoint()))
    assert main(["experiment", "power14", "--resume", "run-a"]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and err.endswith(errors[0] + "\n"), err  # the start-up line before it
    assert str(run_dir / CHECKPOINT_FILE) in errors[0] and "Traceback" not in err
