"""The dependency locks agree with pyproject.toml: `make lock` wrote them, with a hash on every
package, the runtime lock without the dev extra's packages, and the image installs only that."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUNTIME_LOCK, DEV_LOCK = ROOT / "requirements.lock", ROOT / "requirements-dev.lock"


def _name(text: str) -> str:
    """A distribution name in its normalised form (PEP 503: ml_dtypes == ml-dtypes == ML.dtypes)."""
    return re.sub(r"[-_.]+", "-", text).lower()


def _pins(requirements: list[str]) -> dict[str, str]:
    """name -> version of pyproject's `name==version` requirements (all of them are pinned)."""
    out = {}
    for req in requirements:
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^;\s]+)", req.strip())
        assert match, f"pyproject.toml: {req!r} is not pinned as name==version"
        out[_name(match[1])] = match[2]
    return out


def _lock(path: Path) -> dict[str, tuple[str, list[str]]]:
    """name -> (version, hashes) of a lock written by `uv pip compile --generate-hashes`."""
    entries: dict[str, tuple[str, list[str]]] = {}
    logical = re.sub(r"\\\n", " ", path.read_text())  # a requirement and its --hash lines
    for line in logical.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==(\S+)((?:\s+--hash=sha256:[0-9a-f]{64})*)", line)
        assert match, f"{path.name}: {line!r} is not `name==version --hash=sha256:...`"
        entries[_name(match[1])] = (match[2], match[3].split())
    return entries


PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
RUNTIME_PINS = _pins(PYPROJECT["dependencies"])
DEV_PINS = _pins(PYPROJECT["optional-dependencies"]["dev"])


@pytest.mark.parametrize("path", [RUNTIME_LOCK, DEV_LOCK], ids=lambda p: p.name)
def test_every_locked_package_has_a_hash_and_the_lock_says_how_to_remake_it(path):
    text = path.read_text()
    assert "make lock" in text.split("\n", 3)[1], f"{path.name}: not written by `make lock`"
    entries = _lock(path)
    assert entries, f"{path.name} locks nothing"
    for name, (version, hashes) in entries.items():
        assert hashes, f"{path.name}: {name}=={version} has no --hash (pip --require-hashes refuses it)"


@pytest.mark.parametrize("pins, path", [(RUNTIME_PINS, RUNTIME_LOCK), (DEV_PINS, DEV_LOCK)],
                         ids=["runtime", "dev"])
def test_every_direct_pin_of_pyproject_is_locked_at_its_version(pins, path):
    locked = _lock(path)
    for name, version in pins.items():
        assert name in locked, f"{path.name} lacks {name} (pyproject pins {version}): run make lock"
        assert locked[name][0] == version, (f"{path.name} locks {name}=={locked[name][0]}, "
                                            f"pyproject.toml pins {version}: run make lock")


def test_ml_dtypes_stays_pinned_at_0_6_0():
    assert RUNTIME_PINS["ml-dtypes"] == "0.6.0" == _lock(RUNTIME_LOCK)["ml-dtypes"][0]


def test_the_runtime_lock_holds_no_dev_package_and_the_dev_lock_the_same_versions():
    runtime, dev = _lock(RUNTIME_LOCK), _lock(DEV_LOCK)
    assert not set(DEV_PINS) & set(runtime), "dev-only packages in requirements.lock"
    for name, (version, _) in runtime.items():  # the dev lock is compiled -c requirements.lock
        assert dev.get(name, (version,))[0] == version, f"{name}: {dev[name][0]} vs {version}"


def test_setup_installs_both_locks_and_the_image_only_the_runtime_one():
    makefile = (ROOT / "Makefile").read_text()
    assert "pip install --quiet --require-hashes -r requirements.lock" in makefile
    assert "pip install --quiet --require-hashes -r requirements-dev.lock" in makefile
    dockerfile = (ROOT / "deploy" / "Dockerfile").read_text()
    installs = [line for line in dockerfile.splitlines() if "pip install" in line and " -r " in line]
    assert installs == ["RUN pip install --no-cache-dir --require-hashes -r requirements.lock"]
