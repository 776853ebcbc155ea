"""A schedule as data: the numbered :class:`ScheduleEntry` records of a :class:`Schedule`, and what the
scheduler knows of an inbound message (:class:`Inbound`). Derived by :func:`fgraph.inference.schedule.schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fgraph.model import display
from fgraph.model.graph import Graph

__all__ = ["Schedule", "ScheduleEntry", "Inbound"]


@dataclass(frozen=True)
class Inbound:
    """What the scheduler knows about an inbound message: its form, status, and whether the forward
    message on its edge (needed to express it in dual form) has been computed."""

    form: str
    status: str
    dual_ok: bool = False


@dataclass(frozen=True)
class ScheduleEntry:
    """One scheduled message: out of ``node`` through ``interface`` onto ``edge``.

    Attributes
    ----------
    index : int
        Position in the schedule (1-based, as printed).
    node, interface, edge : str
    kind : str
        Node type.
    direction : {"forward", "backward"}
        Along the edge's direction or against it.
    rule : str
        Name of the chosen rule.
    inputs : tuple of (str, str)
        The inbound messages the rule reads, as (interface, form).
    conversions : tuple of (str, str, str)
        Inbound messages converted for the rule, as (interface, from form, to form).
    form : str
        Form of the computed message.
    status : str
        Structural status of the computed message.
    """

    index: int
    node: str
    interface: str
    edge: str
    kind: str
    direction: str
    rule: str
    inputs: tuple
    conversions: tuple
    form: str
    status: str

    @property
    def message(self) -> tuple:
        """The message key ``(node, interface)``."""
        return (self.node, self.interface)

    def __str__(self) -> str:
        arrow = "->" if self.direction == "forward" else "<-"
        conv = "".join(f"; {i}: {a}->{b}" for i, a, b in self.conversions)
        return (f"{self.index:>4}  {self.node}.{self.interface} {arrow} {self.edge}  [{self.rule}]  "
                f"{self.form}{conv}")


@dataclass(frozen=True)
class Schedule:
    """An ordered list of messages with the rules and forms chosen for them.

    Attributes
    ----------
    graph : Graph
        The graph the schedule runs on (the flattened graph when composites were expanded).
    source : Graph
        The graph the schedule was derived from.
    entries : tuple of ScheduleEntry
    targets : tuple of str
        Edges whose marginals the schedule provides.
    backward : str
        ``"canonical"`` or ``"dual"``: the preferred form of backward messages.
    boundary : dict of str to Inbound
        Forms of messages given on the open side of half edges.
    reads : tuple of tuple of int, optional
        Per entry, the positions of the entries its rule reads, in the order of its ``inputs`` (-1 for an
        input through an open edge), as the scheduler recorded them; None for a schedule made otherwise.
    """

    graph: Graph
    entries: tuple
    targets: tuple
    backward: str = "canonical"
    boundary: dict = field(default_factory=dict)
    version: int = 0
    rules: tuple = field(default=(), repr=False)
    source: object = field(default=None, repr=False, compare=False)
    source_version: int = 0
    reads: tuple = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self):
        return iter(self.entries)

    def __getitem__(self, i):
        return self.entries[i]

    def messages(self) -> list:
        """The scheduled messages as ``(node, interface)`` keys, in order."""
        return [e.message for e in self.entries]

    def index(self, node: str, interface: str) -> int:
        """0-based position of the message out of ``node.interface``."""
        for k, e in enumerate(self.entries):
            if e.node == node and e.interface == interface:
                return k
        raise KeyError(f"message {node}.{interface} is not in the schedule")

    def consumes(self, k: int) -> list:
        """Positions of the scheduled messages that entry ``k`` (0-based) reads."""
        if self.reads is not None:
            return [j for j in self.reads[k] if j >= 0]
        e = self.entries[k]
        g = self.graph
        pos = {m.message: j for j, m in enumerate(self.entries)}
        out = []
        for iface, _ in e.inputs:
            src = g.other_end(e.node, iface)
            if src is not None and src in pos:
                out.append(pos[src])
        return out

    def to_records(self) -> list[dict]:
        """The entries as plain dictionaries (for tables, JSON, drawing)."""
        return [
            {
                "index": e.index, "node": e.node, "interface": e.interface, "edge": e.edge, "kind": e.kind,
                "direction": e.direction, "rule": e.rule, "inputs": list(e.inputs),
                "conversions": list(e.conversions), "form": e.form, "status": e.status,
            }
            for e in self.entries
        ]

    def __str__(self) -> str:
        head = (f"Schedule for graph {self.graph.name!r}: {len(self.entries)} messages, "
                f"backward messages {self.backward}")
        return "\n".join([head] + [str(e) for e in self.entries])

    def _repr_svg_(self) -> str:
        """Notebook display: the graph with this schedule overlaid (see :mod:`fgraph.view`)."""
        return display.svg(self.graph, self)

    def __repr__(self) -> str:
        return f"<Schedule of {len(self.entries)} messages on graph {self.graph.name!r}>"
