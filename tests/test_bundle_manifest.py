"""Hardware bundles: write_bundle / load_bundle round trip, the manifest, and every rejection."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from bundle_helpers import TINY_SEARCH_PRIOR, robotarium_prior_sample, tiny_search_bundle

from hardware_export import BundleError, load_bundle, read_failure_set, read_policy, write_bundle
from hardware_export import bundle as bundle_module
from hardware_export.bundle import BUNDLE_SCHEMA_VERSION, MANIFEST, sha256
from hardware_export.provenance import config_hash
from pipeline.cli import main


@pytest.fixture(scope="module")
def made():
    return tiny_search_bundle()


@pytest.fixture
def copy(made, tmp_path):
    """A private copy of the bundle to corrupt."""
    return shutil.copytree(made[1], tmp_path / made[1].name)


def _rewrite_manifest(folder, edit):
    manifest = json.loads((folder / MANIFEST).read_text())
    edit(manifest)
    (folder / MANIFEST).write_text(json.dumps(manifest))


def _cached_simulations(folder):
    """The bundle's own simulated outcomes, the failure scenarios then the prior sample, as
    simulate_scenarios returns them for write_bundle's one call over both."""
    b = load_bundle(folder)
    sets = [b.failures["arrays"], b.prior["arrays"]]
    return {p: {k.split(".", 1)[1]: np.concatenate([a[k] for a in sets])
                for k in sets[0] if k.startswith(p + ".")} for p in ("repaired", "nominal")}


@pytest.fixture
def cached_export(made, monkeypatch):
    """write_bundle without simulating: the tiny bundle's outcomes and prior sample size."""
    monkeypatch.setattr(bundle_module, "simulate_scenarios", lambda *a: _cached_simulations(made[1]))
    with robotarium_prior_sample(TINY_SEARCH_PRIOR):
        yield


def _refresh_checksum(folder, name):
    """Make the manifest agree with a file changed on purpose, so a deeper check must catch it."""
    def edit(manifest):
        for f in manifest["files"]:
            if f["path"] == name:
                f["sha256"], f["bytes"] = sha256(folder / name), (folder / name).stat().st_size
    _rewrite_manifest(folder, edit)


def test_round_trip_and_manifest(made):
    run_dir, folder, printed = made
    assert f"bundle {folder}" in printed
    b = load_bundle(folder)
    theta, _ = read_policy(run_dir / "policy.parquet")
    failures, _ = read_failure_set(run_dir / "failures.parquet")
    np.testing.assert_array_equal(b.theta, theta)
    np.testing.assert_array_equal(b.failures["phi"], failures["phi"])
    np.testing.assert_array_equal(b.failures["cost"], failures["cost"])
    assert (folder / "policy.parquet").read_bytes() == (run_dir / "policy.parquet").read_bytes()

    m = b.manifest
    summary = json.loads((run_dir / "summary.json").read_text())
    assert m["bundle_schema_version"] == BUNDLE_SCHEMA_VERSION
    assert (m["task"], m["method"], m["seed"], m["run_id"]) == ("search3v5", "r1", 0, run_dir.name)
    assert m["config"] == summary["config"] and m["config_hash"] == config_hash(summary["config"])
    assert m["test_metrics"] == {"initial": summary["initial"], "repaired": summary["repaired"]}
    assert m["repair_verdict"] == summary["repair_verdict"]
    assert m["git"] and m["created_utc"].endswith("+00:00") and m["target"] == "robotarium"
    listed = {f["path"] for f in m["files"]}
    on_disk = {p.name for p in folder.iterdir()} - {MANIFEST}
    assert listed == on_disk >= {"policy.parquet", "failures.parquet", "README.md", "main.py",
                                 "prior_sample.parquet"}
    assert m["prior_scenarios"] == TINY_SEARCH_PRIOR == b.prior["phi"].shape[0]
    assert b.prior["arrays"]["nominal.hider_positions"].shape == (TINY_SEARCH_PRIOR, 101, 5, 2)
    for f in m["files"]:
        assert f["sha256"] == sha256(folder / f["path"]) and f["bytes"] > 0 and f["meaning"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # no partial folder
    readme = (folder / "README.md").read_text()
    assert run_dir.name in readme and m["run_git"] == summary["git"]
    # the lab reads which code made the policy: the run's commit, not only the exporter's
    assert f"the run's code at commit {summary['git']}" in " ".join(readme.split())

    # the simulated outcome per scenario, with shapes and units in the schema metadata
    arrays, n = b.failures["arrays"], m["scenarios"]
    assert arrays["repaired.seeker_positions"].shape == (n, 101, 3, 2)
    assert arrays["nominal.hider_positions"].shape == (n, 101, 5, 2)
    assert arrays["repaired.cost"].shape == (n,)
    np.testing.assert_allclose(arrays["repaired.cost"], b.failures["cost"], atol=1e-5)
    described = {a["name"]: a for a in json.loads(b.failures_metadata["radium.arrays"])}
    assert described["repaired.seeker_positions"]["shape"] == [101, 3, 2]
    assert described["repaired.seeker_positions"]["unit"] == "m"
    field = pq.read_schema(folder / "failures.parquet").field("repaired.hider_positions")
    assert field.type == pa.list_(pa.float32(), 101 * 5 * 2) and not field.nullable


def test_missing_file(copy):
    (copy / "hiders.npy").unlink()
    with pytest.raises(BundleError, match=r"hiders\.npy: missing"):
        load_bundle(copy)
    (copy / MANIFEST).unlink()
    with pytest.raises(BundleError, match=r"manifest\.json: missing"):
        load_bundle(copy)


@pytest.mark.parametrize("name", ["failures.parquet", "README.md", "seekers_repaired.npy"])
def test_flipped_byte(copy, name):
    data = bytearray((copy / name).read_bytes())
    data[len(data) // 2] ^= 0x01
    (copy / name).write_bytes(bytes(data))
    with pytest.raises(BundleError, match=rf"{name}: SHA-256 does not match"):
        load_bundle(copy)


def test_unknown_schema_version(copy):
    _rewrite_manifest(copy, lambda m: m.update(bundle_schema_version="99"))
    with pytest.raises(BundleError, match=r"manifest\.json: bundle_schema_version '99' is unknown"):
        load_bundle(copy)


def test_wrong_column_shape(copy):
    path = copy / "failures.parquet"
    table = pq.read_table(path)
    name = "repaired.seeker_positions"
    i = table.schema.get_field_index(name)
    short = pa.FixedSizeListArray.from_arrays(
        pa.array(np.zeros(table.num_rows * 600, np.float32)), 600)
    field = table.schema.field(i).with_type(short.type)
    pq.write_table(table.set_column(i, field, short), path)
    _refresh_checksum(copy, "failures.parquet")
    with pytest.raises(BundleError, match=rf"failures\.parquet: column {name} must be "
                                          r"fixed_size_list<float>\[606\]"):
        load_bundle(copy)


def test_wrong_npy_shape_and_no_pickle(copy):
    np.save(copy / "hiders.npy", np.zeros((2, 3)))
    _refresh_checksum(copy, "hiders.npy")
    with pytest.raises(BundleError, match=r"hiders\.npy: shape \[2, 3\]"):
        load_bundle(copy)
    np.save(copy / "hiders.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _refresh_checksum(copy, "hiders.npy")
    with pytest.raises(BundleError, match=r"hiders\.npy: not a plain \.npy array"):
        load_bundle(copy)


def test_failed_export_leaves_the_old_bundle(made, tmp_path, monkeypatch, cached_export):
    run_dir, folder, _ = made
    out = tmp_path / "bundles"
    target = out / "search3v5" / run_dir.name
    shutil.copytree(folder, target)
    before = (target / MANIFEST).read_bytes()

    def broken(*_):
        raise RuntimeError("disk full")
    with monkeypatch.context() as patch:
        patch.setattr(bundle_module, "write_json", broken)
        with pytest.raises(RuntimeError, match="disk full"):
            write_bundle(run_dir, out)
    assert (target / MANIFEST).read_bytes() == before
    assert sorted(p.name for p in target.parent.iterdir()) == [run_dir.name]  # nothing partial
    assert write_bundle(run_dir, out, created="2026-01-01T00:00:00+00:00") == target
    assert load_bundle(target).manifest["created_utc"] == "2026-01-01T00:00:00+00:00"
    assert sorted(p.name for p in target.parent.iterdir()) == [run_dir.name]


def test_a_repair_that_made_the_policy_worse_is_flagged_in_the_bundle(made, tmp_path, cached_export):
    """A run whose repaired policy fails more often gets the warning in README.md; a summary of
    before the verdict existed gets one from its metrics."""
    run_dir, folder, _ = made
    old_run = shutil.copytree(run_dir, tmp_path / "runs" / "search3v5" / run_dir.name)
    summary = json.loads((old_run / "summary.json").read_text())
    del summary["repair_verdict"]
    summary["initial"].update(failure_rate=0.1, failure_rate_ci=[0.05, 0.15])
    summary["repaired"].update(failure_rate=0.9, failure_rate_ci=[0.8, 0.95])
    (old_run / "summary.json").write_text(json.dumps(summary))
    target = write_bundle(old_run, tmp_path / "bundles")
    verdict = load_bundle(target).manifest["repair_verdict"]
    assert (verdict["verdict"], verdict["repaired_failure_rate"]) == ("worse", 0.9)
    assert "fails more often than the initial one" in (target / "README.md").read_text()
    assert "fails more often" not in (folder / "README.md").read_text()


def test_export_cli_errors(tmp_path, capsys):
    assert main(["export", "no-such-run", "--runs", str(tmp_path)]) == 2
    assert "no run 'no-such-run'" in capsys.readouterr().err
    (tmp_path / "power14" / "half").mkdir(parents=True)
    assert main(["export", "half", "--runs", str(tmp_path), "--out", str(tmp_path / "b")]) == 2
    assert "summary.json: no such file" in capsys.readouterr().err


def _unlist(folder, name):
    _rewrite_manifest(folder, lambda m: m.update(files=[f for f in m["files"] if f["path"] != name]))


@pytest.mark.parametrize("name", ["seekers_repaired.npy", "main.py", "robotarium.json",
                                  "README.md"])
def test_changed_file_unlisted_from_manifest(copy, name):
    with open(copy / name, "ab") as f:
        f.write(b"\n")  # changed, and its entry taken out of the manifest to hide it
    _unlist(copy, name)
    with pytest.raises(BundleError, match=rf"{name}: present but not listed in manifest\.json "
                                          r"'files'; a robotarium bundle must list all of"):
        load_bundle(copy)
    (copy / name).unlink()
    with pytest.raises(BundleError, match=rf"{name}: missing and not listed in manifest\.json"):
        load_bundle(copy)


def test_every_target_declares_its_files():
    expected = bundle_module._expected_files
    assert expected(bundle_module.Path("b"), {"task": "highway_car", "target": "f1tenth_car"}) == (
        "policy.parquet", "failures.parquet", "README.md", "prior_sample.parquet", "policy.onnx",
        "policy_nominal.onnx", "policy.json", "other_cars.csv", "predicted_outcomes.csv",
        "outcome_rule.json", "ros2_policy_node.py")
    assert expected(bundle_module.Path("b"), {"task": "search3v5", "target": "robotarium"}) == (
        "policy.parquet", "failures.parquet", "README.md", "prior_sample.parquet", "main.py",
        "robotarium.json", "time.npy", "seekers_repaired.npy", "seekers_nominal.npy", "hiders.npy",
        "initial_poses.npy")
    assert expected(bundle_module.Path("b"), {"task": "power14", "target": None}) == (
        "policy.parquet", "failures.parquet", "README.md")


@pytest.mark.parametrize("target, message", [
    (None, r"'target' is None, but a search3v5 bundle's target is 'robotarium'"),
    ("f1tenth_car", r"'target' is 'f1tenth_car', but a search3v5 bundle's target is 'robotarium'"),
    ("turtlebot", r"'target' 'turtlebot' is unknown; allowed: \['f1tenth_car', 'robotarium'\]"),
])
def test_wrong_target(copy, target, message):
    _rewrite_manifest(copy, lambda m: m.update(target=target))
    with pytest.raises(BundleError, match=rf"manifest\.json: {message}"):
        load_bundle(copy)


@pytest.mark.parametrize("edit, message", [
    (lambda m: m["config"].update(seed=m["config"]["seed"] + 1),
     r"'config_hash' '[0-9a-f]{64}' does not match 'config'"),
    (lambda m: m.update(config_hash="0" * 64), r"'config_hash' '0{64}' does not match 'config'"),
    (lambda m: m.update(config="seed=0"), r"'config' must be the run's config object, got str"),
    (lambda m: m.update(seed=m["seed"] + 1), r"'seed' is 1, but config\.seed is 0"),
], ids=["config-edited", "hash-edited", "config-not-object", "seed-edited"])
def test_config_hash_is_recomputed(copy, edit, message):
    _rewrite_manifest(copy, edit)
    with pytest.raises(BundleError, match=rf"manifest\.json: {message}"):
        load_bundle(copy)


@pytest.mark.parametrize("entry, message", [
    ("policy.parquet", r"files\[0\] is str 'policy\.parquet', expected an object with path"),
    ({"path": 7}, r"files\[0\]: bad file path 7"),
])
def test_files_entry_not_an_object(copy, entry, message):
    _rewrite_manifest(copy, lambda m: m["files"].__setitem__(0, entry))
    with pytest.raises(BundleError, match=rf"manifest\.json: {message}"):
        load_bundle(copy)


def test_bad_failures_metadata_in_a_bundle(copy):
    path = copy / "failures.parquet"
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    del meta[b"radium.vector"]
    pq.write_table(table.replace_schema_metadata(meta), path)
    _refresh_checksum(copy, "failures.parquet")
    with pytest.raises(BundleError, match=r"failures\.parquet: schema metadata radium\.vector is "
                                          r"None, expected 'phi'"):
        load_bundle(copy)
