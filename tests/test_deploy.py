"""The cluster manifests in deploy/ stay in step with the code: Ray version, image, entrypoints."""

from __future__ import annotations

import importlib.metadata
import shlex
from pathlib import Path

import pytest
import yaml

from pipeline.cli import main

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"


def _documents():
    for path in sorted((DEPLOY / "kuberay").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            yield path.name, doc


def test_manifests_parse_and_pin_the_installed_ray():
    docs = list(_documents())
    kinds = {doc["kind"] for _, doc in docs}
    assert {"RayCluster", "RayJob", "Deployment", "Service", "PersistentVolumeClaim"} <= kinds
    ray_version = importlib.metadata.version("ray")
    for name, doc in docs:
        if doc["kind"] == "RayCluster":
            assert doc["spec"]["rayVersion"] == ray_version, name
    assert f"rayproject/ray:{ray_version}-py311-cpu" in (DEPLOY / "Dockerfile").read_text()
    images = {c["image"] for _, doc in docs if doc["kind"] in ("RayCluster", "Deployment")
              for c in _containers(doc)}
    assert images == {"radium-pipeline:0.1.0"}


def _containers(doc):
    spec = doc["spec"]
    if doc["kind"] == "Deployment":
        return spec["template"]["spec"]["containers"]
    groups = [spec["headGroupSpec"], *spec["workerGroupSpecs"]]
    return [c for g in groups for c in g["template"]["spec"]["containers"]]


@pytest.mark.parametrize("name", ["rayjob.yaml", "rayjob-sweep.yaml"])
def test_rayjob_entrypoints_are_valid_commands(name, capsys):
    (job,) = yaml.safe_load_all((DEPLOY / "kuberay" / name).read_text())
    assert job["spec"]["clusterSelector"] == {"ray.io/cluster": "radium"}
    argv = shlex.split(job["spec"]["entrypoint"])
    assert argv[:3] == ["python", "-m", "pipeline"]
    if argv[3] == "experiment":
        assert main(argv[3:] + ["--print-config"]) == 0
        assert "executor: ray" in capsys.readouterr().out
    else:  # sweep: the same validation as `make sweep`, without starting it
        from pipeline.sweep import cell_configs, parse_list
        from pipeline.config import METHOD_NAMES

        i = argv.index("--methods")
        methods = parse_list("--methods", argv[i + 1], METHOD_NAMES)
        seeds = parse_list("--seeds", argv[argv.index("--seeds") + 1], kind=int)
        overrides = [a for a in argv[5:] if "=" in a]
        assert len(cell_configs(argv[4], methods, seeds, overrides)) == 20
