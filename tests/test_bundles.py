"""Parquet policy and failure-set files: round trip, schema metadata, and rejection of bad files."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from envs.task import blocks_from_sizes
from hardware_export import (ArrayColumn, BundleError, read_failure_set, read_policy, write_failure_set,
                             write_policy)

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


@pytest.mark.parametrize("column", ["cost", "logdensity"])
def test_refuses_to_write_a_failure_set_with_non_finite_values(tmp_path, column):
    path = _failure_file(tmp_path)
    costs = np.array([1, 5, 2, 4, 3, 9], np.float32)
    values = {"cost": costs.copy(), "logdensity": -costs}
    values[column][2] = np.nan if column == "cost" else np.inf  # NaN log-density: not sampled
    with pytest.raises(BundleError, match=rf"{column}: refusing to write 1 (non-finite|infinite) "
                                          r"values \(first: row 2, (nan|inf)\)"):
        write_failure_set(path, np.zeros((6, 4)), values["cost"], values["logdensity"], 4.0,
                          PHI_BLOCKS, {"task": "toy"})
    np.testing.assert_array_equal(read_failure_set(path)[0]["cost"], costs)  # the old file stays


def _failure_file(tmp_path, costs=(1, 5, 2, 4, 3, 9), arrays=None):
    phis = np.arange(len(costs) * 4, dtype=np.float32).reshape(len(costs), 4)
    costs = np.asarray(costs, np.float32)
    return write_failure_set(tmp_path / "f.parquet", phis, costs, -costs, 4.0, PHI_BLOCKS,
                             {"task": "toy"}, arrays=arrays)


def _rewrite(path, edit):
    """Rewrite a Parquet file with edit(table, metadata) -> table (metadata edited in place)."""
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    table = edit(table, meta)
    pq.write_table(table.replace_schema_metadata(meta), path)


def _set_column(table, name, array):
    return table.set_column(table.schema.get_field_index(name), name, array)


def _drop_meta(key):
    return lambda t, m: (m.pop(key), t)[1]


def _set_meta(key, value):
    return lambda t, m: (m.update({key: value}), t)[1]


_SHORT_BLOCK = pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(18, np.float32)), 3)
_NO_SHAPE = b'[{"name": "outcome", "unit": "m"}]'


@pytest.mark.parametrize("edit, message", [
    (_drop_meta(b"radium.vector"), r"radium\.vector is None, expected 'phi'"),
    (_set_meta(b"radium.blocks", b"{not json"), r"radium\.blocks is not JSON"),
    (_set_meta(b"radium.blocks", b'[{"name": "line_state", "start": 2, "size": 4}]'),
     r"radium\.blocks entry 0 must be .*start \+ size <= radium\.dim \(4\)"),
    (_set_meta(b"radium.dim", b"four"), r"radium\.dim is 'four', expected a positive integer"),
    (lambda t, m: t.drop_columns(["phi.line_state"]), r"missing column phi\.line_state"),
    (lambda t, m: _set_column(t, "phi.line_state", _SHORT_BLOCK),
     r"column phi\.line_state must be fixed_size_list<float>\[4\] \(block line_state"),
    (_set_meta(b"radium.arrays", _NO_SHAPE), r"radium\.arrays entry 0 \(outcome\) needs 'shape'"),
    (_set_meta(b"radium.arrays", b'{"outcome": [2]}'), r"radium\.arrays metadata must be a JSON list"),
], ids=["no-vector", "blocks-not-json", "block-outside", "dim-not-int", "block-dropped",
        "block-size", "array-no-shape", "arrays-not-list"])
def test_bad_metadata_names_file_and_field(tmp_path, edit, message):
    outcome = ArrayColumn(np.ones((6, 2), np.float32), "m", "an outcome")
    path = _failure_file(tmp_path, arrays={"outcome": outcome})
    read_failure_set(path)  # valid before the edit
    _rewrite(path, edit)
    with pytest.raises(BundleError, match=rf"f\.parquet: .*{message}"):
        read_failure_set(path)


def test_scalar_columns_round_trip_at_the_failure_level(tmp_path):
    data, _ = read_failure_set(_failure_file(tmp_path))  # cost 4.0 == J*: not a failure (J > J*)
    assert data["is_failure"].tolist() == [False, True, False, False, False, True]
    assert data["cost"].dtype == np.float32 and data["chain"].dtype == np.int32


@pytest.mark.parametrize("name, array, message", [
    ("cost", pa.array([str(c) for c in (1, 5, 2, 4, 3, 9)]), r"column cost is string, expected float"),
    ("cost", pa.array([1, 5, None, 4, 3, 9], pa.float32()), r"column cost has 1 nulls"),
    ("cost", pa.array([1, 5, np.nan, 4, 3, 9], pa.float32()), r"column cost has 1 non-finite"),
    ("chain", pa.array(np.arange(6)), r"column chain is int64, expected int32"),
    ("logdensity", pa.array([0, 0, None, 0, 0, 0], pa.float32()), r"column logdensity has 1 nulls"),
    ("logdensity", pa.array([0, 0, 0, -np.inf, 0, 0], pa.float32()),
     r"column logdensity has 1 infinite values \(first: row 3, -inf\)"),
    ("is_failure", pa.array([True] * 6), r"column is_failure disagrees with cost > "
                                         r"radium\.failure_level \(4\.0\) in 4 rows \(first: row 0"),
    ("is_failure", pa.array([False, True, False, True, False, True]),  # cost == J* is no failure
     r"column is_failure disagrees .* in 1 rows \(first: row 3, cost 4\.0, is_failure True\)"),
], ids=["cost-strings", "cost-null", "cost-nan", "chain-int64", "logdensity-null",
        "logdensity-inf", "all-failures", "failure-at-level"])
def test_bad_scalar_columns_name_file_and_column(tmp_path, name, array, message):
    path = _failure_file(tmp_path)
    _rewrite(path, lambda t, m: _set_column(t, name, array))
    with pytest.raises(BundleError, match=rf"f\.parquet: {message}"):
        read_failure_set(path)


def test_bad_failure_level_metadata(tmp_path):
    path = _failure_file(tmp_path)
    _rewrite(path, _set_meta(b"radium.failure_level", b"high"))
    with pytest.raises(BundleError, match=r"f\.parquet: schema metadata radium\.failure_level is "
                                          r"'high', expected a finite number"):
        read_failure_set(path)


def test_atomic_writers_of_one_path_never_share_a_temporary_and_a_failure_keeps_the_old_file(
        tmp_path, monkeypatch):
    """theta0 files, PNGs and run files go through envs.atomic.atomic_path: each writer gets its
    own temporary (two `make render` of one task at once), and an error leaves the old file."""
    import threading

    import envs.render.png as png_module
    from envs.atomic import atomic_path
    from envs.render.png import write_png
    from envs.weights import save_theta0

    target, inside = tmp_path / "f.bin", threading.Barrier(2)
    temporaries = []

    def writer(data: bytes):
        with atomic_path(target) as tmp:
            temporaries.append(tmp)
            inside.wait(timeout=10)  # both writers hold their temporary at once
            tmp.write_bytes(data)

    threads = [threading.Thread(target=writer, args=(bytes([i]) * 1000,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(temporaries)) == 2 and target.read_bytes() in (b"\0" * 1000, b"\1" * 1000)
    theta_file = save_theta0(tmp_path / "theta0.npz", np.arange(3.0), {"method": "test"})
    png = write_png(tmp_path / "view.png", np.zeros((2, 2)))
    with pytest.raises(ValueError, match="broke"), atomic_path(theta_file) as tmp:
        tmp.write_bytes(b"half")
        raise ValueError("broke")
    np.testing.assert_array_equal(np.load(theta_file)["theta"], np.arange(3.0))

    def encode_fails(pixels):
        raise MemoryError("no room for the PNG")

    monkeypatch.setattr(png_module, "encode_png", encode_fails)
    with pytest.raises(MemoryError):
        write_png(png, np.ones((2, 2)))
    assert png.read_bytes().startswith(b"\x89PNG")
    assert not list(tmp_path.glob(".*tmp"))  # no temporary left behind
