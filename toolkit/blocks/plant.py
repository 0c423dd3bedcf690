"""PlantBlock: a finalized :class:`toolkit.model.Model` as a continuous block of a diagram.

* Continuous state ``x``: the model's states in model order, initial values from their start
  values (override with ``x0=``), one unit and label per component.
* Inputs: by default one vector port ``u`` holding every model input in model order; or groups,
  ``inputs={"tau": ["tau_R", "tau_L"]}``, which must cover every model input exactly once.
* Outputs: by default one vector port ``y`` holding every model output; or groups,
  ``outputs={"Z": ["x_task", "y_task", "phi"], "q": ["x", "y", "phi", "theta_R", "theta_L"]}``,
  each naming model outputs or states (a state read out has no feedthrough). Groups may overlap
  and need not cover everything. A group given as :class:`PortSpec` also sets component labels
  and a description.
* Feedthrough of each output port is read from the sparsity of the model's ``dy/du``
  (``out_jac``): an output port depends on an input port only where that block of ``dy/du`` is
  structurally non-zero.
* Parameters: one scalar block parameter per model parameter, same name and unit, default value
  from the model (as set by ``with_parameters``); tunable at run time.

The plant's inputs driven by sampled blocks are held over each sample (zero-order hold) while its
states are integrated by the diagram's fixed-step integrator, or by a variable-step solver
(``simulate(..., solver="dopri5")``), which also locates the model's events (``when``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence, Union

import casadi as ca
import numpy as np

from toolkit.blocks.base import Block, Context
from toolkit.errors import DiagramError
from toolkit.model import FinalizedModel
from toolkit.names import did_you_mean


@dataclass(frozen=True)
class PortSpec:
    """A port grouping model variables, with optional component ``labels`` and a description."""

    variables: tuple[str, ...]
    labels: tuple[str, ...] = ()
    description: str = ""

    def __init__(self, variables: Sequence[str], labels: Sequence[str] = (),
                 description: str = ""):
        object.__setattr__(self, "variables", tuple(variables))
        object.__setattr__(self, "labels", tuple(labels))
        object.__setattr__(self, "description", description)


PortGroups = Mapping[str, Union[Sequence[str], PortSpec]]


class PlantBlock(Block):
    """A continuous block wrapping ``model`` (a :class:`FinalizedModel`); see the module doc."""

    kind = "Plant"

    def __init__(self, name: str, model: FinalizedModel, *, inputs: PortGroups | None = None,
                 outputs: PortGroups | None = None,
                 x0: Mapping[str, float] | Sequence[float] | np.ndarray | None = None,
                 description: str = ""):
        super().__init__(name)
        if not isinstance(model, FinalizedModel):
            raise DiagramError(f"block {name!r}: PlantBlock needs a finalized model "
                               f"(Model(...).finalize()), got {type(model).__name__}")
        self.model = model
        self.description = description or model.description
        self._state_index = {v.name: v.index for v in model.states}
        self.add_continuous_state(
            "x", self._initial_state(x0), unit=tuple(v.unit for v in model.states),
            labels=tuple(v.name for v in model.states), description=f"states of {model.name}")
        self._input_ports = self._declare_inputs(inputs)
        self._output_ports = self._declare_outputs(outputs)
        for (pname, var), value in zip(model.parameters.items(), model.p):
            self.add_param(pname, value, unit=var.unit, description=var.description)

    # ---------------------------------------------------------------------------- declaration
    def _initial_state(self, x0) -> np.ndarray:
        m = self.model
        start = m.x0.copy()
        if x0 is None:
            return start
        if isinstance(x0, Mapping):
            for sname, value in x0.items():
                if sname not in self._state_index:
                    raise DiagramError(
                        f"block {self.name!r}: x0 names {sname!r}, which is not a state of "
                        f"model {m.name}" + did_you_mean(sname, self._state_index)
                        + f"; its states are {', '.join(self._state_index)}")
                start[self._state_index[sname]] = float(value)
            return start
        vec = np.asarray(x0, dtype=float).ravel()
        if vec.size != m.nx:
            raise DiagramError(f"block {self.name!r}: x0 has {vec.size} values but model "
                               f"{m.name} has {m.nx} states ({', '.join(self._state_index)})")
        return vec

    @staticmethod
    def _spec(group) -> PortSpec:
        if isinstance(group, PortSpec):
            return group
        if isinstance(group, str):
            return PortSpec([group])
        return PortSpec(list(group))

    def _declare_inputs(self, groups: PortGroups | None) -> dict[str, list[int]]:
        """Declare input ports; returns port -> model input indices."""
        m = self.model
        if groups is None:
            groups = {"u": [v.name for v in m.inputs]} if m.nu else {}
        index = {v.name: v.index for v in m.inputs}
        owner: dict[str, str] = {}
        ports = {}
        for port, group in groups.items():
            spec = self._spec(group)
            if not spec.variables:
                raise DiagramError(f"block {self.name!r}: input port {port!r} lists no inputs")
            for var in spec.variables:
                if var not in index:
                    raise DiagramError(
                        f"block {self.name!r}: input port {port!r} lists {var!r}, which is not "
                        f"an input of model {m.name}" + did_you_mean(var, index)
                        + f"; its inputs are {', '.join(index) or '(none)'}")
                if var in owner:
                    raise DiagramError(
                        f"block {self.name!r}: model input {var!r} is in both input ports "
                        f"{owner[var]!r} and {port!r}; put each input in exactly one port")
                owner[var] = port
            variables = [m.inputs[index[v]] for v in spec.variables]
            self.add_input(port, len(variables), unit=tuple(v.unit for v in variables),
                           labels=spec.labels or spec.variables,
                           description=spec.description)
            ports[port] = [index[v] for v in spec.variables]
        missing = [v for v in index if v not in owner]
        if missing:
            raise DiagramError(f"block {self.name!r}: model input(s) {', '.join(missing)} are in "
                               "no input port; add them to a group in inputs=")
        return ports

    def _declare_outputs(self, groups: PortGroups | None) -> dict[str, list[tuple[str, int]]]:
        """Declare output ports; returns port -> [("y"|"x", index)] per component."""
        m = self.model
        if groups is None:
            groups = {"y": [v.name for v in m.outputs]} if m.ny else {}
        out_index = {v.name: v.index for v in m.outputs}
        dy_du = m.feedthrough()
        ports = {}
        for port, group in groups.items():
            spec = self._spec(group)
            if not spec.variables:
                raise DiagramError(f"block {self.name!r}: output port {port!r} lists no variables")
            rows: list[tuple[str, int]] = []
            for var in spec.variables:
                if var in out_index:
                    rows.append(("y", out_index[var]))
                elif var in self._state_index:
                    rows.append(("x", self._state_index[var]))
                else:
                    known = list(out_index) + list(self._state_index)
                    raise DiagramError(
                        f"block {self.name!r}: output port {port!r} lists {var!r}, which is "
                        f"neither an output nor a state of model {m.name}"
                        + did_you_mean(var, known) + f"; choose from {', '.join(known)}")
            y_rows = [i for kind, i in rows if kind == "y"]
            depends = [inp for inp, cols in self._input_ports.items()
                       if any(dy_du.has_nz(r, c) for r in y_rows for c in cols)]
            var_units = [(m.outputs[i] if kind == "y" else m.states[i]).unit for kind, i in rows]
            self.add_output(port, len(rows), unit=tuple(var_units),
                            labels=spec.labels or spec.variables,
                            description=spec.description, depends_on=depends)
            ports[port] = rows
        return ports

    # ------------------------------------------------------------------------------ queries
    def input_variables(self, port: str) -> tuple[str, ...]:
        """The model input behind each component of input ``port``, in component order."""
        if port not in self._input_ports:
            raise DiagramError(f"block {self.name!r} has no input {port!r}"
                               + did_you_mean(port, self._input_ports))
        return tuple(self.model.inputs[i].name for i in self._input_ports[port])

    def output_variables(self, port: str) -> tuple[str, ...]:
        """The model output (or state) behind each component of output ``port``."""
        if port not in self._output_ports:
            raise DiagramError(f"block {self.name!r} has no output {port!r}"
                               + did_you_mean(port, self._output_ports))
        m = self.model
        return tuple((m.outputs[i] if kind == "y" else m.states[i]).name
                     for kind, i in self._output_ports[port])

    # -------------------------------------------------------------------------------- events
    def fixed_step_refusal(self) -> str | None:
        """Why a fixed-step (rk4) run cannot step this plant (None: it can): its model has
        events, which only a variable-step solver locates."""
        if not self.model.events:
            return None
        return (f"block {self.name!r}: model {self.model.name} has events "
                f"({', '.join(e.name for e in self.model.events)}); a diagram stepped with a "
                "fixed step cannot locate them: run it with a variable-step solver "
                "(solver='dopri5' or 'rodas4'), or integrate the model alone "
                "(toolkit.solvers.integrate)")

    def event_expressions(self, ctx: Context, fired: ca.SX) -> tuple[ca.SX, ca.SX]:
        """The model's event indicators at ``ctx`` and its states after an instant at which
        the events ``fired`` (1 each) fire, for a variable-step run of the diagram."""
        hy = self.model.hybrid()
        if hy.n_modes:
            raise DiagramError(f"block {self.name!r}: model {self.model.name} switches on "
                               f"{hy.n_modes} relation(s) (if_else on a comparison); in a "
                               "diagram only its declared events (when) are located: integrate "
                               "the model alone (toolkit.solvers.integrate)")
        sym = self.model.symbols
        args = [sym["t"], sym["x"], sym["u"], hy.p_ext]
        g = ca.Function("g", args, [hy.g])
        x_plus = ca.Function("x_plus", args + [hy.fired], [hy.x_plus])
        x, u, p = self._model_args(ctx)
        return g(ctx.t, x, u, p), x_plus(ctx.t, x, u, p, fired)

    # ------------------------------------------------------------------------------ behaviour
    def _model_args(self, ctx: Context) -> tuple[ca.SX, ca.SX, ca.SX]:
        u = [None] * self.model.nu
        for port, cols in self._input_ports.items():
            for k, col in enumerate(cols):
                u[col] = ctx.u[port][k]
        u_vec = ca.vertcat(*u) if u else ca.SX(0, 1)
        p_vec = ca.vertcat(*(ctx.p[n] for n in self.model.parameters)) if self.params \
            else ca.SX(0, 1)
        return ctx.xc["x"], u_vec, p_vec

    def output(self, ctx: Context) -> dict[str, ca.SX]:
        x, u, p = self._model_args(ctx)
        y = self.model.out(ctx.t, x, u, p) if self.model.ny else ca.SX(0, 1)
        source = {"x": x, "y": y}
        return {port: ca.vertcat(*(source[kind][i] for kind, i in rows))
                for port, rows in self._output_ports.items()}

    def derivative(self, ctx: Context) -> dict[str, ca.SX]:
        x, u, p = self._model_args(ctx)
        return {"x": self.model.ode(ctx.t, x, u, p)}


__all__ = ["PlantBlock", "PortSpec"]
