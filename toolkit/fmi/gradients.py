"""Gradients through a co-simulation: ∂metric/∂parameter of a run of the fixed-step master.

::

    opened = open_setup(load_connections("loop.toml"), build_diagram)
    sens = cosim_sensitivity(opened, ["ise(ctrl.e.y)"], ["ctrl.kp.k", "ctrl.ki_h.k"])
    sens.values, sens.gradient, sens.counts

The run is the master's (:func:`toolkit.fmi.cosim.cosimulate`: the same participants, the same
calls, the same ordering of a macro step), so the metric's value equals that of a plain
co-simulation; alongside it the **forward sensitivities** dz/dθ of every quantity z of the run
(states, inputs, outputs of every participant) are carried for each parameter θ chosen, one
tangent direction per parameter:

* a **diagram** participant (its step ``x_k+1, y_k, s_k = f(t_k, x_k, u_k, p)``) propagates
  ``dx_k+1 = f_x·dx_k + f_u·du_k + f_p·dp`` with the exact Jacobians of its CasADi step
  (likewise ``dy_k`` and the signals ``ds_k``);
* a **Model Exchange FMU** integrated by the master's RK4 (``substeps`` per macro step, inputs
  held) propagates the tangent through every RK4 stage, the sensitivity equations of the same
  scheme (the derivative of the discrete RK4 map, not of the exact flow)::

      k1 = f(τ, x),            dk1 = J·(dx, du)
      k2 = f(τ + h/2, x + h/2·k1),   dk2 = J₂·(dx + h/2·dk1, du)     (J₂ at the stage's point)
      ...  x ← x + h/6·(k1 + 2k2 + 2k3 + k4),  dx ← dx + h/6·(dk1 + 2dk2 + 2dk3 + dk4)

  where ``J·v`` is one ``fmi2GetDirectionalDerivative`` / ``fmi3GetDirectionalDerivative``
  call (unknowns: the state derivatives, knowns: the states and the inputs) at the stage's
  time and states, per direction. Outputs: ``dy = ∂y/∂(x, u)·(dx, du)``, one call each;
* a **glass-box FMU** (:mod:`toolkit.fmi.glassbox`) runs as the diagram or model it came from
  (a diagram participant, above); with ``glassbox = false`` in the connection file it is
  stepped as its binary, its J·v products from the exact CasADi Functions it carries (with
  the parameter values the FMU holds), not from the FMU's C code.

Connections copy tangents as they copy values. The gradient of a metric J = Σ_k w(s_k) is then
``Σ_k ∂J/∂s_k · ds_k`` (the metric's seed, :class:`toolkit.sensitivity.Metric`). The cost is one
run with ``n`` tangent directions: per RK4 stage one derivative evaluation and ``n``
directional-derivative calls; :class:`GradientCost` counts them, and central differences of
the same metric need ``2n`` plain runs.

What is refused, in one line naming the participant: a Co-Simulation FMU (its own solver is a
black box: no derivative of its step), a Model Exchange FMU that provides no directional
derivatives (FMI 2.0 ``providesDirectionalDerivative``, FMI 3.0
``providesDirectionalDerivatives``) and is not glass-box, one with event indicators (the
derivative through an event is not propagated), a table, and a parameter that is not a runtime
parameter of a diagram participant.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from toolkit.errors import FmiError, SensitivityError
from toolkit.fmi.master import _wires, evaluation_order
from toolkit.fmi.participants import DiagramParticipant, Participant
from toolkit.names import did_you_mean
from toolkit.sensitivity.engine import Counts
from toolkit.sensitivity.metrics import Metric, parse_metric
from toolkit.sensitivity.result import Sensitivity


@dataclass
class GradientCost:
    """What a gradient through a co-simulation cost: wall time [s] of the run with tangents,
    derivative evaluations of the Model Exchange FMUs (as a plain run makes them) and the
    directional-derivative (J·v) products on top of them, per kind of provider."""

    directions: int = 0
    seconds: float = 0.0
    derivative_calls: int = 0
    fmi_products: int = 0
    casadi_products: int = 0
    plain_seconds: float | None = None

    @property
    def runs(self) -> float | None:
        """The gradient's cost in plain runs (wall time of the run with tangents over that of
        a plain co-simulation), when the plain run was timed."""
        return self.seconds / self.plain_seconds if self.plain_seconds else None

    def text(self) -> str:
        """One line: directions, products, time and cost in runs against central differences."""
        line = (f"forward mode, {self.directions} direction(s): one run with tangents, "
                f"{self.derivative_calls} derivative evaluations, {self.fmi_products} FMI "
                f"directional-derivative products, {self.casadi_products} CasADi products, "
                f"{self.seconds:.3g} s")
        if self.runs is not None:
            line += (f" = {self.runs:.3g} plain runs ({self.plain_seconds:.3g} s each); "
                     f"central differences need {2 * self.directions} runs")
        return line


@dataclass(frozen=True)
class CosimSensitivity(Sensitivity):
    """A :class:`~toolkit.sensitivity.Sensitivity` of a co-simulation run: ``parameters`` are
    ``participant.block.param``, ``mode`` is ``forward``, ``counts`` the macro steps (one
    pass), ``cost`` what the gradient cost (:class:`GradientCost`)."""

    cost: GradientCost = field(default_factory=GradientCost)

    def smoothness_text(self) -> str:
        return ("derivatives of the diagram steps from CasADi, of the FMUs from their "
                "directional derivatives (or glass-box Functions) through the master's RK4 "
                "substeps\ncost: " + self.cost.text())


# ------------------------------------------------------------------------- tangent providers
class _DiagramTangent:
    """Exact Jacobians of a diagram participant's step, evaluated once per sample."""

    def __init__(self, p: DiagramParticipant, param_index: np.ndarray, columns: int):
        flat = p.flat
        step = flat.step
        args = step.sx_in() if step.is_a("SXFunction") else step.mx_in()
        outs = step(*args)
        whole = ca.vertcat(*[ca.vec(o) for o in outs])
        self.jac = ca.Function(f"{flat.name}_tangent", args,
                               [ca.densify(ca.jacobian(whole, args[k])) for k in (1, 2, 3)])
        self.p = p
        self.sizes = (flat.nx, flat.ny, int(step.numel_out(2)))
        # dp: ∂p/∂θ for the directions that are this participant's parameters
        self.dp = np.zeros((step.numel_in(3), columns))
        for j, i in param_index:
            self.dp[i, j] = 1.0
        self.dx = np.zeros((flat.nx, columns))
        self.dout = None

    def reset(self) -> None:
        self.dx[:] = 0.0
        self.dout = None

    def outputs(self, t: float, du: np.ndarray) -> np.ndarray:
        """Tangents of (x_next, y, signals) at t with the inputs' tangents ``du``."""
        p = self.p
        jx, ju, jp = (np.asarray(m) for m in self.jac(t, p._x, p._u, p.p))
        self.dout = jx @ self.dx + ju @ du + jp @ self.dp
        return self.dout

    def dy(self) -> np.ndarray:
        nx, ny, _ = self.sizes
        return self.dout[nx:nx + ny]

    def dobserve(self) -> np.ndarray:
        nx = self.sizes[0]
        return self.dout[nx:]

    def step(self) -> None:
        self.dx = self.dout[:self.sizes[0]].copy()


class _MeTangent:
    """Forward sensitivities of a Model Exchange FMU through the master's RK4."""

    def __init__(self, p, columns: int, cost: GradientCost):
        self.p = p
        md = p.model_description
        variables = p.variables
        self.state_vr = [variables[n].valueReference for n in p.state_names]
        self.der_vr = [d.variable.valueReference for d in md.derivatives]
        self.in_vr = list(p._in_vr)
        self.out_vr = list(p._out_vr)
        self.dx = np.zeros((p.nx, columns))
        self.dy_ = np.zeros((len(self.out_vr), columns))
        self.cost = cost
        self.columns = columns

    def reset(self) -> None:
        self.dx[:] = 0.0

    # J·v at the point the FMU holds now (time, states, inputs set)
    def _products(self, unknowns: list[int], seeds: np.ndarray, which: str) -> np.ndarray:
        out = np.zeros((len(unknowns), seeds.shape[1]))
        if not unknowns:
            return out
        knowns = self.state_vr + self.in_vr
        fmu = self.p._fmu
        for j in range(seeds.shape[1]):
            if not seeds[:, j].any():
                continue
            out[:, j] = self.p._call(f"getDirectionalDerivative ({which})",
                                     fmu.getDirectionalDerivative, unknowns, knowns,
                                     list(seeds[:, j]))
            self.cost.fmi_products += 1
        return out

    def _jv_state(self, t, x, du, dx) -> tuple[np.ndarray, np.ndarray]:
        """f(t, x) and ∂f/∂(x, u)·(dx, du) (the FMU left at (t, x))."""
        f = self.p._rhs(t, x)
        self.cost.derivative_calls += 1
        return f, self._products(self.der_vr, np.vstack([dx, du]), "state derivatives")

    def outputs(self, t: float, du: np.ndarray) -> np.ndarray:
        """Tangents of the outputs at t_k (the FMU holds x_k and the inputs of t_k)."""
        self.dy_ = self._products(self.out_vr, np.vstack([self.dx, du]), "outputs")
        return self.dy_

    def dy(self) -> np.ndarray:
        return self.dy_

    def step_tangent(self, t: float, step_size: float, du: np.ndarray) -> None:
        """Carry dx through the RK4 substeps of [t, t + H] (before the values step)."""
        p = self.p
        if not p.nx:
            return
        h = step_size / p.substeps
        x, dx = p._x.copy(), self.dx
        for i in range(p.substeps):
            tau = t + i * h
            k1, d1 = self._jv_state(tau, x, du, dx)
            k2, d2 = self._jv_state(tau + h / 2, x + (h / 2) * k1, du, dx + (h / 2) * d1)
            k3, d3 = self._jv_state(tau + h / 2, x + (h / 2) * k2, du, dx + (h / 2) * d2)
            k4, d4 = self._jv_state(tau + h, x + h * k3, du, dx + h * d3)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
            dx = dx + (h / 6) * (d1 + 2 * d2 + 2 * d3 + d4)
        self.dx = dx


class _GlassboxTangent(_MeTangent):
    """A glass-box FMU: the J·v products from its exact CasADi Functions."""

    def __init__(self, p, columns: int, cost: GradientCost, manifest: dict, functions: dict):
        super().__init__(p, columns, cost)
        table = manifest["variables"]
        by_vr = {v["value_reference"]: i for i, v in enumerate(table["state"])}
        # the FMU's state order (its Derivatives) -> the Function's state order
        self.state_order = np.array([by_vr[vr] for vr in self.state_vr], dtype=np.intp)
        in_by_vr = {v["value_reference"]: i for i, v in enumerate(table["input"])}
        self.input_order = np.array([in_by_vr[vr] for vr in self.in_vr], dtype=np.intp)
        out_by_vr = {v["value_reference"]: i for i, v in enumerate(table["output"])}
        self.output_order = np.array([out_by_vr[vr] for vr in self.out_vr], dtype=np.intp)
        self.param_vr = [v["value_reference"] for v in table["parameter"]]
        self.n_inputs = len(table["input"])
        self.dynamics, self.output = functions["dynamics"], functions["output"]
        jacs = []
        for fn in (self.dynamics, self.output):
            args = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
            y = fn(*args)
            jacs.append(ca.Function(f"{fn.name()}_jac", args,
                                    [ca.densify(ca.jacobian(y, args[1])),
                                     ca.densify(ca.jacobian(y, args[2]))]))
        self.jac_dynamics, self.jac_output = jacs
        self.values = None

    def reset(self) -> None:
        super().reset()
        self.values = None   # read again from the FMU of this run

    def _point(self, x_fmu: np.ndarray):
        p = self.p
        if self.values is None:   # the parameter values the FMU holds (start values applied)
            self.values = (np.asarray(p._get(self.param_vr), float) if self.param_vr
                           else np.zeros(0))
        x = np.zeros(len(self.state_order))
        x[self.state_order] = x_fmu
        u = np.zeros(self.n_inputs)
        if self.in_vr:
            u[self.input_order] = np.asarray(p._get(self.in_vr), float)
        return x, u

    def _casadi(self, jac, rows: np.ndarray, t, x_fmu, seeds: np.ndarray) -> np.ndarray:
        x, u = self._point(x_fmu)
        jx, ju = (np.asarray(m) for m in jac(t, x, u, self.values))
        jx = jx[rows][:, self.state_order] if jx.size else np.zeros((len(rows), len(x_fmu)))
        ju = ju[rows][:, self.input_order] if ju.size else np.zeros((len(rows), 0))
        self.cost.casadi_products += seeds.shape[1]
        nx = len(x_fmu)
        return jx @ seeds[:nx] + ju @ seeds[nx:]

    def _jv_state(self, t, x, du, dx):
        f = self.p._rhs(t, x)
        self.cost.derivative_calls += 1
        return f, self._casadi(self.jac_dynamics, self.state_order, t, x, np.vstack([dx, du]))

    def outputs(self, t: float, du: np.ndarray) -> np.ndarray:
        if not len(self.out_vr):
            self.dy_ = np.zeros((0, self.columns))
        else:
            self.dy_ = self._casadi(self.jac_output, self.output_order, t, self.p._x,
                                    np.vstack([self.dx, du]))
        return self.dy_


def _declares(path, flag: str) -> bool:
    """Whether the ``ModelExchange`` element of the FMU at ``path`` sets ``flag`` true (read
    from the XML: fmpy does not keep FMI 3.0's ``providesDirectionalDerivatives``)."""
    import xml.etree.ElementTree as ET
    import zipfile

    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    me = root.find("ModelExchange")
    return me is not None and me.get(flag, "false").strip().lower() in ("true", "1")


def _provider(p: Participant, params, columns: int, cost: GradientCost):
    """The tangent provider of participant ``p``, or :class:`SensitivityError` naming why it
    has no derivatives."""
    from toolkit.fmi.foreign import ModelExchangeParticipant
    from toolkit.fmi.fmu_participant import FmuParticipant

    if isinstance(p, DiagramParticipant):
        return _DiagramTangent(p, params, columns)
    if isinstance(p, ModelExchangeParticipant):
        if p.n_indicators:
            raise SensitivityError(
                f"participant {p.name!r} ({p.path.name}) has {p.n_indicators} event "
                "indicator(s): the derivative through its events is not propagated; "
                "differentiate a run without events")
        from toolkit.fmi.glassbox import is_glassbox, read_glassbox

        if is_glassbox(p.path):
            manifest, functions = read_glassbox(p.path)
            if not manifest.get("sampled"):
                return _GlassboxTangent(p, columns, cost, manifest, functions)
        flag = ("providesDirectionalDerivative" if p.model_description.fmiMajorVersion == 2
                else "providesDirectionalDerivatives")
        if not _declares(p.path, flag):
            raise SensitivityError(
                f"participant {p.name!r} ({p.path.name}) has no derivatives: its Model "
                f"Exchange interface does not declare {flag}=\"true\" and it is not a "
                "glass-box FMU; use an FMU that provides directional derivatives")
        return _MeTangent(p, columns, cost)
    if isinstance(p, FmuParticipant):
        raise SensitivityError(
            f"participant {p.name!r} ({p.path.name}) is stepped as a Co-Simulation FMU: its "
            "own solver has no derivatives; give it interface = \"ME\" in the connection file "
            "(the master's RK4 then carries the sensitivities) or use a Model Exchange FMU")
    raise SensitivityError(f"participant {p.name!r} ({p.kind}) has no derivatives; only "
                           "diagrams and Model Exchange FMUs can be differentiated through")


# ------------------------------------------------------------------------------ the names
def _parameters(participants: Sequence[Participant], names: Sequence[str]):
    """``[(participant index, index in its p, name, unit, value)]`` of ``names``."""
    from toolkit.sensitivity.run import select_parameters

    by_name = {p.name: i for i, p in enumerate(participants)}
    if not names:
        raise SensitivityError("no parameters chosen; give participant.block.param names, e.g. "
                               "--wrt ctrl.kp.k")
    chosen = []
    for text in names:
        who, _, rest = str(text).strip().partition(".")
        if who not in by_name or not rest:
            raise SensitivityError(
                f"parameter {text!r}: name it participant.block.param" + did_you_mean(
                    who, by_name) + f"; the participants are {', '.join(by_name)}")
        p = participants[by_name[who]]
        if not isinstance(p, DiagramParticipant):
            raise SensitivityError(
                f"parameter {text!r}: participant {who!r} is an FMU; differentiate by the "
                "runtime parameters of a diagram participant (a controller's gains)")
        sel = select_parameters(p.flat, [rest])
        for name, index, unit in zip(sel.names, sel.index, sel.units):
            full = f"{who}.{name}"
            if any(c[2] == full for c in chosen):
                raise SensitivityError(f"parameter {full!r} is chosen twice; name it once")
            chosen.append((by_name[who], int(index), full, unit, float(p.p[index])))
    return chosen


def _metric_signal(participants, metric: Metric):
    """``(participant index, columns of its observation)`` of a metric's signal."""
    by_name = {p.name: i for i, p in enumerate(participants)}
    who, _, ref = metric.signal.partition(".")
    if who not in by_name or not ref:
        raise SensitivityError(
            f"metric {metric.text}: name its signal participant.signal, e.g. ise(ctrl.e.y)"
            + did_you_mean(who, by_name) + f"; the participants are {', '.join(by_name)}")
    p = participants[by_name[who]]
    if isinstance(p, DiagramParticipant):
        try:
            cols, _ = p.locate(ref)
        except FmiError as exc:
            raise SensitivityError(f"metric {metric.text}: {exc}") from None
        return by_name[who], np.asarray(cols, dtype=np.intp)
    if ref not in p.outputs:
        raise SensitivityError(f"metric {metric.text}: participant {who!r} has no output "
                               f"{ref!r}" + did_you_mean(ref, p.outputs)
                               + f"; its outputs: {', '.join(p.outputs) or '(none)'}")
    return by_name[who], np.array([p.outputs.index(ref)], dtype=np.intp)


# ------------------------------------------------------------------------------- the run
def cosim_sensitivity(opened, metrics: Sequence[str | Metric] | str, parameters: Sequence[str],
                      *, time_plain_run: bool = False, progress=False) -> CosimSensitivity:
    """Every metric of the co-simulation ``opened`` (:class:`toolkit.fmi.connections.OpenSetup`)
    and its gradient by ``parameters`` (``participant.block.param``), in forward mode (module
    docstring). ``metrics`` are texts like ``"ise(ctrl.e.y)"`` whose signal is
    ``participant.signal`` (a diagram signal or an FMU output). ``time_plain_run`` also times a
    plain co-simulation, so :attr:`GradientCost.runs` says what the gradient cost in runs;
    ``progress`` as :func:`~toolkit.fmi.cosim.cosimulate` takes it (a status line on stderr).

    Raises :class:`SensitivityError` in one line naming a participant without derivatives, a
    parameter that is not a diagram's runtime parameter or an unknown metric signal.
    """
    if isinstance(metrics, (str, Metric)):
        metrics = [metrics]
    metrics = [parse_metric(m) for m in metrics]
    if not metrics:
        raise SensitivityError("give at least one metric, e.g. ise(ctrl.e.y)")
    setup = opened.setup
    participants = list(opened.participants)
    chosen = _parameters(participants, parameters)
    n_dir = len(chosen)
    cost = GradientCost(directions=n_dir)
    providers = []
    for i, p in enumerate(participants):
        own = [(j, c[1]) for j, c in enumerate(chosen) if c[0] == i]
        providers.append(_provider(p, own, n_dir, cost))
    signals = [_metric_signal(participants, m) for m in metrics]

    wires = _wires(participants, opened.connections)
    order = evaluation_order(participants, wires)
    early = {i: [w for w in wires if w.dst == i] for i in order if participants[i].feedthrough}
    late = [w for w in wires if w.dst not in early]
    step_size, t0 = setup.step_size, setup.start_time
    from toolkit.fmi.master import _macro_steps

    n = _macro_steps(step_size, None, setup.duration)
    du = [np.zeros((len(p.inputs), n_dir)) for p in participants]
    outputs: list[np.ndarray] = [np.zeros(len(p.outputs)) for p in participants]
    dy: list[np.ndarray] = [np.zeros((len(p.outputs), n_dir)) for p in participants]
    rec = [np.zeros((n, len(cols))) for _, cols in signals]
    drec = [np.zeros((n, len(cols), n_dir)) for _, cols in signals]

    def propagate(w) -> None:
        participants[w.dst].set_inputs(w.dst_inputs, outputs[w.src][w.src_outputs])
        du[w.dst][w.dst_inputs] = dy[w.src][w.src_outputs]

    from toolkit.progress import Progress

    report = Progress(progress, f"{setup.path.name} with tangents", n)
    started = time.perf_counter()
    opened_list: list[Participant] = []
    try:
        for p, provider in zip(participants, providers):
            opened_list.append(p)
            p.open(t0, t0 + n * step_size)
            provider.reset()
        for k in range(n):
            t = t0 + k * step_size
            for i in order:
                for w in early.get(i, ()):
                    propagate(w)
                outputs[i] = participants[i].read(t)
                providers[i].outputs(t, du[i])
                dy[i] = providers[i].dy()
            for w in late:
                propagate(w)
            # a diagram whose inputs were set after its outputs were read (no feedthrough):
            # its next state and signals see the new inputs, as its values do
            for i in {w.dst for w in late}:
                if isinstance(providers[i], _DiagramTangent):
                    providers[i].outputs(t, du[i])
            for j, (i, cols) in enumerate(signals):
                p = participants[i]
                if isinstance(p, DiagramParticipant):
                    rec[j][k] = p.observe()[cols]
                    drec[j][k] = providers[i].dobserve()[cols]
                else:
                    rec[j][k] = outputs[i][cols]
                    drec[j][k] = dy[i][cols]
            for i, p in enumerate(participants):
                prov = providers[i]
                if isinstance(prov, _MeTangent):
                    prov.step_tangent(t, step_size, du[i])
                else:
                    prov.step()
                events = len(p.events)
                p.step(t, step_size)
                if len(p.events) > events:
                    when, what = p.events[events]
                    raise SensitivityError(
                        f"participant {p.name!r}: a {what} event at t = {when:.9g} s; the "
                        "derivative through an event is not propagated: differentiate a run "
                        "without events")
            report(k + 1, final=k + 1 == n)
    except FmiError as exc:
        raise SensitivityError(f"{setup.path.name}: {exc}") from None
    finally:
        for p in reversed(opened_list):
            p.close()
    cost.seconds = time.perf_counter() - started
    if time_plain_run:
        from toolkit.fmi.connections import run_master

        started = time.perf_counter()
        run_master(opened, progress=False)
        cost.plain_seconds = time.perf_counter() - started

    times = t0 + np.arange(n, dtype=float) * step_size
    values = np.zeros(len(metrics))
    gradient = np.zeros((len(metrics), n_dir))
    for j, metric in enumerate(metrics):
        values[j], seed = metric.evaluate(rec[j], step_size, times)
        gradient[j] = np.einsum("kc,kcd->d", seed, drec[j])
    return CosimSensitivity(setup.path.name, tuple(metrics), tuple(c[2] for c in chosen),
                            tuple(c[3] for c in chosen), np.array([c[4] for c in chosen]),
                            values, gradient, "forward", Counts(step=n, tangent=n, passes=1),
                            cost=cost)


def plain_metrics(opened, metrics: Sequence[str | Metric]) -> tuple[np.ndarray, object]:
    """Every metric of a plain co-simulation of ``opened`` (:func:`toolkit.fmi.cosim.cosimulate`,
    no tangents) and the result, whose signals are the metrics' signals."""
    from toolkit.fmi.cosim import cosimulate

    metrics = [parse_metric(m) for m in metrics]
    participants = opened.participants
    record = {}
    for m in metrics:
        _metric_signal(participants, m)
        who, _, ref = m.signal.partition(".")
        record[m.signal] = (who, ref)
    s = opened.setup
    res = cosimulate(participants, opened.connections, step_size=s.step_size,
                     duration=s.duration, t0=s.start_time, progress=False, record=record)
    values = np.array([m.evaluate(np.asarray(res[m.signal]).reshape(len(res), -1), s.step_size,
                                  res.time)[0] for m in metrics])
    return values, res


def metric_of_run(opened, metric: str | Metric, parameters: dict[str, float]) -> float:
    """The metric of a plain co-simulation of ``opened`` with the diagram parameters
    ``{participant.block.param: value}`` set, for central differences; the parameters are
    restored afterwards."""
    chosen = _parameters(opened.participants, list(parameters))
    with _ParametersSet(opened, chosen, [parameters[c[2]] for c in chosen]):
        return float(plain_metrics(opened, [metric])[0][0])


class _ParametersSet:
    """Within the block the chosen diagram parameters hold ``values``; restored after."""

    def __init__(self, opened, chosen, values):
        self.participants = opened.participants
        self.chosen, self.values = chosen, np.asarray(values, dtype=float).ravel()

    def __enter__(self):
        self.saved = {i: self.participants[i].p.copy() for i, *_ in self.chosen}
        for (i, index, *_), value in zip(self.chosen, self.values):
            self.participants[i].p[index] = value

    def __exit__(self, *exc):
        for i, values in self.saved.items():
            self.participants[i].p = values


# ------------------------------------------------------------------------------- tuning
def is_connection_file(path) -> bool:
    """Whether ``path`` is a connection file (a TOML file with ``[[participant]]`` tables)."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".toml" or not path.is_file():
        return False
    try:
        return "participant" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, OSError):
        return False


class CosimRun:
    """A co-simulation as a run that :mod:`toolkit.tune` optimises: its parameters are the
    runtime parameters of its diagram participants, ``participant.block.param``; ``p`` their
    values, one vector in participant order."""

    def __init__(self, opened, name: str):
        self.opened, self.name = opened, name
        self.offsets = {}
        start, parts = 0, []
        for i, q in enumerate(opened.participants):
            if isinstance(q, DiagramParticipant):
                self.offsets[i] = start
                start += q.p.size
                parts.append(q.p)
        self.p = np.concatenate(parts) if parts else np.zeros(0)

    def select(self, names: Sequence[str]):
        """The :class:`~toolkit.sensitivity.Selection` of ``names`` (indices into :attr:`p`)."""
        from toolkit.sensitivity.run import Selection

        chosen = _parameters(self.opened.participants, [names] if isinstance(names, str)
                             else list(names))
        return Selection(tuple(c[2] for c in chosen),
                         np.array([self.offsets[c[0]] + c[1] for c in chosen], dtype=np.intp),
                         tuple(c[3] for c in chosen))

    def derivatives(self, metrics, selection) -> "CosimDerivatives":
        return CosimDerivatives(self, metrics, selection)


class CosimDerivatives:
    """What :class:`toolkit.tune.Problem` asks of a run's derivatives, for a co-simulation:
    metric values (plain runs) and gradients (forward mode, :func:`cosim_sensitivity`)."""

    def __init__(self, run: CosimRun, metrics, selection):
        self.run = run
        self.metrics = [parse_metric(m) for m in metrics]
        self.selection = selection
        self.chosen = _parameters(run.opened.participants, list(selection.names))
        for m in self.metrics:
            _metric_signal(run.opened.participants, m)

    def full_parameters(self, theta) -> np.ndarray:
        p = self.run.p.copy()
        p[self.selection.index] = np.asarray(theta, dtype=float).ravel()
        return p

    def values(self, theta=None) -> np.ndarray:
        theta = self.run.p[self.selection.index] if theta is None else theta
        with _ParametersSet(self.run.opened, self.chosen, theta):
            return plain_metrics(self.run.opened, self.metrics)[0]

    def result(self, theta, metrics=None):
        """``({metric text: value}, SimResult)`` of a plain run at ``theta``, of ``metrics``
        (default: the engine's)."""
        metrics = [parse_metric(m) for m in (metrics or self.metrics)]
        with _ParametersSet(self.run.opened, self.chosen, theta):
            values, res = plain_metrics(self.run.opened, metrics)
        return dict(zip((m.text for m in metrics), map(float, values))), res

    def evaluate(self, functions, theta=None, *, mode: str = "auto"):
        """``(metric values, F, ∂F/∂θ, "forward")`` of the scalars ``F_r = Σ_i w_ri ·
        metric_i`` (as :meth:`toolkit.sensitivity.RunDerivatives.evaluate`)."""
        if mode == "adjoint":
            raise SensitivityError("a co-simulation is differentiated in forward mode; set "
                                   "mode = \"forward\" or \"auto\"")
        theta = self.run.p[self.selection.index] if theta is None else theta
        with _ParametersSet(self.run.opened, self.chosen, theta):
            sens = cosim_sensitivity(self.run.opened, self.metrics, list(self.selection.names))
        weights = np.zeros((len(functions), len(self.metrics)))
        for r, fw in enumerate(functions):
            for i, w in (fw.items() if isinstance(fw, dict) else enumerate(fw)):
                weights[r, i] = w
        return sens.values, weights @ sens.values, weights @ sens.gradient, "forward"


__all__ = ["cosim_sensitivity", "CosimSensitivity", "GradientCost", "metric_of_run",
           "plain_metrics", "is_connection_file", "CosimRun", "CosimDerivatives"]
