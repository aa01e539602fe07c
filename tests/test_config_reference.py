"""docs/configuration.md is generated from pipeline/config.py's dataclasses and must match them."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import textwrap

from pipeline import config_reference
from pipeline.config import ExperimentConfig


def test_committed_page_matches_the_config_dataclasses():
    expected = config_reference.render()
    committed = config_reference.PAGE.read_text() if config_reference.PAGE.exists() else ""
    assert committed == expected, (
        f"{config_reference.PAGE.name} is out of date with the dataclasses in pipeline/config.py "
        f"(a field was added, removed or re-documented); regenerate it with "
        f"`{config_reference.REGENERATE}` (or `python -m pipeline.config_reference`) and commit it")


def test_every_field_is_on_the_page():
    page = config_reference.render()
    for prefixes, cls in config_reference.sections(ExperimentConfig):
        for f in dataclasses.fields(cls):
            key = f"{prefixes[0]}.{f.name}" if prefixes[0] else f.name
            assert f"| `{key}` |" in page


def test_fallback_descriptions_name_existing_fields():
    classes = {cls.__name__: cls for _, cls in config_reference.sections(ExperimentConfig)}
    for key in config_reference.FALLBACK_DOCS:
        name, _, field_name = key.partition(".")
        assert name in classes, key
        if field_name:
            assert field_name in {f.name for f in dataclasses.fields(classes[name])}, key


def test_new_fields_are_picked_up_with_their_comments(tmp_path):
    """A field added the way pipeline/config.py declares fields reaches the page: trailing and
    preceding comments, attribute docstrings, field metadata, unions with "auto", a new section."""
    source = textwrap.dedent('''
        from __future__ import annotations
        from dataclasses import dataclass, field
        from typing import Literal, Optional, Union

        @dataclass(frozen=True)
        class AdaptationConfig:
            """Step-size adaptation."""
            target_acceptance: float = 0.57  # the acceptance rate aimed at
            # rounds over which the step size adapts
            # (then it is frozen)
            rounds: int = 5

        @dataclass(frozen=True)
        class NewSamplerConfig:
            step_size: Union[float, Literal["auto"]] = "auto"  # a number, or "auto"
            preconditioner: Literal["none", "diagonal"] = "none"
            """Scales each coordinate's step."""
            prior: str = field(default="gaussian", metadata={"doc": "the theta prior's family"})
            prior_scale: Optional[float] = None
            adaptation: AdaptationConfig = field(default_factory=AdaptationConfig)

        @dataclass(frozen=True)
        class Root:
            task: str
            repair: NewSamplerConfig = field(default_factory=NewSamplerConfig)
            predict: NewSamplerConfig = field(default_factory=NewSamplerConfig)
        ''')
    path = tmp_path / "new_config.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("new_config_for_test", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        page = config_reference.render(module.Root)
    finally:
        del sys.modules[spec.name]
    assert "## `repair` and `predict`" in page
    assert '| `repair.step_size` | float or "auto" | `"auto"` | a number, or "auto" |' in page
    assert ('| `repair.preconditioner` | "none" or "diagonal" | `"none"` | '
            "Scales each coordinate's step. |") in page
    assert "| `repair.prior` | str | `\"gaussian\"` | the theta prior's family |" in page
    assert "| `repair.prior_scale` | float or null | `null` |" in page
    assert "## `repair.adaptation` and `predict.adaptation`" in page
    assert "Step-size adaptation." in page
    assert "| `repair.adaptation.rounds` | int | `5` | rounds over which the step size adapts " \
           "(then it is frozen) |" in page
    assert "| `task` | str | `required` |" in page


def test_check_names_the_regenerating_command(tmp_path, capsys):
    stale = tmp_path / "configuration.md"
    stale.write_text("# Configuration reference\n")
    assert config_reference.main(["--check", "--out", str(stale)]) == 1
    assert config_reference.REGENERATE in capsys.readouterr().err
    assert config_reference.main(["--out", str(stale)]) == 0
    assert config_reference.main(["--check", "--out", str(stale)]) == 0
