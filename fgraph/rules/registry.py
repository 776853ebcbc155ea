"""The message-update rule registry.

A rule is a small pure function that computes one outgoing message of a node from inbound messages and the
node's parameters. Rules are registered in a table keyed by **(node type, outgoing interface, inbound
parametrisations)** and looked up by the scheduler, which picks, for each message, a rule whose inputs are
available without inverting a singular matrix (see :func:`fgraph.schedule`).

Naming scheme
    ``<node type>_<outgoing interface>_<inbound forms>`` with the forms in the order of the inputs, e.g.
    ``matmul_in_canonical`` (backward through a matrix from a canonical message), ``addition_out_moments_
    canonical`` or ``equality_mixed``. The output form is part of the rule's declaration.

Inputs
    ``inputs`` names, for each inbound message the rule reads, the interface it arrives on and the form the
    rule wants: ``{"in": "moments"}``. A rule may read the inbound message on its own outgoing interface:
    dual-form rules do, because a dual message is expressed against the forward message on its edge.
    Variadic nodes (equality) use the patterns :class:`AllOthers`, :class:`OneOf` and :class:`DualOf`.

Checks
    ``check(node, statuses)`` returns the *status* of the output message (``"definite"``, ``"singular"``,
    ``"zero"`` or ``"dual"``) from the statuses of the inputs, or None when the rule does not apply (for
    instance a rule that needs an invertible matrix). The scheduler propagates statuses to know which
    conversions are safe: a message can change form only when its matrix is definite.

Adding a rule::

    from fgraph.rules import register

    @register("matmul", "in", inputs={"out": "moments"}, out="moments",
              check=lambda node, st: st[0] if node.ranks["invertible"] else None)
    def matmul_in_moments(node, y):
        ...
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from fgraph.exceptions import RuleNotFoundError

__all__ = [
    "Rule",
    "register",
    "candidates",
    "rules_for",
    "all_rules",
    "AllOthers",
    "OneOf",
    "DualOf",
    "MixedDual",
    "Generic",
    "STATUSES",
    "conversion",
    "missing_rule_error",
]

#: Structural facts about a message's native matrix (covariance or precision).
STATUSES = ("definite", "singular", "zero", "dual")


@dataclass(frozen=True)
class Rule:
    """A registered message-update rule.

    Attributes
    ----------
    name : str
    kind : str
        Node type it applies to.
    interface : str
        Outgoing interface, or ``"*"`` for any interface of a variadic node.
    inputs : tuple of (str, str) or pattern
        Inbound (interface, form) pairs in the order the function takes them, or a pattern object.
    out : str
        Form of the message the rule returns.
    func : callable
        ``func(node, *messages)``; with ``wants_out`` also ``out=<interface>``.
    check : callable
        ``check(node, statuses) -> status or None``.
    priority : float
        Added to the cost of choosing this rule (lower is preferred).
    wants_out : bool
        Whether ``func`` takes the outgoing interface as the keyword ``out``.
    numeric : bool
        A fallback that the scheduler considers only when no rule applies by structure; its ``check`` is
        called as ``check(node, out, messages)`` with the actual inbound messages and computes the result.
    """

    name: str
    kind: str
    interface: str
    inputs: object
    out: str
    func: Callable = field(repr=False, compare=False)
    check: Callable = field(repr=False, compare=False)
    priority: float = 0.0
    wants_out: bool = False
    doc: str = field(default="", repr=False, compare=False)
    numeric: bool = False

    def key(self) -> str:
        """Readable registry key, e.g. ``(matmul, in, out=canonical) -> canonical``."""
        if isinstance(self.inputs, tuple):
            ins = ", ".join(f"{i}={f}" for i, f in self.inputs) or "no inputs"
        else:
            ins = str(self.inputs)
        return f"({self.kind}, {self.interface}, {ins}) -> {self.out}"

    def __call__(self, node, *msgs, out=None):
        if self.wants_out:
            return self.func(node, *msgs, out=out)
        return self.func(node, *msgs)


# --------------------------------------------------------------------------- input patterns
@dataclass(frozen=True)
class AllOthers:
    """Every interface except the outgoing one, all in ``form``."""

    form: str

    def __str__(self):
        return f"all others={self.form}"

    def assign(self, node, out, avail):
        return [(i, self.form) for i in node.interfaces if i != out]


@dataclass(frozen=True)
class OneOf:
    """One of the other interfaces in ``first`` (the rule's first argument), the rest in ``rest``."""

    first: str
    rest: str

    def __str__(self):
        return f"one={self.first}, rest={self.rest}"

    def assign(self, node, out, avail):
        others = [i for i in node.interfaces if i != out]
        rest, first = ({i: _price(avail, i, form) for i in others} for form in (self.rest, self.first))
        bad = [i for i in others if rest[i] is None]
        total = sum(c for c in rest.values() if c is not None)
        best, best_cost = None, None
        for j in others:  # (the costs add over interfaces: O(1) for each choice of the 'first' one)
            if first[j] is None or any(b != j for b in bad):
                continue
            cost = total - (rest[j] or 0) + first[j]
            # among equal costs prefer giving the 'first' slot to a non-definite native message
            tie = 0 if avail[j].status != "definite" else 1
            if best is None or (cost, tie) < best_cost:
                best, best_cost = j, (cost, tie)
        if best is None:
            return None
        return [(best, self.first)] + [(i, self.rest) for i in others if i != best]


@dataclass(frozen=True)
class DualOf:
    """Dual-form equality inputs: the reference on the outgoing interface (moments), one other interface in
    dual form, the rest in ``rest`` form."""

    rest: str = "canonical"

    def __str__(self):
        return f"self=moments (reference), one=dual, rest={self.rest}"

    def assign(self, node, out, avail):
        others = [i for i in node.interfaces if i != out]
        ref = _price(avail, out, "moments")
        if ref is None:
            return None
        rest, dual = ({i: _price(avail, i, form) for i in others} for form in (self.rest, "dual"))
        bad = [i for i in others if rest[i] is None]
        total = sum(c for c in rest.values() if c is not None)
        best, best_cost = None, None
        for j in others:  # (the costs add over interfaces: O(1) for each choice of the dual one)
            if dual[j] is None or any(b != j for b in bad):
                continue
            cost = ref + total - (rest[j] or 0) + dual[j]
            if best is None or cost < best_cost:
                best, best_cost = j, cost
        if best is None:
            return None
        return [(out, "moments"), (best, "dual")] + [(i, self.rest) for i in others if i != best]


@dataclass(frozen=True)
class MixedDual:
    """One other interface in moments, one in dual form, the rest in ``rest`` form."""

    rest: str = "canonical"

    def __str__(self):
        return f"one=moments, one=dual, rest={self.rest}"

    def assign(self, node, out, avail):
        # the cost adds over interfaces: price each interface in each role once, then search the pairs in
        # the order (and with the ties) of trying every full assignment, at O(1) a pair instead of O(k)
        others = [i for i in node.interfaces if i != out]
        rest, mom, dual = ({i: _price(avail, i, form) for i in others} for form in (self.rest, "moments", "dual"))
        bad = [i for i in others if rest[i] is None]
        if len(bad) > 2:
            return None
        total = sum(c for c in rest.values() if c is not None)
        best, best_cost = None, None
        for j in others:
            if mom[j] is None:
                continue
            for k in others:
                if k == j or dual[k] is None or any(b != j and b != k for b in bad):
                    continue
                cost = total - (rest[j] or 0) - (rest[k] or 0) + mom[j] + dual[k]
                if best is None or cost < best_cost:
                    best, best_cost = (j, k), cost
        if best is None:
            return None
        j, k = best
        return [(j, "moments"), (k, "dual")] + [(i, self.rest) for i in others if i not in (j, k)]


@dataclass(frozen=True)
class Generic:
    """Every other interface in whatever form it arrives (no conversions); used by the composite rule."""

    def __str__(self):
        return "all others=any"

    def assign(self, node, out, avail):
        if any(i not in avail for i in node.interfaces if i != out):
            return None
        return [(i, avail[i].form) for i in node.interfaces if i != out]


def conversion(info, form):
    """Cost and resulting status of converting an inbound message ``info`` to ``form``, or None.

    ``info`` has attributes ``form``, ``status`` and ``dual_ok`` (the forward message that a dual form is
    expressed against is available). A conversion is allowed only where it inverts no singular matrix.
    """
    if info.form == form:
        return 0, info.status
    if form == "dual":
        if not info.dual_ok:
            return None
        if info.form == "canonical" or info.status == "definite":
            return 1, "dual"
        return None
    if form == "canonical":
        if info.form == "moments" and info.status == "definite":
            return 1, "definite"
        if info.form == "dual":
            return 2, "singular"  # fails if the backward message has infinite precision somewhere
        return None
    if form == "moments":
        if info.form == "canonical" and info.status == "definite":
            return 1, "definite"
        return None
    return None


def _price(avail, iface, form):
    """Cost of bringing the message on ``iface`` into ``form`` (:func:`conversion`), or None."""
    info = avail.get(iface)
    c = None if info is None else conversion(info, form)
    return None if c is None else c[0]


def _assignment_cost(pairs, avail):
    cost = 0
    for iface, form in pairs:
        info = avail.get(iface)
        if info is None:
            return None
        c = conversion(info, form)
        if c is None:
            return None
        cost += c[0]
    return cost


# --------------------------------------------------------------------------- the table
_TABLE: dict[tuple[str, str], list[Rule]] = {}


def _default_check(node, statuses):
    """Default status propagation: definite if every input is, zero if all are, singular otherwise."""
    if not statuses:
        return "definite"
    if all(s == "definite" for s in statuses):
        return "definite"
    if all(s == "zero" for s in statuses):
        return "zero"
    return "singular"


def register(kind: str, interface: str, inputs, out: str, *, check: Callable | None = None,
             priority: float = 0.0, name: str | None = None, wants_out: bool = False, numeric: bool = False):
    """Decorator that registers a message-update rule.

    Parameters
    ----------
    kind : str
        Node type (``Node.kind``).
    interface : str
        Outgoing interface, or ``"*"`` for any (variadic nodes, composites).
    inputs : dict of str to str, or pattern
        ``{interface: form}`` in the order of the function's message arguments, or a pattern object
        (:class:`AllOthers`, :class:`OneOf`, :class:`DualOf`, :class:`Generic`).
    out : {"moments", "canonical", "dual"}
        Form of the returned message.
    check : callable, optional
        ``check(node, statuses) -> status or None``; default :func:`_default_check`.
    priority : float
        Preference among applicable rules (lower wins); a conversion costs 1.
    name : str, optional
        Defaults to the function's name.
    wants_out : bool
        Pass the outgoing interface to the function as ``out=``.
    numeric : bool
        Register a numeric fallback (see :class:`Rule`).
    """
    if isinstance(inputs, dict):
        inputs = tuple(inputs.items())

    def deco(func):
        rule = Rule(
            name=name or func.__name__,
            kind=kind,
            interface=interface,
            inputs=inputs,
            out=out,
            func=func,
            check=check or _default_check,
            priority=priority,
            wants_out=wants_out,
            doc=(func.__doc__ or "").strip().split("\n")[0],
            numeric=numeric,
        )
        bucket = _TABLE.setdefault((kind, interface), [])
        bucket[:] = [r for r in bucket if r.name != rule.name]
        bucket.append(rule)
        func.rule = rule
        return func

    return deco


def candidates(kind: str, interface: str) -> list[Rule]:
    """Rules for ``(kind, interface)``: those registered for the interface, then the wildcard ones."""
    return list(_TABLE.get((kind, interface), ())) + list(_TABLE.get((kind, "*"), ()))


def rules_for(kind: str) -> list[Rule]:
    """All rules registered for a node type."""
    return [r for (k, _), rules in _TABLE.items() if k == kind for r in rules]


def all_rules() -> list[Rule]:
    """Every registered rule."""
    return [r for rules in _TABLE.values() for r in rules]


def missing_rule_error(node, out: str, edge: str, avail: dict, kind: str | None = None) -> RuleNotFoundError:
    """A :class:`RuleNotFoundError` that names the key, the node and the edge, lists the rules that exist for
    the node type and interface, and prints a stub to register the missing one."""
    kind = kind or node.kind
    forms = ", ".join(f"{i}={a.form} ({a.status})" for i, a in avail.items() if i != out) or "none"
    existing = candidates(kind, out)
    lines = [
        f"no rule computes the message out of node {node.name!r} ({kind}) through interface {out!r} onto edge "
        f"{edge!r} from the inbound messages {{{forms}}} without inverting a singular matrix.",
        f"looked up key ({kind}, {out}, {{{forms}}}).",
    ]
    if existing:
        lines.append(f"rules registered for ({kind}, {out}):")
        lines += [f"  {r.name}: {r.key()}" for r in existing]
    else:
        lines.append(f"no rules are registered for ({kind}, {out}); node types with rules: "
                     f"{sorted({k for k, _ in _TABLE})}")
    ins = ", ".join(f'"{i}": "{a.form}"' for i, a in avail.items() if i != out)
    import keyword

    args = ", ".join(i + "_" if keyword.iskeyword(i) else i for i in avail if i != out)
    lines.append("to add one:")
    lines.append(f'    @fgraph.rules.register("{kind}", "{out}", inputs={{{ins}}}, out="moments")')
    lines.append(f"    def {kind}_{out}_custom(node, {args}):")
    lines.append("        return fgraph.Gaussian.moments(mean, cov, log_scale)")
    return RuleNotFoundError("\n".join(lines))

