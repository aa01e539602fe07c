"""docs/configuration.md, generated from the config dataclasses of pipeline/config.py.

Why: a hand-written reference drifts as soon as a field is added. This module walks the
dataclasses (their fields, types and defaults) and takes each field's description from, in this
order: `field(metadata={"doc": ...})`, a string literal right after the field (an attribute
docstring), or the source comments on the lines directly above the field and at the end of its
line. tests/test_config_reference.py fails while the committed page differs from the output.

    make docs-config                                  # rewrite docs/configuration.md
    python -m pipeline.config_reference --check       # exit 1 if the page is out of date
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import io
import math
import sys
import tokenize
import typing
from pathlib import Path
from typing import Any, Literal

PAGE = Path(__file__).resolve().parent.parent / "docs" / "configuration.md"
REGENERATE = "make docs-config"

INTRO = """\
# Configuration reference

Every setting of a run, with its type, its default and what it does. A run's settings come from
`conf/<task>.yaml` (the paper's hyperparameters for that task; fields it leaves out take the
defaults below), then from `key=value` overrides on the command line:

```bash
make experiment TASK=power14 ARGS="rounds=5 repair.step_size=1e-5 tracking.enabled=false"
python -m pipeline experiment power14 --print-config      # the validated config of that run
python -m pipeline experiment my_task --config my.yaml    # a YAML file instead of conf/<task>.yaml
```

A nested field is named with a dot (`predict.step_size`). An unknown key, a wrong type or an
impossible value stops the run before any work, with a message naming the field. Integers are
accepted where a number is expected; `null` is YAML's None; `inf` is written `.inf` in YAML.
The samplers' symbols (theta, phi, tau, L, K, N) are those of the paper's Algorithm 1 and
Section IV; `docs/theory.md` relates them to the code.

This page is generated from the dataclasses in `pipeline/config.py` (field comments included)
by `{regenerate}`; do not edit it by hand.
"""

# Sentences added after a field's source comment (or standing in for it where there is none),
# by "Class.field"; "Class" gives a section without a docstring its description. Metadata "doc"
# in the source replaces both. tests/test_config_reference.py checks every entry names a field.
FALLBACK_DOCS = {
    "ExperimentConfig.task": "The task to run (`docs/tasks.md`); its settings come from "
                             "`conf/<task>.yaml` unless `--config` names another file.",
    "ExperimentConfig.method": "r1: RADIUM with MALA on both populations; r0: RADIUM with "
                               "random-walk Metropolis-Hastings; gd_a: alternating gradient ascent; "
                               "gd_r: gradient ascent against fixed random counterexamples; l2c: "
                               "REINFORCE (learning to collide); ula: r1 without the Metropolis "
                               "correction.",
    "ExperimentConfig.seed": "Random seed, an integer in [0, 2**32 - 1]: the same seed gives the "
                             "same result on either executor.",
    "ExperimentConfig.executor": "local: both populations in this process, one kernel call per "
                                 "chain on a thread per core; ray: chains held by Ray actors "
                                 "(`docs/cluster.md`). The same result bit for bit.",
    "ExperimentConfig.rounds": "Rounds of the outer loop; each round runs the repair chains, "
                               "then the prediction chains, for steps_per_round steps.",
    "ExperimentConfig.steps_per_round": "Sampler steps per population in one round.",
    "ExperimentConfig.chains": "Chains in each population (policies theta and failures phi).",
    "SamplerConfig.step_size": "The sampler's step size epsilon (MALA: x + epsilon grad + "
                               "sqrt(2 epsilon) noise; gradient ascent: x + epsilon grad).",
    "L2CConfig.perturbation_stddev": "Standard deviation of REINFORCE's Gaussian perturbations.",
    "L2CConfig.baseline_update_rate": "Rate in (0, 1] of REINFORCE's moving-average baseline.",
    "EvaluationConfig": "How the initial and the repaired policy are tested on i.i.d. prior "
                        "samples of phi (the test/... and final/... metrics).",
    "TrackingConfig": "MLflow logging of the run (`docs/dashboard.md`).",
    "TrackingConfig.enabled": "Log the run to MLflow; false writes only the run folder.",
    "OutputConfig": "What a run writes besides MLflow (`docs/getting-started.md`).",
}


# Fields whose allowed values are checked in `validate()` rather than spelled in the type.
def _choices() -> dict[str, tuple[str, ...]]:
    from envs.registry import TASK_NAMES
    from pipeline.config import EXECUTOR_NAMES, METHOD_NAMES

    return {"task": TASK_NAMES, "method": METHOD_NAMES, "executor": EXECUTOR_NAMES}


# ---------------------------------------------------------------- descriptions from the source

@functools.lru_cache(maxsize=None)
def _module_source(module_name: str) -> tuple[str, ast.Module, dict[int, str]]:
    """(source, its AST, line number -> the comment text on that line) of a module."""
    source = inspect.getsource(sys.modules[module_name])
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    return source, ast.parse(source), comments


def _class_node(cls) -> ast.ClassDef | None:
    _, tree, _ = _module_source(cls.__module__)
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name == cls.__name__:
            return node
    return None


def _join(*parts: str) -> str:
    """Sentences one after the other: a part without a final stop gets a colon after it."""
    out = ""
    for part in filter(None, parts):
        out = f"{out}{':' if out and out[-1] not in '.;:!?)' else ''} {part}" if out else part
    return out


def field_docs(cls) -> dict[str, str]:
    """Field name -> its description (metadata "doc", attribute docstring, or comments)."""
    docs: dict[str, str] = {}
    node = _class_node(cls)
    if node is not None:
        source, _, comments = _module_source(cls.__module__)
        lines = source.splitlines()
        body = node.body
        for i, stmt in enumerate(body):
            if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
                continue
            parts: list[str] = []
            above, line = [], stmt.lineno - 1  # comment-only lines directly above the field
            while line >= 1 and lines[line - 1].strip().startswith("#"):
                above.append(comments.get(line, ""))
                line -= 1
            parts.extend(reversed(above))
            parts.extend(comments[n] for n in range(stmt.lineno, stmt.end_lineno + 1)
                         if n in comments)
            following = body[i + 1] if i + 1 < len(body) else None
            if (isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                    and isinstance(following.value.value, str)):
                parts.append(inspect.cleandoc(following.value.value))
            docs[stmt.target.id] = " ".join(p for p in parts if p)
    for f in dataclasses.fields(cls):
        meta = f.metadata.get("doc") or f.metadata.get("help")
        if meta:
            docs[f.name] = str(meta)
        else:
            note = FALLBACK_DOCS.get(f"{cls.__name__}.{f.name}", "")
            docs[f.name] = _join(docs.get(f.name, ""), note)
    return docs


# ---------------------------------------------------------------- types and defaults as text

def _literal(value: Any) -> str:
    """A value as it is written in YAML / on the command line."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_literal(v) for v in value) + "]"
    return repr(value)


def type_text(tp: Any) -> str:
    """`Optional[float]` -> "float or null", `Union[int, Literal["auto"]]` -> 'int or "auto"'."""
    origin = typing.get_origin(tp)
    if tp is type(None):
        return "null"
    if origin is Literal:
        return " or ".join(_literal(v) for v in typing.get_args(tp))
    if origin is typing.Union or (sys.version_info >= (3, 10) and origin is __import__("types").UnionType):
        args = typing.get_args(tp)
        rest = [type_text(a) for a in args if a is not type(None)]
        return " or ".join(rest + (["null"] if type(None) in args else []))
    if origin in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return f"list of {type_text(args[0])}" if args else "list"
    if origin is dict:
        return "mapping"
    if dataclasses.is_dataclass(tp):
        return "section"
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return _literal(f.default)
    if f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
        if dataclasses.is_dataclass(value):
            return "(section)"
        return _literal(value)
    return "required"


def _dataclass_of(tp: Any):
    """The dataclass a field holds (also through Optional[...]), else None."""
    if dataclasses.is_dataclass(tp):
        return tp
    for arg in typing.get_args(tp):
        if isinstance(arg, type) and dataclasses.is_dataclass(arg):
            return arg
    return None


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


def _class_doc(cls) -> str:
    doc = cls.__dict__.get("__doc__") or ""
    # a dataclass without a docstring gets an auto-generated signature: not a description
    if not doc or doc.startswith(cls.__name__ + "("):
        return FALLBACK_DOCS.get(cls.__name__, "")
    return " ".join(inspect.cleandoc(doc).split())


# ---------------------------------------------------------------- the page

def sections(root) -> list[tuple[list[str], type]]:
    """[(dotted prefixes, dataclass)] in field order; a dataclass used by several fields (repair
    and predict share SamplerConfig) is one section listing all of them."""
    found: dict[type, list[str]] = {root: [""]}

    def walk(cls, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            sub = _dataclass_of(hints[f.name])
            if sub is not None:
                path = prefix + f.name
                found.setdefault(sub, [])
                if path not in found[sub]:
                    found[sub].append(path)
                walk(sub, path + ".")

    walk(root, "")
    return [(prefixes, cls) for cls, prefixes in found.items()]


def render_section(prefixes: list[str], cls, choices: dict[str, tuple[str, ...]]) -> str:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    shown = prefixes[0] + "." if prefixes[0] else ""
    if prefixes == [""]:
        title = "Top level"
    else:
        title = " and ".join(f"`{p}`" for p in prefixes)
    out = [f"## {title}", ""]
    doc = _class_doc(cls)
    if doc:
        out += [doc, ""]
    if len(prefixes) > 1:
        out += [f"Each of {', '.join(f'`{p}.*`' for p in prefixes)} has these fields "
                f"(`{cls.__name__}`); the table names them under `{prefixes[0]}.`.", ""]
    out += ["| key | type | default | description |", "|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        sub = _dataclass_of(hints[f.name])
        kind = type_text(hints[f.name])
        desc = docs.get(f.name, "")
        if f.name in choices and not prefixes[0]:
            desc += " One of " + ", ".join(f"`{c}`" for c in choices[f.name])
            desc += " or a task of `$RADIUM_TASK_MODULES`." if f.name == "task" else "."
        if sub is not None:
            desc = (desc + " " if desc else "") + f"The section `{shown}{f.name}` below."
        out.append(f"| `{shown}{f.name}` | {_cell(kind)} | `{_cell(_default(f))}` | {_cell(desc)} |")
    return "\n".join(out) + "\n"


def render(root=None) -> str:
    """The whole Markdown page for the config dataclass `root` (default ExperimentConfig)."""
    if root is None:
        from pipeline.config import ExperimentConfig
        root = ExperimentConfig
    choices = _choices()
    parts = [INTRO.format(regenerate=REGENERATE)]
    parts += [render_section(prefixes, cls, choices) for prefixes, cls in sections(root)]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.config_reference",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(PAGE), help=f"page to write (default {PAGE})")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if the page differs from the generated text")
    args = parser.parse_args(argv)
    text, out = render(), Path(args.out)
    if args.check:
        if not out.exists() or out.read_text() != text:
            print(f"{out} is out of date with pipeline/config.py; run `{REGENERATE}`",
                  file=sys.stderr)
            return 1
        return 0
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
