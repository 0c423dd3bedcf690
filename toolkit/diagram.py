"""Block diagrams: wire blocks by port name, check the wiring, flatten into one casadi Function.

::

    d = Diagram("servo", sample_time=1e-3)
    d.add(Step("ref", 0.1), Sum("err", "+-"), Gain("kp", 5.0), PlantBlock("plant", model))
    d.connect("ref.y", "err.u1")
    d.connect("plant.y", "err.u2")
    d.connect("err.y", "kp.u")
    d.connect("kp.y", "plant.u")
    d.check(); print(d.connection_table()); d.render_svg("build/servo.svg")
    flat = d.flatten()   # flat.step(t, x, u, p) -> (x_next, y, signals)

Endpoints are ``"block.port"``, optionally sliced: ``"plant.y[0:2]"``, ``"plant.y[2]"`` (on either
side; an input may be driven piecewise by several sources, each component exactly once).

Semantics of one sample ``t_k -> t_k+1`` (``dt = sample_time``):

1. Every block's outputs at ``t_k`` are evaluated in dependency order (per port: an output waits
   only for the inputs it depends on directly, so a loop is algebraic only if it runs through
   direct feedthrough at every block). Continuous blocks' outputs come from ``x_k`` (and, if they
   declare feedthrough, from their inputs at ``t_k``).
2. Every sampled block's ``update`` runs on those signals (so it sees this sample's outputs).
3. Continuous states are integrated over ``[t_k, t_k+1]`` by the fixed-step integrator (``"rk4"``
   or ``"euler"``, ``substeps`` steps of ``dt/substeps``). Inputs of continuous-time blocks that
   come from sampled blocks or external inputs are held at their ``t_k`` value (zero-order hold);
   inputs that come from other continuous-time blocks are re-evaluated at every integrator stage,
   so a chain of continuous blocks is integrated as one ODE.

``flatten()`` returns a :class:`FlatDiagram`: the step Function, the named layouts of its state
``x``, external inputs ``u``, parameters ``p``, external outputs ``y`` and recorded ``signals``,
and the initial state ``x0`` and default parameters ``p0``.

A closed diagram (no Outports) names the signals a run of it records with
``d.record("pose", "plant.Z")``: they are ``flat.recorded`` and become the outputs of its FMU,
with the names, units and descriptions of the ports they come from.

The step is one SX Function (every block's expressions substituted into it), unless a block is
*called* (``Block.called()``: linear algebra on wide vectors): then it is an MX Function holding
those blocks' MX Functions between SX stages that hold the rest (:mod:`toolkit.diagram_calls`).
"""

from __future__ import annotations

import bisect
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from toolkit.blocks.base import Block, BlockExpressions, Context
from toolkit.blocks.library import Constant, Inport, Outport, RateTransition
from toolkit.blocks.plant import PlantBlock
from toolkit.diagram_render import write_svg
from toolkit.errors import DiagramError
from toolkit.graph import depth_first, longest_paths, on_path
from toolkit.layout import AxisSizes, Layout, Slot, signal_info
from toolkit.layout import build_layout as _layout
from toolkit.names import check_prefix_name, did_you_mean
from toolkit.result import SignalInfo

INTEGRATORS = ("rk4", "euler")
#: The state holding an output of a slower block between its sample instants:
#: ``block.output`` + this.
HELD_SUFFIX = "_held"

#: Names a diagram may not take: its step becomes a C function of that name, linked next to the
#: C library, the maths library and CasADi's runtime (the last line: names CasADi refuses for a
#: Function).
C_RESERVED = frozenset("""
    auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while main
    abs acos acosh asin asinh atan atan2 atanh cbrt ceil copysign cos cosh erf erfc exp exp2
    expm1 fabs fdim floor fma fmax fmin fmod frexp hypot ldexp lgamma log log10 log1p log2
    logb lround modf nan pow remainder rint round scalbn sin sinh sqrt tan tanh tgamma trunc
    isfinite isinf isnan signbit calloc malloc realloc free memcpy memmove memset strlen printf
    fprintf sprintf snprintf exit abort
    jac hess null
""".split())

_ENDPOINT = re.compile(
    r"^\s*([A-Za-z][A-Za-z0-9_]*)\.([A-Za-z][A-Za-z0-9_]*)\s*"
    r"(?:\[\s*(\d+)\s*(?:(:)\s*(\d+)\s*)?\])?\s*$")


# ------------------------------------------------------------------------------------ wiring
@dataclass(frozen=True)
class Endpoint:
    """One side of a connection: components ``start:stop`` of ``block.port``."""

    block: str
    port: str
    start: int
    stop: int
    sliced: bool = False

    @property
    def width(self) -> int:
        return self.stop - self.start

    @property
    def port_name(self) -> str:
        return f"{self.block}.{self.port}"

    def __str__(self) -> str:
        if not self.sliced:
            return self.port_name
        if self.width == 1:
            return f"{self.port_name}[{self.start}]"
        return f"{self.port_name}[{self.start}:{self.stop}]"


@dataclass(frozen=True)
class Connection:
    """A wire from an output endpoint to an input endpoint."""

    src: Endpoint
    dst: Endpoint

    def __str__(self) -> str:
        return f"{self.src} -> {self.dst}"


# ----------------------------------------------------------------------------------- flat
@dataclass(frozen=True, eq=False)
class ContinuousPart:
    """A diagram split for a variable-step run: ``functions`` by the roles of the ``hybrid``
    loop driver (SAMPLE: the sample instant; ODE, JAC: the continuous states between instants
    with the held values ``v``; EVT, RESET: their events), the indices of the continuous
    states in the diagram's state (``continuous``) and the size of ``v``."""

    functions: Mapping[str, ca.Function]
    continuous: np.ndarray
    n_held: int
    #: the events of the PlantBlocks' models (``plant.bounce``), their directions (-1, 0, 1)
    #: and whether each ends the run
    events: tuple[str, ...] = ()
    directions: tuple[int, ...] = ()
    terminate: tuple[bool, ...] = ()


@dataclass(frozen=True, eq=False)
class FlatDiagram(AxisSizes):
    """A flattened diagram: one pure step Function plus the names of everything in it.

    ``step(t, x, u, p) -> (x_next, y, signals)``: time ``t`` [s], states ``x`` at ``t``, external
    inputs ``u`` (held over the sample), parameters ``p``; ``signals`` are every block output at
    ``t``. The argument order is the toolkit's one for all dynamics (that of the Model Functions
    and of the FMU runtime).
    """

    name: str
    sample_time: float
    integrator: str
    substeps: int
    step: ca.Function
    states: Layout
    params: Layout
    inputs: Layout
    outputs: Layout
    signals: Layout
    x0: np.ndarray
    p0: np.ndarray
    u0: np.ndarray
    outport_sources: Mapping[str, tuple[tuple[int, int], ...]]
    description: str = ""
    cache: dict = field(default_factory=dict, repr=False)
    #: Recorded signals ``{name: "block.port"}`` declared with :meth:`Diagram.record`.
    recorded: Mapping[str, str] = field(default_factory=dict)
    code_name: str = ""  # the step's name in generated C ("": the diagram's name)
    #: Builds the :class:`ContinuousPart` a variable-step run needs (None: the diagram calls
    #: MX blocks, which only the fixed-step loop runs).
    continuous_part: Callable[[], "ContinuousPart"] | None = field(default=None, repr=False)
    #: ``block -> sample time [s]`` of the blocks slower than ``sample_time`` (multi-rate).
    rates: Mapping[str, float] = field(default_factory=dict)

    @property
    def c_name(self) -> str:
        """The name of the step (and its library) in generated C."""
        return self.code_name or self.name

    @property
    def n_params(self) -> int:
        return self.params.size

    @property
    def n_signals(self) -> int:
        return self.signals.size

    def initial_state(self, values=None) -> np.ndarray:
        """``x0`` with overrides: a full vector, or ``{"block.state[.label|[i]]": value}``."""
        return self.states.vector(self.x0, values)

    def parameter_vector(self, values=None) -> np.ndarray:
        """``p0`` with overrides: a full vector, or ``{"block.param": value}``."""
        return self.params.vector(self.p0, values)

    def input_vector(self, values=None) -> np.ndarray:
        """``u0`` (the Inport defaults) with overrides, like :meth:`parameter_vector`."""
        return self.inputs.vector(self.u0, values)

    def evaluate(self, t: float, x, u=None, p=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step from time ``t`` [s] and state ``x`` by symbolic evaluation.

        ``u`` and ``p`` default to the Inport defaults ``u0`` and the parameters ``p0``. Returns
        ``(x_next, y, signals)`` as 1-D arrays.
        """
        u = self.u0 if u is None else u
        p = self.p0 if p is None else p
        res = self.step(float(t), np.asarray(x, float), np.asarray(u, float), np.asarray(p, float))
        return tuple(np.asarray(r, dtype=float).ravel() for r in res)

    def signal_columns(self, ref: str) -> tuple[np.ndarray, SignalInfo]:
        """Columns of the signals vector and the :class:`SignalInfo` that ``ref`` names.

        ``ref`` is ``"block.port"`` (optionally ``[a:b]``, ``[i]`` or ``.label``) or the name of an
        Outport (whose value is the signal wired to it).
        """
        if ref in self.outport_sources:
            cols = np.concatenate([np.arange(a, b) for a, b in self.outport_sources[ref]])
            return cols, self.outputs[ref].info()
        slot, a, b = self.signals.locate(ref)
        return np.arange(a, b), signal_info(ref, slot.labels, slot.units, slot.description,
                                            a - slot.start, b - slot.start)

    def summary(self) -> str:
        """A short text of the layouts (sizes and names)."""
        shape = (f"{self.step.n_instructions()} instructions"
                 if not isinstance(self.step, _RefusingStep) else "events: variable-step only")
        lines = [f"flat diagram {self.name}: dt = {self.sample_time:g} s, {self.integrator} x "
                 f"{self.substeps}, {shape}"]
        if self.rates:
            lines.append("  rates: " + ", ".join(f"{b} every {t:g} s"
                                                 for b, t in self.rates.items()))
        for layout in (self.states, self.inputs, self.params, self.outputs, self.signals):
            lines.append(f"  {layout.what}s ({layout.size}): "
                         + (", ".join(f"{s.name}[{s.width}]" for s in layout) or "-"))
        return "\n".join(lines)


# ----------------------------------------------------------------------------------- diagram
class Diagram:
    """A block diagram sampled every ``sample_time`` seconds; see the module docstring.

    ``integrator`` (``"rk4"`` or ``"euler"``) and ``substeps`` set how continuous states are
    integrated over one sample. ``code_name`` names the step in generated C (default: ``name``):
    diagrams that differ only in parameter and initial-state values and share a code name
    generate the same C, so they share one compiled library.
    """

    def __init__(self, name: str, sample_time: float, *, integrator: str = "rk4",
                 substeps: int = 1, description: str = "", code_name: str | None = None):
        for what, text in (("diagram", name), ("diagram code", code_name)):
            if text is None:
                continue
            check_prefix_name(text, what, DiagramError)
            if text in C_RESERVED or text.startswith("casadi_"):
                raise DiagramError(f"{what} name {text!r} clashes with a C library or CasADi name "
                                   f"in the generated code; choose another, e.g. '{text}_loop'")
        if not isinstance(sample_time, (int, float)) or not math.isfinite(sample_time) \
                or sample_time <= 0:
            raise DiagramError(f"diagram {name!r}: sample_time must be a positive number of "
                               f"seconds, got {sample_time!r}")
        if integrator not in INTEGRATORS:
            raise DiagramError(f"diagram {name!r}: unknown integrator {integrator!r}; choose one "
                               f"of {', '.join(INTEGRATORS)}"
                               + did_you_mean(integrator, INTEGRATORS))
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise DiagramError(f"diagram {name!r}: substeps must be a positive integer, "
                               f"got {substeps!r}")
        self.name = name
        self.code_name = code_name or name
        self.sample_time = float(sample_time)
        self.integrator = integrator
        self.substeps = substeps
        self.description = description
        self.blocks: dict[str, Block] = {}
        self.connections: list[Connection] = []
        self.recorded: dict[str, str] = {}
        #: ``block -> sample time [s]`` of blocks not at the base rate (set_sample_time)
        self.sample_times: dict[str, float] = {}
        # the connections into each input port, ordered by destination component (their
        # components never overlap); rebuilt from ``connections`` if that list was changed
        # by hand (see _into)
        self._drivers: dict[tuple[str, str], list[Connection]] = {}
        self._indexed = 0

    # ---------------------------------------------------------------------------- building
    def add(self, *blocks: Block) -> "Diagram":
        """Add blocks (names must be unique in the diagram). Returns the diagram."""
        for block in blocks:
            if not isinstance(block, Block):
                raise DiagramError(f"diagram {self.name!r}: add() takes blocks, got "
                                   f"{type(block).__name__} {block!r}")
            if block.name in self.blocks:
                other = self.blocks[block.name]
                raise DiagramError(
                    f"diagram {self.name!r}: duplicate block name {block.name!r} (a "
                    f"{other.kind} is already called that); give each block its own name")
            self.blocks[block.name] = block
        return self

    def block(self, name: str) -> Block:
        """The block called ``name``."""
        try:
            return self.blocks[name]
        except KeyError:
            raise DiagramError(
                f"diagram {self.name!r} has no block {name!r}" + did_you_mean(name, self.blocks)
                + f"; its blocks are {', '.join(self.blocks) or '(none)'}") from None

    def _endpoint(self, text: str, role: str, where: str) -> Endpoint:
        m = _ENDPOINT.match(text) if isinstance(text, str) else None
        if not m:
            raise DiagramError(f"{where}: {text!r} is not an endpoint; write 'block.port', "
                               "optionally with a slice like 'block.port[0:2]' or 'block.port[1]'")
        bname, pname = m.group(1), m.group(2)
        if bname not in self.blocks:
            raise DiagramError(
                f"{where}: unknown block {bname!r}" + did_you_mean(bname, self.blocks)
                + f"; the diagram's blocks are {', '.join(self.blocks) or '(none)'} "
                "(add() a block before connecting it)")
        block = self.blocks[bname]
        ports = block.outputs if role == "source" else block.inputs
        other = block.inputs if role == "source" else block.outputs
        if pname not in ports:
            kind = "output" if role == "source" else "input"
            hint = ""
            if pname in other:
                hint = (f"; {pname!r} is an {'input' if role == 'source' else 'output'}: "
                        f"a connection goes from an output to an input")
            raise DiagramError(
                f"{where}: block {bname!r} ({block.kind}) has no {kind} {pname!r}"
                + did_you_mean(pname, ports) + hint
                + f"; its {kind}s are {', '.join(ports) or '(none)'}")
        width = ports[pname].width
        if m.group(3) is None:
            return Endpoint(bname, pname, 0, width)
        a = int(m.group(3))
        b = int(m.group(5)) if m.group(4) else a + 1
        if not 0 <= a < b <= width:
            raise DiagramError(f"{where}: slice [{a}:{b}] is out of range for {bname}.{pname}, "
                               f"which is {width} wide")
        return Endpoint(bname, pname, a, b, sliced=True)

    def set_sample_time(self, block: str, seconds: float) -> "Diagram":
        """Run sampled block ``block`` every ``seconds`` [s], an integer multiple k of the
        diagram's ``sample_time``: it runs at every k-th base sample (from t = 0) and its
        outputs are held in between. Returns the diagram."""
        blk = self.block(block)
        if _takes_any_rate(blk):
            what = ("continuous-time" if blk.is_continuous_time else
                    f"a {blk.kind}, which takes the rate of what it is wired to")
            raise DiagramError(f"diagram {self.name!r}: block {block!r} is {what}; only sampled "
                               "blocks take a sample time of their own")
        ratio = seconds / self.sample_time if isinstance(seconds, (int, float)) \
            and not isinstance(seconds, bool) and math.isfinite(seconds) else math.nan
        k = round(ratio) if math.isfinite(ratio) else 0
        if k < 1 or abs(ratio - k) > 1e-9 * k:
            raise DiagramError(
                f"diagram {self.name!r}: block {block!r}: sample time {seconds!r} s is not a "
                f"whole multiple of the diagram's sample time {self.sample_time:g} s; give "
                f"k*{self.sample_time:g} s with k = 1, 2, ...")
        if k == 1:
            self.sample_times.pop(block, None)
        else:
            self.sample_times[block] = k * self.sample_time
        return self

    def rates(self) -> dict[str, int]:
        """``block -> k`` for every block that runs every k-th base sample (k > 1); a
        RateTransition runs at the slower of the rates it joins."""
        rates = {b: int(round(t / self.sample_time)) for b, t in self.sample_times.items()
                 if b in self.blocks}
        for b, blk in self.blocks.items():
            if isinstance(blk, RateTransition):
                ends = [c.src.block for c in self.connections if c.dst.block == b] \
                    + [c.dst.block for c in self.connections if c.src.block == b]
                k = max([rates.get(e, 1) for e in ends] or [1])
                if k > 1:
                    rates[b] = k
        return rates

    def _rate_problems(self) -> list[str]:
        """Connections between two blocks of different sample rates without a RateTransition
        (continuous-time blocks, Inports, Outports and Constants take any rate)."""
        rates = self.rates()

        def rate(b):
            return None if _takes_any_rate(self.blocks[b]) else rates.get(b, 1)

        problems = []
        for c in self.connections:
            a, b = rate(c.src.block), rate(c.dst.block)
            if a is not None and b is not None and a != b:
                problems.append(
                    f"connection {c} crosses sample rates ({a * self.sample_time:g} s -> "
                    f"{b * self.sample_time:g} s); put a RateTransition block between them")
        return problems

    def connect(self, src: str, *dsts: str) -> "Diagram":
        """Wire output ``src`` to each input in ``dsts`` (``"block.port"``, slices allowed)."""
        if not dsts:
            raise DiagramError(f"connect({src!r}) needs at least one destination input")
        for dst in dsts:
            where = f"diagram {self.name!r}: connect({src!r}, {dst!r})"
            s = self._endpoint(src, "source", where)
            d = self._endpoint(dst, "destination", where)
            if s.width != d.width:
                raise DiagramError(
                    f"{where}: width mismatch: {s} is {s.width} wide, {d} is {d.width} wide; "
                    "connect a slice (e.g. 'block.port[0:2]') or fix the port widths")
            into = self._into().setdefault((d.block, d.port), [])
            # the pieces already driving the port that overlap d: a run just before the first
            # piece that starts at or after d.stop (pieces are disjoint and sorted)
            k = bisect.bisect_left(into, d.stop, key=lambda c: c.dst.start)
            overlap = []
            while k > 0 and into[k - 1].dst.stop > d.start:
                k -= 1
                overlap.append(into[k])
            if overlap:
                c = min(overlap, key=self._position)  # the one connected first
                raise DiagramError(
                    f"{where}: input {d} is driven twice: {c.dst} is already driven by "
                    f"{c.src}; an input takes exactly one source (remove one connection, "
                    "or add the signals with a Sum block)")
            c = Connection(s, d)
            into.insert(k, c)
            self.connections.append(c)
            self._indexed += 1
        return self

    def record(self, name: str, source: str) -> "Diagram":
        """Name the block output ``source`` (``"block.port"``, slices allowed) as a recorded
        signal ``name`` of the diagram: it is in ``flatten().recorded`` and an output of the
        diagram's FMU (components ``name.label`` or ``name[i]``). Returns the diagram."""
        where = f"diagram {self.name!r}: record({name!r}, {source!r})"
        check_prefix_name(name, "recorded signal", DiagramError)
        if name in self.recorded:
            raise DiagramError(f"{where}: {name!r} already records {self.recorded[name]!r}; "
                               "give each recorded signal its own name")
        self._endpoint(source, "source", where)
        self.recorded[name] = source
        return self

    def recorded_info(self) -> dict[str, SignalInfo]:
        """``{name: SignalInfo}`` of every recorded signal (:meth:`record`), in record order.

        Components, units and description are those of the output port it records (the block's
        declaration, sliced as recorded): the same a run's SimResult, its CSV header and the
        diagram's FMU outputs carry, known without flattening the diagram.
        """
        info = {}
        for name, source in self.recorded.items():
            ep = self._endpoint(source, "source", f"diagram {self.name!r}: recorded {name!r}")
            port = self.blocks[ep.block].outputs[ep.port]
            info[name] = signal_info(name, port.labels, port.units(), port.description,
                                     ep.start, ep.stop)
        return info

    # ------------------------------------------------------------------------------ checks
    def drivers(self, block: str, port: str) -> list[Connection]:
        """The connections into ``block.port``, ordered by destination component."""
        return list(self._into().get((block, port), ()))

    def _into(self) -> dict[tuple[str, str], list[Connection]]:
        """``{(block, input): its connections ordered by destination component}``."""
        if self._indexed != len(self.connections):  # the list was changed by hand
            self._drivers = {}
            for c in self.connections:
                self._drivers.setdefault((c.dst.block, c.dst.port), []).append(c)
            for into in self._drivers.values():
                into.sort(key=lambda c: c.dst.start)
            self._indexed = len(self.connections)
        return self._drivers

    def _position(self, c: Connection) -> int:
        """Where ``c`` is in :attr:`connections` (only for an error message: a scan)."""
        return next(k for k, other in enumerate(self.connections) if other is c)

    def _port_graph(self) -> dict[tuple[str, str, str], list[tuple[str, str, str]]]:
        """Nodes ("out"|"in", block, port); edges: wires, and feedthrough inside blocks."""
        graph: dict[tuple[str, str, str], list[tuple[str, str, str]]] = {}
        for b, block in self.blocks.items():
            through = {o: set(block.feedthrough(o)) for o in block.outputs}
            for i in block.inputs:
                graph[("in", b, i)] = [("out", b, o) for o in block.outputs if i in through[o]]
            for o in block.outputs:
                graph[("out", b, o)] = []
        wired: dict[tuple[str, str, str], dict] = {}  # insertion-ordered sets of inputs
        for c in self.connections:
            wired.setdefault(("out", c.src.block, c.src.port), {})[
                ("in", c.dst.block, c.dst.port)] = None
        for node, inputs in wired.items():
            graph[node] = list(inputs)
        return graph

    def algebraic_loops(self) -> list[list[str]]:
        """Loops through direct feedthrough, each as ``["a.y", "b.u", "b.y", "a.u"]``."""
        graph = self._port_graph()
        loops, seen = [], set()
        for kind, _, dst, path in depth_first(graph, graph):
            if kind != "back":
                continue
            cycle = path[on_path(path, dst):]
            first = next(k for k, n in enumerate(cycle) if n[0] == "out")
            cycle = cycle[first:] + cycle[:first]
            if frozenset(cycle) not in seen:
                seen.add(frozenset(cycle))
                loops.append([f"{b}.{p}" for _, b, p in cycle])
        return loops

    def check(self) -> None:
        """Raise :class:`DiagramError` listing every wiring problem (or return quietly).

        Checked: every input component driven (exactly once is enforced by :meth:`connect`),
        no algebraic loop (per port, using each output's declared feedthrough), no stateless
        continuous-time block with discrete states, at least one block.
        """
        problems = []
        if not self.blocks:
            problems.append("it has no blocks; add() some")
        for b, block in self.blocks.items():
            if block.continuous_time and block.discrete_states:
                problems.append(f"block {b!r} is marked continuous_time but has discrete states "
                                f"{', '.join(block.discrete_states)}; a block is sampled or "
                                "continuous-time, not both")
            for i, port in block.inputs.items():
                covered = np.zeros(port.width, dtype=bool)
                for c in self.drivers(b, i):
                    covered[c.dst.start:c.dst.stop] = True
                if not covered.any():
                    problems.append(f"input {b}.{i} is not connected; connect an output to it, "
                                    f"e.g. d.connect('<block>.<output>', '{b}.{i}')")
                elif not covered.all():
                    missing = ", ".join(str(k) for k in np.flatnonzero(~covered))
                    problems.append(f"input {b}.{i}: component(s) {missing} are not connected")
        problems += self._rate_problems()
        for loop in self.algebraic_loops():
            problems.append(
                "algebraic loop " + " -> ".join(loop) + " -> " + loop[0] + ": every output on it "
                "depends directly on the input before it; break it with a UnitDelay, or declare "
                "depends_on without the input if an output does not really depend on it")
        if len(problems) == 1:
            raise DiagramError(f"diagram {self.name!r}: {problems[0]}")
        if problems:
            raise DiagramError(f"diagram {self.name!r} has {len(problems)} problems:\n"
                               + "\n".join(f"  - {p}" for p in problems))
        warn_unit_mismatches(self)

    # ------------------------------------------------------------------------------ display
    def connection_table(self) -> str:
        """A printable table of the blocks and of every connection (with units)."""
        out = [f"diagram {self.name} (sample time {self.sample_time:g} s, {self.integrator}"
               f" x {self.substeps}): {len(self.blocks)} blocks, {len(self.connections)} "
               "connections", ""]
        rows = [("block", "kind", "category", "inputs", "outputs")]
        for b, block in self.blocks.items():
            ins = _wrap([f"{n}[{p.width}]" for n, p in block.inputs.items()])
            outs = _wrap([f"{n}[{p.width}]" for n, p in block.outputs.items()])
            for k in range(max(len(ins), len(outs))):
                first = (b, block.kind, block.category) if k == 0 else ("", "", "")
                rows.append(first + (ins[k] if k < len(ins) else "",
                                     outs[k] if k < len(outs) else ""))
        out += _table(rows)
        out.append("")
        rows = [("from", "to", "width", "units")]
        for c in self.connections:
            su = _unit_text(self.blocks[c.src.block].outputs[c.src.port], c.src)
            du = _unit_text(self.blocks[c.dst.block].inputs[c.dst.port], c.dst)
            mark = "" if not su or not du or su == du else "  (units differ)"
            rows.append((str(c.src), str(c.dst), str(c.src.width),
                         (f"{su or '-'} -> {du or '-'}" + mark) if (su or du) else ""))
        out += _table(rows)
        used = {(c.src.block, c.src.port) for c in self.connections}
        unused = [f"{b}.{o}" for b, blk in self.blocks.items() for o in blk.outputs
                  if (b, o) not in used]
        if unused:
            out += ["", "unconnected outputs (recorded, not wired): " + ", ".join(unused)]
        return "\n".join(out)

    def render_svg(self, path: Path | str) -> Path:
        """Write an SVG picture of the diagram's blocks and wiring to ``path``; returns it."""
        return write_svg(self, path)

    # ------------------------------------------------------------------------------ flatten
    def evaluation_levels(self) -> dict[tuple[str, str], int]:
        """``(block, output) -> level``: an output is evaluated after all lower levels."""
        graph = self._port_graph()
        level = longest_paths(graph)
        return {(b, p): level[(k, b, p)] for (k, b, p) in graph if k == "out"}

    def flatten(self) -> FlatDiagram:
        """Check the diagram and build its step Function (see the module docstring).

        Also verifies each block's declared feedthrough against its expressions and that the
        Function has no free symbols; raises :class:`DiagramError` naming the block at fault.
        """
        self.check()
        return _Flattener(self).build()


class _Flattener:
    """Builds the step Function of a checked diagram."""

    def __init__(self, d: Diagram):
        self.d = d
        # called blocks (Block.called) never build SX: at their sizes that is what is slow
        self.calls: dict[str, ca.Function] = {
            b: blk.function(d.sample_time, f"{d.code_name}_{k}_{type(blk).__name__}")
            for k, (b, blk) in enumerate(d.blocks.items()) if blk.called()}
        self.exprs: dict[str, BlockExpressions] = {
            b: blk.symbolic(d.sample_time) for b, blk in d.blocks.items()
            if not isinstance(blk, Inport) and b not in self.calls}
        # a called block's outputs stand for the results of its call in the SX parts
        self.placeholders: dict[tuple[str, str], ca.SX] = {
            (b, o): ca.SX.sym(f"{b}.{o}", port.width) for b in self.calls
            for o, port in d.blocks[b].outputs.items()}
        blocks = d.blocks.values()
        # multi-rate: block -> k (runs every k-th sample); each output of such a block is held
        # in a discrete state of its own between its sample instants
        self.event_blocks = {b: blk.fixed_step_refusal() for b, blk in d.blocks.items()
                             if isinstance(blk, PlantBlock) and blk.fixed_step_refusal()}
        self.rates = d.rates()
        if self.rates and self.calls:
            raise DiagramError(f"diagram {d.name!r}: a multi-rate diagram cannot call blocks as "
                               f"Functions ({', '.join(self.calls)}); run them at one rate")
        self.held = {(b, o): f"{b}.{o}{HELD_SUFFIX}" for b in self.rates
                     for o in d.blocks[b].outputs}
        for (b, o), name in self.held.items():
            if name.split(".", 1)[1] in d.blocks[b].discrete_states:
                raise DiagramError(f"block {b!r}: state name {name.split('.', 1)[1]!r} is "
                                   "taken by the held output of its sample time; rename it")
        self.states = _layout("state", [
            *((f"{b.name}.{s.name}", s.width, s.units(), s.labels, s.description, kind)
              for b in blocks
              for kind, decls in (("discrete", b.discrete_states),
                                  ("continuous", b.continuous_states))
              for s in decls.values()),
            *((name, d.blocks[b].outputs[o].width, d.blocks[b].outputs[o].units(),
               d.blocks[b].outputs[o].labels, f"{b}.{o} held between its sample instants",
               "discrete") for (b, o), name in self.held.items())])
        self.params = _layout("parameter", (
            (f"{b.name}.{q.name}", q.width, q.units(), (), q.description, "")
            for b in blocks for q in b.params.values()))
        self.inputs = _layout("input", (
            (b.name, b.outputs["y"].width, b.outputs["y"].units(), b.outputs["y"].labels,
             b.outputs["y"].description, "") for b in blocks if isinstance(b, Inport)))
        self.outputs = _layout("output", (
            (b.name, b.inputs["u"].width, b.inputs["u"].units(), b.inputs["u"].labels,
             b.inputs["u"].description, "") for b in blocks if isinstance(b, Outport)))
        self.signals = _layout("signal", (
            (f"{b.name}.{o.name}", o.width, o.units(), o.labels, o.description, "")
            for b in blocks for o in b.outputs.values()))
        self.drivers = {(b, i): d.drivers(b, i) for b, blk in d.blocks.items()
                        for i in blk.inputs}
        self.t = ca.SX.sym("t")
        self.x = ca.SX.sym("x", self.states.size)
        self.u = ca.SX.sym("u", self.inputs.size)
        self.p = ca.SX.sym("p", self.params.size)

    def _slice(self, vec: ca.SX, slot: Slot) -> ca.SX:
        return vec[slot.start:slot.stop]

    def _block_values(self, b: str, vec: ca.SX, layout: Layout, decls) -> dict:
        return {n: self._slice(vec, layout[f"{b}.{n}"]) for n in decls}

    def _input(self, b: str, port: str, lookup) -> ca.SX:
        drivers = self.drivers[(b, port)]
        if len(drivers) == 1 and not drivers[0].src.sliced:  # the usual wire: the signal itself
            return lookup(drivers[0].src.block, drivers[0].src.port)
        pieces = [lookup(c.src.block, c.src.port)[c.src.start:c.src.stop] for c in drivers]
        return ca.vertcat(*pieces)

    def build(self) -> FlatDiagram:
        d, blocks = self.d, self.d.blocks
        xd = {b: self._block_values(b, self.x, self.states, blk.discrete_states)
              for b, blk in blocks.items()}
        xc = {b: self._block_values(b, self.x, self.states, blk.continuous_states)
              for b, blk in blocks.items()}
        pv = {b: self._block_values(b, self.p, self.params, blk.params)
              for b, blk in blocks.items()}
        # (block, its outputs of one level): by level, then in block and port order
        by_level: dict[int, dict[str, list[str]]] = {}
        for (b, o), lv in d.evaluation_levels().items():
            by_level.setdefault(lv, {}).setdefault(b, []).append(o)
        batches = [(b, outs) for lv in sorted(by_level) for b, outs in by_level[lv].items()
                   if not isinstance(blocks[b], Inport)]

        # 1. outputs at t_k
        sig: dict[tuple[str, str], ca.SX] = {}
        for b, blk in blocks.items():
            if isinstance(blk, Inport):
                sig[(b, "y")] = self._slice(self.u, self.inputs[b])
        lookup = lambda b, o: sig[(b, o)]  # noqa: E731
        for b, outs in batches:
            values = self._outputs(b, outs, self.t, lookup, xc[b], xd[b], pv[b])
            if b in self.rates:  # off its sample instants a slower block's outputs are held
                values = {key: ca.if_else(self._hit(b), v,
                                          self._slice(self.x, self.states[self.held[key]]))
                          for key, v in values.items()}
            sig.update(values)

        # 2. discrete updates
        x_next: dict[str, ca.SX] = {}
        for b, blk in blocks.items():
            if blk.discrete_states and b not in self.calls:
                e = self.exprs[b]
                u_all = {i: self._input(b, i, lookup) for i in blk.inputs}
                vals = e.instantiate(list(e.updates.values()), t=self.t, u=u_all, xd=xd[b],
                                     xc=xc[b], p=pv[b])
                if b in self.rates:
                    vals = [ca.if_else(self._hit(b), v, xd[b][n]) for n, v in zip(e.updates,
                                                                                  vals)]
                x_next.update({f"{b}.{n}": v for n, v in zip(e.updates, vals)})
        x_next.update({name: sig[key] for key, name in self.held.items()})

        # the same instant for a variable-step loop: built when a run asks for it
        discrete_next = dict(x_next)
        self.continuous_part = None if self.calls else (
            lambda: self._continuous_part(sig, discrete_next, batches, xd, pv))

        # 3. continuous integration
        cont = [s for s in self.states if s.kind == "continuous"]
        if cont:
            x_end = self._integrate(cont, batches, sig, xd, pv)
            x_next.update({s.name: x_end[k] for k, s in enumerate(cont)})
        if self.calls:
            from toolkit.diagram_calls import step_with_calls

            return self._flat(step_with_calls(self, sig, x_next))

        x_next_vec = ca.vertcat(*(x_next[s.name] for s in self.states)) if len(self.states) \
            else ca.SX(0, 1)
        y = ca.vertcat(*(self._input(s.name, "u", lookup) for s in self.outputs)) \
            if len(self.outputs) else ca.SX(0, 1)
        signals = ca.vertcat(*(sig[tuple(s.name.split(".", 1))] for s in self.signals)) \
            if len(self.signals) else ca.SX(0, 1)
        step = ca.Function(d.code_name, [self.t, self.x, self.u, self.p], [x_next_vec, y, signals],
                           ["t", "x", "u", "p"], ["x_next", "y", "signals"],
                           {"cse": True, "allow_free": True})
        if step.has_free():
            names = ", ".join(sorted({s.name() for s in step.free_sx()}))
            raise DiagramError(f"diagram {d.name!r}: the step uses free symbols {names}; a block "
                               "created SX symbols outside its declared inputs/states/params")
        return self._flat(step)

    def _hit(self, b: str) -> ca.SX:
        """1 at the sample instants of block ``b`` (every k-th base sample counted from t = 0,
        the sample index rounded from the time), else 0."""
        k, dt = self.rates[b], self.d.sample_time
        return ca.fmod(ca.floor(self.t / dt + 0.5), k) == 0

    def _flat(self, step: ca.Function) -> FlatDiagram:
        d, blocks = self.d, self.d.blocks
        if self.event_blocks:  # every fixed-step use of the step refuses, in one line
            step = _RefusingStep(next(iter(self.event_blocks.values())))
        return FlatDiagram(
            name=d.name, sample_time=d.sample_time, integrator=d.integrator,
            substeps=d.substeps, step=step, states=self.states, params=self.params,
            inputs=self.inputs, outputs=self.outputs, signals=self.signals,
            x0=_frozen(np.concatenate([[], *(s.initial for blk in blocks.values()
                                            for decls in (blk.discrete_states,
                                                          blk.continuous_states)
                                            for s in decls.values()),
                                       *(np.zeros(self.states[n].width)
                                         for n in self.held.values())])),
            p0=_frozen(np.concatenate([[], *(q.value for blk in blocks.values()
                                            for q in blk.params.values())])),
            u0=_frozen(np.concatenate([[], *(blk.default for blk in blocks.values()
                                            if isinstance(blk, Inport))])),
            outport_sources=self._outport_sources(), description=d.description,
            recorded=self._recorded(), code_name=d.code_name,
            continuous_part=self.continuous_part,
            rates={b: k * d.sample_time for b, k in self.rates.items()})

    def _outputs(self, b: str, outs: list[str], t, lookup, xc_b, xd_b, p_b) -> dict:
        if b in self.calls:
            return {(b, o): self.placeholders[(b, o)] for o in outs}
        e, blk = self.exprs[b], self.d.blocks[b]
        needed = [i for i in blk.inputs if any(i in blk.feedthrough(o) for o in outs)]
        u_vals = {i: self._input(b, i, lookup) for i in needed}
        vals = e.instantiate([e.outputs[o] for o in outs], t=t, u=u_vals, xd=xd_b, xc=xc_b,
                             p=p_b)
        return {(b, o): v for o, v in zip(outs, vals)}

    def _rhs(self, cont: list[Slot], batches, held, xd, pv):
        """``rhs(tau, big_x)``: the derivatives of the continuous slots ``cont`` (stacked in
        ``big_x``) at time ``tau``, reading the outputs of blocks that are not continuous-time
        from ``held`` (their values at the sample instant: zero-order hold)."""
        blocks = self.d.blocks
        ct_batches = [(b, outs) for b, outs in batches if blocks[b].is_continuous_time]
        widths = [s.width for s in cont]
        offsets = np.cumsum([0] + widths)

        def rhs(tau, big_x, fired=None):
            """The derivatives; with ``fired`` (a symbol per event of the event blocks) also
            the event indicators and ``big_x`` after an instant at which ``fired`` fire."""
            parts = {s.name: big_x[offsets[k]:offsets[k + 1]] for k, s in enumerate(cont)}
            xc_stage = {b: {n: parts[f"{b}.{n}"] for n in blk.continuous_states}
                        for b, blk in blocks.items()}
            stage: dict[tuple[str, str], ca.SX] = {}

            def lookup(b, o):
                return stage[(b, o)] if blocks[b].is_continuous_time else held[(b, o)]

            for b, outs in ct_batches:
                stage.update(self._outputs(b, outs, tau, lookup, xc_stage[b], xd[b], pv[b]))
            ders, indicators, after, first = {}, [], dict(parts), 0
            for b, blk in blocks.items():
                if blk.continuous_states:
                    e = self.exprs[b]
                    u_all = {i: self._input(b, i, lookup) for i in blk.inputs}
                    vals = e.instantiate(list(e.derivatives.values()), t=tau, u=u_all,
                                         xd=xd[b], xc=xc_stage[b], p=pv[b])
                    ders.update({f"{b}.{n}": v for n, v in zip(e.derivatives, vals)})
                    if fired is not None and b in self.event_blocks:
                        n_ev = len(blk.model.events)
                        ctx = Context(t=tau, dt=self.d.sample_time, u=u_all, xd=xd[b],
                                      xc=xc_stage[b], p=pv[b])
                        g, x_plus = blk.event_expressions(ctx, fired[first:first + n_ev])
                        indicators.append(g)
                        after[f"{b}.x"] = x_plus
                        first += n_ev
            xdot = ca.vertcat(*(ders[s.name] for s in cont))
            if fired is None:
                return xdot
            return (xdot, ca.vertcat(*indicators) if indicators else ca.SX(0, 1),
                    ca.vertcat(*(after[s.name] for s in cont)) if cont else ca.SX(0, 1))

        return rhs, offsets

    def _continuous_part(self, sig, discrete_next, batches, xd, pv) -> "ContinuousPart":
        """The diagram split for a variable-step loop (``toolkit/drivers/hybrid.c``): what
        happens at a sample instant, and the continuous states' ODE between instants with the
        outputs of every block that is not continuous-time held (zero-order hold)."""
        d, blocks = self.d, self.d.blocks
        name = d.code_name
        cont = [s for s in self.states if s.kind == "continuous"]
        keys = [k for k in sig if not blocks[k[0]].is_continuous_time]
        held = {k: ca.SX.sym(f"held.{k[0]}.{k[1]}", sig[k].numel()) for k in keys}
        rhs, _ = self._rhs(cont, batches, held, xd, pv)
        tau = ca.SX.sym("tau")
        xc = ca.SX.sym("xc", sum(s.width for s in cont))
        v = ca.vertcat(self.x, *(held[k] for k in keys))
        events = [(b, e) for b in self.event_blocks for e in blocks[b].model.events]
        fired = ca.SX.sym("fired", len(events))
        xdot, g, x_plus = rhs(tau, xc, fired) if cont else (ca.SX(0, 1),) * 3
        args, names = [tau, xc, v, self.p], ["t", "x", "u", "p"]
        lookup = lambda b, o: sig[(b, o)]  # noqa: E731
        x_next = ca.vertcat(*(discrete_next.get(s.name, self._slice(self.x, s))
                              for s in self.states)) if len(self.states) else ca.SX(0, 1)
        y = ca.vertcat(*(self._input(s.name, "u", lookup) for s in self.outputs)) \
            if len(self.outputs) else ca.SX(0, 1)
        signals = ca.vertcat(*(sig[tuple(s.name.split(".", 1))] for s in self.signals)) \
            if len(self.signals) else ca.SX(0, 1)
        opts = {"cse": True, "allow_free": True}
        sample = ca.Function(f"{name}_vs_sample", [self.t, self.x, self.u, self.p],
                             [x_next, y, signals, ca.vertcat(self.x, *(sig[k] for k in keys))],
                             ["t", "x", "u", "p"], ["x_next", "y", "signals", "held"], opts)
        functions = {
            "SAMPLE": sample,
            "ODE": ca.Function(f"{name}_vs_f", args, [xdot], names, ["xdot"], opts),
            "JAC": ca.Function(f"{name}_vs_jac", args,
                               [ca.densify(ca.jacobian(xdot, xc)),
                                ca.densify(ca.jacobian(xdot, tau))],
                               names, ["dxdot_dx", "dxdot_dt"], opts),
            "EVT": ca.Function(f"{name}_vs_evt", args, [g], names, ["g"], opts),
            "RESET": ca.Function(f"{name}_vs_reset", args + [fired], [x_plus],
                                 names + ["fired"], ["x_plus"], opts)}
        for f in functions.values():
            if f.has_free():
                free = ", ".join(sorted({s.name() for s in f.free_sx()}))
                raise DiagramError(f"diagram {d.name!r}: the continuous part uses free symbols "
                                   f"{free}; a block created SX symbols outside its declared "
                                   "inputs/states/params")
        index = np.concatenate([[], *(np.arange(s.start, s.stop) for s in cont)])
        return ContinuousPart(functions, index.astype(np.int_), int(v.numel()),
                              tuple(f"{b}.{e.name}" for b, e in events),
                              tuple(e.direction for _, e in events),
                              tuple(bool(e.terminate) for _, e in events))

    def _integrate(self, cont: list[Slot], batches, sig, xd, pv) -> list[ca.SX]:
        """Continuous states at t_k+1 (one SX per continuous slot)."""
        rhs, offsets = self._rhs(cont, batches, sig, xd, pv)
        big_x = ca.vertcat(*(self._slice(self.x, s) for s in cont))
        h = self.d.sample_time / self.d.substeps
        for k in range(self.d.substeps):
            tau = self.t + k * h
            if self.d.integrator == "euler":
                big_x = big_x + h * rhs(tau, big_x)
                continue
            k1 = rhs(tau, big_x)
            k2 = rhs(tau + h / 2, big_x + (h / 2) * k1)
            k3 = rhs(tau + h / 2, big_x + (h / 2) * k2)
            k4 = rhs(tau + h, big_x + h * k3)
            big_x = big_x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        return [big_x[offsets[k]:offsets[k + 1]] for k in range(len(cont))]

    def _recorded(self) -> dict[str, str]:
        clash = sorted(set(self.d.recorded) & set(self.outputs.names()))
        if clash:
            raise DiagramError(f"diagram {self.d.name!r}: {', '.join(map(repr, clash))} is both "
                               "an Outport and a recorded signal; rename one of them")
        return dict(self.d.recorded)

    def _outport_sources(self) -> dict[str, tuple[tuple[int, int], ...]]:
        sources = {}
        for s in self.outputs:
            ranges = []
            for c in self.drivers[(s.name, "u")]:
                slot = self.signals[c.src.port_name]
                ranges.append((slot.start + c.src.start, slot.start + c.src.stop))
            sources[s.name] = tuple(ranges)
        return sources


class _RefusingStep:
    """The step of a diagram whose plants have events: a fixed step cannot locate them, so
    whatever would use it (a rk4 run, a batch, an FMU, a linearization) gets ``message``."""

    def __init__(self, message: str):
        self.message = message

    def __repr__(self) -> str:
        return f"<no fixed-step step: {self.message}>"

    def __call__(self, *args, **kwargs):
        raise DiagramError(self.message)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        raise DiagramError(self.message)


def _takes_any_rate(block: Block) -> bool:
    """True for the blocks a connection may join to any sample rate: continuous-time blocks
    (sampled at the reader's instants, or holding what they read), Inports, Outports,
    Constants and RateTransitions."""
    return block.is_continuous_time or isinstance(block, (Inport, Outport, Constant,
                                                          RateTransition))


def _frozen(vec: np.ndarray) -> np.ndarray:
    vec = np.asarray(vec, dtype=float)
    vec.flags.writeable = False
    return vec


def warn_unit_mismatches(diagram: Diagram) -> None:
    """One :class:`ToolkitWarning` line naming every connection whose two ends declare
    different units (``rad/s -> V``); a port without a unit matches any."""
    import warnings

    from toolkit.errors import ToolkitWarning

    differ = []
    for c in diagram.connections:
        su = _unit_text(diagram.blocks[c.src.block].outputs[c.src.port], c.src)
        du = _unit_text(diagram.blocks[c.dst.block].inputs[c.dst.port], c.dst)
        if su and du and su != du:
            differ.append(f"{c.src} -> {c.dst} ({su} -> {du})")
    if differ:
        warnings.warn(f"diagram {diagram.name!r}: units differ on {len(differ)} connection"
                      f"{'s' if len(differ) > 1 else ''}: {', '.join(differ)}; convert with a "
                      "Gain (its ports take the units given), or give both ends the same unit",
                      ToolkitWarning, stacklevel=3)


def _unit_text(port, ep: Endpoint) -> str:
    units = port.units()[ep.start:ep.stop]
    return units[0] if len(set(units)) == 1 else ",".join(units)


def _wrap(words: list[str], width: int = 44) -> list[str]:
    """Words joined by spaces into lines of at most ``width`` characters (``["-"]`` if none)."""
    lines: list[str] = []
    for w in words:
        if lines and len(lines[-1]) + 1 + len(w) <= width:
            lines[-1] += " " + w
        else:
            lines.append(w)
    return lines or ["-"]


def _table(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


__all__ = ["Diagram", "FlatDiagram", "Layout", "Slot", "Connection", "Endpoint", "INTEGRATORS",
           "depth_first"]
