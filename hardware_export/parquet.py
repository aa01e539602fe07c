"""Parquet files for a repaired policy (one row) and a failure set (one row per failure).

Vectors are fixed-size float32 lists, one column per named block plus the flat vector; the
schema metadata records the task, the block layout and provenance so a reader can check every
length. Files are written atomically; readers reject anything that does not match.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hardware_export.atomic import atomic_path

SCHEMA_VERSION = "1"
_KIND_KEY = b"radium.kind"
_ARRAYS_KEY = b"radium.arrays"


class BundleError(ValueError):
    """A bundle file that is missing, malformed or inconsistent with its own metadata."""


@dataclass(frozen=True)
class ArrayColumn:
    """A per-row array of one fixed shape (a trajectory, per-agent outcomes), stored flat.

    values: (rows, *shape); the column is fixed_size_list<float32>[prod(shape)] and the schema
    metadata (radium.arrays) and the field metadata record the shape, unit and meaning."""

    values: np.ndarray
    unit: str = ""
    description: str = ""

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(int(d) for d in np.shape(self.values)[1:])


def _blocks_json(blocks: Sequence[Any]) -> str:
    return json.dumps([{"name": b.name, "start": b.start, "size": b.size, "unit": b.unit,
                        "description": b.description} for b in blocks])


def _vector_column(values: np.ndarray, size: int) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, size)


def _metadata(kind: str, vector: str, blocks, provenance: Mapping[str, Any]) -> dict[bytes, bytes]:
    meta = {_KIND_KEY: kind.encode(), b"radium.schema_version": SCHEMA_VERSION.encode(),
            b"radium.vector": vector.encode(), b"radium.blocks": _blocks_json(blocks).encode(),
            b"radium.dim": str(sum(b.size for b in blocks)).encode()}
    for key, value in provenance.items():
        meta[f"radium.{key}".encode()] = (value if isinstance(value, str)
                                          else json.dumps(value, default=str)).encode()
    return meta


def _table(vector: str, values: np.ndarray, blocks, extra: Mapping[str, pa.Array],
           meta: dict[bytes, bytes], arrays: Mapping[str, ArrayColumn] | None = None) -> pa.Table:
    dim = sum(b.size for b in blocks)
    if values.ndim != 2 or values.shape[1] != dim:
        raise BundleError(f"{vector}: expected shape (rows, {dim}), got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise BundleError(f"{vector}: refusing to write non-finite values")
    columns = dict(extra)
    columns[vector] = _vector_column(values, dim)
    for b in blocks:
        columns[f"{vector}.{b.name}"] = _vector_column(values[:, b.start:b.stop], b.size)
    field_meta: dict[str, dict[bytes, bytes]] = {}
    if arrays:
        described = []
        for name, col in arrays.items():
            data = np.asarray(col.values)
            if name in columns:
                raise BundleError(f"array column {name!r} clashes with a column of the same name")
            if data.ndim < 1 or data.shape[0] != values.shape[0]:
                raise BundleError(f"{name}: expected {values.shape[0]} rows, got shape {data.shape}")
            if not np.all(np.isfinite(data.astype(np.float64))):
                raise BundleError(f"{name}: refusing to write non-finite values")
            size = int(np.prod(col.shape, dtype=np.int64))
            columns[name] = _vector_column(data.reshape(data.shape[0], size), size)
            info = {"name": name, "shape": list(col.shape), "unit": col.unit,
                    "description": col.description, "dtype": str(data.dtype)}
            described.append(info)
            field_meta[name] = {b"radium.shape": json.dumps(info["shape"]).encode(),
                                b"radium.unit": col.unit.encode(),
                                b"radium.dtype": info["dtype"].encode()}
        meta = {**meta, _ARRAYS_KEY: json.dumps(described).encode()}
    table = pa.table(columns)
    fields = [pa.field(f.name, f.type, nullable=False, metadata=field_meta.get(f.name))
              for f in table.schema]
    return table.cast(pa.schema(fields, metadata=meta))


def _write(table: pa.Table, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return path


def write_policy(path: str | Path, theta: np.ndarray, blocks, provenance: Mapping[str, Any]) -> Path:
    """One row: the flat theta and one column per named block."""
    theta = np.asarray(theta, np.float32).reshape(1, -1)
    meta = _metadata("policy", "theta", blocks, provenance)
    return _write(_table("theta", theta, blocks, {}, meta), path)


# a failure's cost is always measured; its log-density is NaN where the method samples no
# failures (gd_r: the failure set is its prior draws), never infinite
_NON_FINITE = {"cost": "non-finite", "logdensity": "infinite"}
_ALLOWED = {"cost": "finite costs",
            "logdensity": "finite log-densities (NaN: the method samples no failures)"}


def write_failure_set(path: str | Path, phis: np.ndarray, costs: np.ndarray,
                      logdensity: np.ndarray, failure_level: float, blocks,
                      provenance: Mapping[str, Any],
                      arrays: Mapping[str, ArrayColumn] | None = None) -> Path:
    """One row per failure: chain, phi (flat and per block), cost J, log-density (NaN where the
    method samples no failures), is_failure, and optional per-row `arrays` (e.g. simulated
    trajectories) with their shapes and units."""
    phis = np.asarray(phis, np.float32)
    n = phis.shape[0]
    costs = np.asarray(costs, np.float32).reshape(n)
    logdensity = np.asarray(logdensity, np.float32).reshape(n)
    for name, column, bad in (("cost", costs, ~np.isfinite(costs)),
                              ("logdensity", logdensity, np.isinf(logdensity))):
        bad = np.flatnonzero(bad)
        if bad.size:
            raise BundleError(f"{name}: refusing to write {bad.size} {_NON_FINITE[name]} values "
                              f"(first: row {bad[0]}, {column[bad[0]]}); expected {_ALLOWED[name]}")
    extra = {"chain": pa.array(np.arange(n, dtype=np.int32)),
             "cost": pa.array(costs), "logdensity": pa.array(logdensity),
             "is_failure": pa.array(costs > failure_level)}
    meta = _metadata("failure_set", "phi", blocks,
                     {"failure_level": float(failure_level), **provenance})
    return _write(_table("phi", phis, blocks, extra, meta, arrays), path)


def _read_arrays(path: Path, table: pa.Table, meta: dict[str, str]) -> dict[str, np.ndarray]:
    """The radium.arrays columns, each checked against its recorded shape: name -> (rows, *shape)."""
    try:
        described = json.loads(meta.get("radium.arrays", "[]"))
    except json.JSONDecodeError as err:
        raise BundleError(f"{path}: radium.arrays metadata is not JSON ({err})") from None
    if not isinstance(described, list):
        raise BundleError(f"{path}: radium.arrays metadata must be a JSON list of "
                          f"{{name, shape, ...}} objects, got {type(described).__name__}")
    out = {}
    for i, info in enumerate(described):
        name = info.get("name") if isinstance(info, dict) else None
        shape = info.get("shape") if isinstance(info, dict) else None
        if not isinstance(name, str) or not name:
            raise BundleError(f"{path}: radium.arrays entry {i} needs 'name' (a column name), "
                              f"got {_short(info)}")
        if not _is_shape(shape):
            raise BundleError(f"{path}: radium.arrays entry {i} ({name}) needs 'shape' (a list of "
                              f"non-negative integers), got {_short(shape)}")
        shape = tuple(shape)
        size = int(np.prod(shape, dtype=np.int64))
        if name not in table.column_names:
            raise BundleError(f"{path}: missing column {name} (listed in radium.arrays)")
        column = _fixed_list_column(path, table, name, size, f" for shape {list(shape)}")
        field_meta = table.schema.field(name).metadata or {}
        raw = field_meta.get(b"radium.shape", b"null")
        try:
            field_shape = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            field_shape = None
        if field_shape != list(shape):
            raise BundleError(f"{path}: column {name}: field shape "
                              f"{field_meta.get(b'radium.shape', b'missing').decode(errors='replace')} "
                              f"disagrees with radium.arrays shape {list(shape)}")
        flat = np.asarray(column.combine_chunks().flatten(), np.float32)
        out[name] = flat.reshape((table.num_rows, *shape))
    return out


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _meta_number(path, meta: dict[str, str], key: str, parse, valid, expected: str):
    """parse(meta[key]), which must satisfy `valid`; else BundleError naming the file and key."""
    raw = meta.get(key)
    try:
        value = parse(raw)
    except (TypeError, ValueError):
        value = None
    if value is None or not valid(value):
        raise BundleError(f"{path}: schema metadata {key} is {raw!r}, expected {expected}")
    return value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_shape(value: Any) -> bool:
    return isinstance(value, list) and all(_is_int(d) and d >= 0 for d in value)


def _fixed_list_column(path, table: pa.Table, name: str, size: int, why: str = "") -> pa.ChunkedArray:
    """table[name], checked: present, no nulls, fixed_size_list of `size` floats (else BundleError)."""
    if name not in table.column_names:
        raise BundleError(f"{path}: missing column {name}{why}")
    column = table.column(name)
    if column.null_count:
        raise BundleError(f"{path}: column {name} has nulls")
    if (not pa.types.is_fixed_size_list(column.type) or column.type.list_size != size
            or not pa.types.is_floating(column.type.value_type)):
        raise BundleError(f"{path}: column {name} must be fixed_size_list<float>[{size}]{why}, "
                          f"got {column.type}")
    if column.combine_chunks().flatten().null_count:
        raise BundleError(f"{path}: column {name} has null values inside its lists")
    return column


# the vector column of each file kind (as the writers name it)
_VECTORS = {"policy": "theta", "failure_set": "phi"}
# the scalar columns of a failure set and the Arrow types write_failure_set gives them
_FAILURE_COLUMNS = {"chain": pa.int32(), "cost": pa.float32(), "logdensity": pa.float32(),
                    "is_failure": pa.bool_()}


def _blocks(path: Path, meta: dict[str, str], vector: str, dim: int) -> list[dict[str, Any]]:
    """radium.blocks, checked: a JSON list of {name, start, size} inside [0, dim)."""
    raw = meta.get("radium.blocks")
    if raw is None:
        raise BundleError(f"{path}: schema metadata radium.blocks is missing; expected a JSON list "
                          f"of {{name, start, size}} blocks of {vector}")
    try:
        blocks = json.loads(raw)
    except json.JSONDecodeError as err:
        raise BundleError(f"{path}: schema metadata radium.blocks is not JSON ({err}); expected a "
                          f"list of {{name, start, size}} blocks of {vector}") from None
    if not isinstance(blocks, list):
        raise BundleError(f"{path}: schema metadata radium.blocks must be a JSON list of "
                          f"{{name, start, size}} blocks, got {_short(blocks)}")
    for i, b in enumerate(blocks):
        ok = (isinstance(b, dict) and isinstance(b.get("name"), str) and b["name"]
              and _is_int(b.get("start")) and _is_int(b.get("size"))
              and b["start"] >= 0 and b["size"] >= 0 and b["start"] + b["size"] <= dim)
        if not ok:
            raise BundleError(f"{path}: radium.blocks entry {i} must be {{name: str, start: int, "
                              f"size: int}} with 0 <= start, start + size <= radium.dim ({dim}), "
                              f"got {_short(b)}")
    return blocks


def _read(path: str | Path, kind: str) -> tuple[pa.Table, dict[str, str], np.ndarray]:
    path = Path(path)
    if not path.exists():
        raise BundleError(f"{path}: no such file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise BundleError(f"{path}: not a readable Parquet file ({err})") from None
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    if meta.get("radium.kind") != kind:
        raise BundleError(f"{path}: radium.kind is {meta.get('radium.kind')!r}, expected {kind!r}")
    if meta.get("radium.schema_version") != SCHEMA_VERSION:
        raise BundleError(f"{path}: radium.schema_version is {meta.get('radium.schema_version')!r}; "
                          f"this reader understands {SCHEMA_VERSION!r}")
    vector = meta.get("radium.vector")
    if vector != _VECTORS[kind]:
        raise BundleError(f"{path}: schema metadata radium.vector is {vector!r}, expected "
                          f"{_VECTORS[kind]!r} for a {kind} file")
    dim = _meta_number(path, meta, "radium.dim", int, lambda d: d >= 1,
                       f"a positive integer (the length of {vector})")
    blocks = _blocks(path, meta, vector, dim)
    column = _fixed_list_column(path, table, vector, dim)
    values = np.asarray(column.combine_chunks().flatten(), np.float32).reshape(-1, dim)
    for block in blocks:
        sub = _fixed_list_column(path, table, f"{vector}.{block['name']}", block["size"],
                                 f" (block {block['name']} of radium.blocks)")
        sub_values = np.asarray(sub.combine_chunks().flatten(), np.float32).reshape(-1, block["size"])
        if not np.array_equal(sub_values, values[:, block["start"]:block["start"] + block["size"]]):
            raise BundleError(f"{path}: block column {vector}.{block['name']} disagrees with {vector}")
    return table, meta, values


def read_policy(path: str | Path) -> tuple[np.ndarray, dict[str, str]]:
    """(theta: (dim,), metadata) from a policy file, after checking it against its schema."""
    _, meta, values = _read(path, "policy")
    if values.shape[0] != 1:
        raise BundleError(f"{path}: a policy file holds one row, found {values.shape[0]}")
    return values[0], meta


def read_failure_set(path: str | Path) -> tuple[dict[str, Any], dict[str, str]]:
    """({'phi': (n, dim), 'cost': (n,), 'logdensity': (n,), 'is_failure': (n,), 'chain': (n,),
    'arrays': {name: (n, *shape)}}, metadata); 'arrays' is empty for a file without any."""
    table, meta, values = _read(path, "failure_set")
    out: dict[str, Any] = {"phi": values}
    for name, expected in _FAILURE_COLUMNS.items():
        if name not in table.column_names:
            raise BundleError(f"{path}: missing column {name}")
        column = table.column(name)
        if column.type != expected:
            raise BundleError(f"{path}: column {name} is {column.type}, expected {expected}")
        if column.null_count:
            raise BundleError(f"{path}: column {name} has {column.null_count} nulls; expected none")
        out[name] = column.to_numpy()
    for name, bad in (("cost", ~np.isfinite(out["cost"])), ("logdensity", np.isinf(out["logdensity"]))):
        bad = np.flatnonzero(bad)
        if bad.size:
            raise BundleError(f"{path}: column {name} has {bad.size} {_NON_FINITE[name]} values "
                              f"(first: row {bad[0]}, {out[name][bad[0]]}); expected {_ALLOWED[name]}")
    level = _meta_number(path, meta, "radium.failure_level", float, np.isfinite,
                         "a finite number (the failure level J*)")
    # write_failure_set: is_failure = cost > failure_level (strict), compared in float32; a row
    # passes if it agrees with that or with the exact float64 comparison (they can differ only
    # for a cost within float32 rounding of the level).
    strict64 = out["cost"].astype(np.float64) > level
    strict32 = out["cost"] > np.float32(level)
    wrong = np.flatnonzero((out["is_failure"] != strict64) & (out["is_failure"] != strict32))
    if wrong.size:
        i = wrong[0]
        raise BundleError(f"{path}: column is_failure disagrees with cost > radium.failure_level "
                          f"({level}) in {wrong.size} rows (first: row {i}, cost "
                          f"{out['cost'][i]}, is_failure {bool(out['is_failure'][i])})")
    out["arrays"] = _read_arrays(Path(path), table, meta)
    return out, meta
