"""The cluster manifests in deploy/ stay in step with the code (Ray version, image, entrypoints)
and are valid objects of their kinds, checked offline:

* the Kubernetes kinds (Deployment, Service, PersistentVolumeClaim) with kubernetes-validate,
  against the JSON schemas of Kubernetes K8S_VERSION that the package bundles, strictly (a field
  the schema does not have is an error);
* the KubeRay kinds (RayCluster, RayJob), whose CRD schemas no PyPI package ships, with jsonschema
  against tests/schemas/kuberay-v1.json: the documented ray.io/v1 spec fields, with the pod
  templates, metadata and head service checked as the Kubernetes types they are.

Neither fetches anything: the tests run with network connections refused. Deliberately broken
copies of the manifests are rejected, so the validation can fail.
"""

from __future__ import annotations

import copy
import functools
import importlib.metadata
import json
import re
import shlex
import socket
from pathlib import Path

import jsonschema
import pytest
import yaml

from pipeline.cli import main

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
KUBERAY_SCHEMA = Path(__file__).resolve().parent / "schemas" / "kuberay-v1.json"
K8S_VERSION = "1.37"  # the newest Kubernetes release whose schemas kubernetes-validate 1.37 bundles
KUBERAY_KINDS = ("RayCluster", "RayJob")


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


@pytest.fixture
def offline(monkeypatch):
    """Network connections refused: a validator that fetched a schema would fail here."""

    def refuse(*args, **kwargs):
        raise OSError("a manifest validation tried to open a network connection")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


@functools.cache
def _kuberay_validator(kind: str) -> jsonschema.Draft202012Validator:
    """tests/schemas/kuberay-v1.json's `kind`, its Kubernetes types resolved from the definitions
    kubernetes-validate bundles (a registry without a retriever: an unknown $ref is an error, never
    a download)."""
    from kubernetes_validate.utils import schema_contents
    from referencing import Registry, Resource

    ours = json.loads(KUBERAY_SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(ours)
    k8s = schema_contents(f"kubernetes-json-schema/v{K8S_VERSION}.0-local-strict/_definitions.json",
                          K8S_VERSION)
    registry = Registry().with_resources(
        [(schema["$id"], Resource.from_contents(schema)) for schema in (ours, k8s)])
    return jsonschema.Draft202012Validator({"$ref": f"{ours['$id']}#/$defs/{kind}"},
                                           registry=registry)


def validate_manifest(doc: dict) -> None:
    """Raise jsonschema.ValidationError (kubernetes_validate's is one) where `doc` is not a valid
    object of its kind; a kind with no schema here raises too."""
    if doc["kind"] in KUBERAY_KINDS:
        _kuberay_validator(doc["kind"]).validate(doc)
    else:
        import kubernetes_validate

        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)


@pytest.mark.parametrize("name,doc", list(_documents()),
                         ids=[f"{name}:{doc['kind']}" for name, doc in _documents()])
def test_manifest_is_a_valid_object_of_its_kind(offline, name, doc):
    validate_manifest(doc)


def _manifest(name: str, kind: str) -> dict:
    (doc,) = [d for n, d in _documents() if n == name and d["kind"] == kind]
    return copy.deepcopy(doc)


def _worker_container(doc):
    return doc["spec"]["workerGroupSpecs"][0]["template"]["spec"]["containers"][0]


# each: a manifest, the kind of its document to break, how, and what the validator then says
BROKEN = [
    pytest.param("mlflow.yaml", "Deployment",
                 lambda d: d["spec"]["template"]["spec"]["containers"][0].update(
                     imagee="radium-pipeline:0.1.0"),
                 "'imagee' was unexpected", id="deployment-misspelt-field"),
    pytest.param("mlflow.yaml", "Service", lambda d: d["spec"]["ports"][0].update(port="5000"),
                 "'5000' is not of type 'integer'", id="service-port-as-text"),
    pytest.param("shared-storage.yaml", "PersistentVolumeClaim",
                 lambda d: d["spec"].update(accessModes="ReadWriteMany"),
                 "'ReadWriteMany' is not of type 'array'", id="pvc-access-modes-not-a-list"),
    pytest.param("raycluster.yaml", "RayCluster",  # `ray start` flags are strings in KubeRay
                 lambda d: d["spec"]["headGroupSpec"]["rayStartParams"].update({"num-cpus": 0}),
                 "0 is not of type 'string'", id="raycluster-start-param-not-text"),
    pytest.param("raycluster.yaml", "RayCluster",
                 lambda d: d["spec"].update(workerGroupSpec=d["spec"].pop("workerGroupSpecs")),
                 "'workerGroupSpec' was unexpected", id="raycluster-misspelt-field"),
    pytest.param("raycluster.yaml", "RayCluster",  # in the pod template: the Kubernetes schema
                 lambda d: _worker_container(d).update(resource=_worker_container(d).pop("resources")),
                 "'resource' was unexpected", id="raycluster-pod-template-misspelt-field"),
    pytest.param("raycluster.yaml", "RayCluster",
                 lambda d: d["spec"]["workerGroupSpecs"][0].pop("groupName"),
                 "'groupName' is a required property", id="raycluster-worker-group-unnamed"),
    pytest.param("rayjob.yaml", "RayJob", lambda d: d["spec"].update(submissionMode="K8sMode"),
                 "'K8sMode' is not one of", id="rayjob-unknown-submission-mode"),
    pytest.param("rayjob-sweep.yaml", "RayJob", lambda d: d["spec"].pop("clusterSelector"),
                 "is not valid under any of the given schemas", id="rayjob-without-a-cluster"),
]


@pytest.mark.parametrize("name,kind,breaks,message", BROKEN)
def test_a_broken_manifest_is_rejected(offline, name, kind, breaks, message):
    doc = _manifest(name, kind)
    validate_manifest(copy.deepcopy(doc))  # as it is, it passes
    breaks(doc)
    with pytest.raises(jsonschema.ValidationError, match=re.escape(message)):
        validate_manifest(doc)
