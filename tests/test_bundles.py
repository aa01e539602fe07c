"""Parquet policy and failure-set files: round trip, schema metadata, and rejection of bad files."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from envs.task import blocks_from_sizes
from hardware_export import BundleError, read_failure_set, read_policy, write_failure_set, write_policy

THETA_BLOCKS = blocks_from_sizes([("gen_p", 2, "p.u.", ""), ("gen_vm", 3, "p.u.", "")])
PHI_BLOCKS = blocks_from_sizes([("line_state", 4, "", "")])


def test_policy_round_trip(tmp_path):
    theta = np.arange(5, dtype=np.float32) / 7
    path = write_policy(tmp_path / "policy.parquet", theta, THETA_BLOCKS, {"task": "toy", "seed": 3})
    back, meta = read_policy(path)
    np.testing.assert_array_equal(back, theta)
    assert meta["radium.task"] == "toy" and meta["radium.seed"] == "3"
    table = pq.read_table(path)
    assert table.schema.field("theta.gen_vm").type == pa.list_(pa.float32(), 3)
    assert not table.schema.field("theta").nullable
    assert not list(tmp_path.glob(".*tmp"))  # no temporary left behind


def test_failure_set_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    phis = rng.normal(size=(6, 4)).astype(np.float32)
    costs = np.array([1, 5, 2, 7, 3, 9], np.float32)
    path = write_failure_set(tmp_path / "f.parquet", phis, costs, -costs, 4.0, PHI_BLOCKS, {"task": "toy"})
    data, meta = read_failure_set(path)
    np.testing.assert_array_equal(data["phi"], phis)
    np.testing.assert_array_equal(data["is_failure"], costs > 4.0)
    assert meta["radium.failure_level"] == "4.0"


def test_rejects_bad_files(tmp_path):
    with pytest.raises(BundleError, match="no such file"):
        read_policy(tmp_path / "missing.parquet")
    garbage = tmp_path / "garbage.parquet"
    garbage.write_bytes(b"not parquet at all")
    with pytest.raises(BundleError, match="not a readable Parquet"):
        read_policy(garbage)
    fs = write_failure_set(tmp_path / "f.parquet", np.zeros((2, 4)), np.zeros(2), np.zeros(2), 1.0,
                           PHI_BLOCKS, {})
    with pytest.raises(BundleError, match="radium.kind is 'failure_set', expected 'policy'"):
        read_policy(fs)
    # a file whose metadata promises a different length
    table = pq.read_table(fs)
    meta = dict(table.schema.metadata)
    meta[b"radium.dim"] = b"5"
    pq.write_table(table.replace_schema_metadata(meta), tmp_path / "lying.parquet")
    with pytest.raises(BundleError, match=r"fixed_size_list<float>\[5\]"):
        read_failure_set(tmp_path / "lying.parquet")


def test_refuses_to_write_nan_and_keeps_old_file(tmp_path):
    path = write_policy(tmp_path / "p.parquet", np.ones(5), THETA_BLOCKS, {})
    with pytest.raises(BundleError, match="non-finite"):
        write_policy(path, np.array([1, np.nan, 0, 0, 0]), THETA_BLOCKS, {})
    np.testing.assert_array_equal(read_policy(path)[0], np.ones(5, np.float32))
    with pytest.raises(BundleError, match=r"shape \(rows, 5\)"):
        write_policy(tmp_path / "q.parquet", np.ones(4), THETA_BLOCKS, {})
    assert not (tmp_path / "q.parquet").exists()
