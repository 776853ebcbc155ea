"""Every public builder and constructor of fgraph documents each of its parameters in a numpydoc
Parameters section (records built by the engine, dataclasses, list their fields under Attributes)."""

import dataclasses
import inspect
import re

import pytest

import fgraph as fg

NODE_TYPES = (fg.Equality, fg.Addition, fg.Subtraction, fg.MatMul, fg.Source, fg.Observation, fg.Composite,
              fg.MeasurementBlock, fg.InputBlock, fg.Stack)
CLASSES = NODE_TYPES + (fg.Graph, fg.Chain, fg.Model, fg.ModelPosterior, fg.Factor, fg.Edge, fg.LinearGaussian)


def _public_methods(cls):
    for name, value in inspect.getmembers(cls):
        if name.startswith("_") and name != "__getitem__":
            continue
        func = value.__func__ if isinstance(value, (classmethod, staticmethod)) else value
        if inspect.isfunction(func) or inspect.ismethod(func):
            module = getattr(func, "__module__", "") or ""
            if module.startswith("fgraph"):
                yield f"{cls.__name__}.{name}", func


def _builders():
    """(label, callable, docstring) of every public builder and constructor."""
    for cls in CLASSES:
        yield cls.__name__, cls.__init__, cls.__doc__
    for cls in (fg.Graph, fg.Model, fg.ModelPosterior):
        for label, func in _public_methods(cls):
            yield label, func, func.__doc__
    for name in ("moments", "canonical", "dual", "vague", "point", "to"):
        func = getattr(fg.Gaussian, name)
        yield f"Gaussian.{name}", func, func.__doc__
    yield "Source.vague", fg.Source.vague, fg.Source.vague.__doc__
    yield "Chain.unroll", fg.Chain.unroll, fg.Chain.unroll.__doc__
    for func in (fg.stack, fg.per_step, fg.infer, fg.schedule, fg.run):
        yield func.__name__, func, func.__doc__


def _parameters(func) -> list:
    if func is object.__init__:
        return []
    sig = inspect.signature(func)
    names = []
    for p in sig.parameters.values():
        if p.name in ("self", "cls"):
            continue
        names.append({p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "") + p.name)
    return names


def _documented(doc: str, section: str) -> set:
    """The names listed in a numpydoc section (``a, b : type`` lines at the section's indentation)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    names, inside = set(), False
    for k, line in enumerate(lines):
        if k + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[k + 1].strip()):
            inside = line.strip() == section
            continue
        if inside and line and not line.startswith(" ") and not re.fullmatch(r"-{3,}", line.strip()):
            head = line.split(" : ")[0]
            names.update(n.strip() for n in head.split(","))
    return names


BUILDERS = list(_builders())


@pytest.mark.parametrize("label, func, doc", BUILDERS, ids=[b[0] for b in BUILDERS])
def test_every_parameter_is_in_the_parameters_section(label, func, doc):
    params = _parameters(func)
    if not params:
        return
    cls = CLASSES[[c.__name__ for c in CLASSES].index(label)] if label in [c.__name__ for c in CLASSES] else None
    section = "Attributes" if cls is not None and dataclasses.is_dataclass(cls) else "Parameters"
    listed = _documented(doc, section)
    missing = [p for p in params if p not in listed and p.lstrip("*") not in listed]
    assert not missing, f"{label}: {section} section lacks {missing} (has {sorted(listed)})"


def test_the_check_sees_an_undocumented_parameter():
    def f(a, b):
        """Something.

        Parameters
        ----------
        a : int
        """

    assert _documented(f.__doc__, "Parameters") == {"a"} and _parameters(f) == ["a", "b"]
