"""Linearization and trim of models and diagrams from CasADi's exact Jacobians.

::

    lin = linearize(plant, {"theta": 0.0}, {"F": 0.0})    # continuous time: dx/dt = A dx + B du
    lin.A, lin.B, lin.C, lin.D, lin.states, lin.inputs, lin.outputs, lin.poles()
    point = trim(plant, fix={"F": 0.0}, x0={"theta": 0.1})  # find the rest so that dx/dt = 0
    lin = linearize(plant, point.x, point.u, point.p)
    sys = lin.to_control()                                 # python-control StateSpace, names kept
    write_figures(lin, "build/linear")                     # poles/zeros, step response, Bode

A finalized :class:`~toolkit.model.Model` is linearized in continuous time from its ``ode`` and
``out`` expressions (order ``(t, x, u, p)``): ``A = ∂ẋ/∂x``, ``B = ∂ẋ/∂u``, ``C = ∂y/∂x``,
``D = ∂y/∂u``. A :class:`~toolkit.diagram.Diagram` (or its :class:`~toolkit.diagram.FlatDiagram`)
is linearized as the sampled system it is: ``A = ∂x_next/∂x`` and ``B = ∂x_next/∂u`` of one step
(zero-order hold on the inputs, the diagram's own integrator), ``C`` and ``D`` of the outputs at
the sample, with the sample time recorded. The Jacobians are CasADi's algorithmic derivatives,
exact to round-off; at a kink of a non-smooth block (saturation, switch, min/max) they are the
derivative of the branch active at the point.

States, inputs and parameters are given as full vectors or as ``{name: value}`` mappings; what
is not given takes the declared start values (states, inputs) and the current parameter values.
Python-control is an optional extra (``pip install 'toolkit[control]'``): everything but
:meth:`LinearSystem.to_control`, :meth:`LinearSystem.zeros` and :func:`write_figures` works
without it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import casadi as ca
import numpy as np

from toolkit.errors import LinearizationError
from toolkit.system import System, as_system, unknown_name

#: The optional extra that provides python-control, as ``pip install`` spells it.
CONTROL_EXTRA = "pip install 'toolkit[control]'  (control>=0.10,<0.11)"

#: Default largest |residual| accepted as an equilibrium by :func:`trim` (units of ẋ for a model,
#: of the state for a diagram's x_next - x).
TRIM_TOLERANCE = 1e-9


# ------------------------------------------------------------------------------------ systems
def _system(system) -> System:
    """The :class:`~toolkit.system.System` to linearize (errors as :class:`LinearizationError`)."""
    return as_system(system, error=LinearizationError, purpose="linearize")


def _unknown(owner: str, what: str, name: str, names, hint: str = "",
             plural: str | None = None) -> LinearizationError:
    return unknown_name(owner, what, name, names, LinearizationError, hint, plural)


def _numbers(fn: ca.Function, *args) -> list[np.ndarray]:
    return [np.asarray(r.full(), dtype=float) for r in fn.call(list(args))]


def split_point(system, values: Mapping[str, float]) -> tuple[dict, dict]:
    """``{name: value}`` of states and inputs mixed -> ``(states, inputs)`` mappings for
    :func:`linearize` and :func:`trim`; a parameter or an unknown name raises
    :class:`LinearizationError`."""
    sys = _system(system)
    states: dict[str, float] = {}
    inputs: dict[str, float] = {}
    for key, value in values.items():
        axis = sys.axis_of(key)
        if axis is sys.states:
            states[key] = value
        elif axis is sys.inputs:
            inputs[key] = value
        elif axis is sys.parameters:
            raise LinearizationError(f"{sys.owner}: {key!r} is a parameter, not a state or "
                                     "input; give parameter values separately (p, --params)")
        else:
            raise _unknown(sys.owner, "state or input", key,
                           sys.states.names + sys.inputs.names, "", "states and inputs")
    return states, inputs


# ------------------------------------------------------------------------------ linearization
@dataclass(frozen=True, eq=False)
class LinearSystem:
    """A linearization ``(A, B, C, D)`` about an operating point, with every name and unit.

    Continuous time (``sample_time is None``): ``d(δx)/dt = A δx + B δu``, ``δy = C δx + D δu``.
    Discrete time (a diagram; ``sample_time`` [s]): ``δx[k+1] = A δx[k] + B δu[k]``,
    ``δy[k] = C δx[k] + D δu[k]``. ``δ`` is the deviation from the operating point ``x0, u0``
    at parameters ``p`` and time ``t`` [s]; ``y0`` are the outputs there and ``residual`` is
    ``ẋ`` (continuous) or ``x_next - x0`` (discrete), zero at an equilibrium.
    """

    name: str
    kind: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    p: np.ndarray
    y0: np.ndarray
    residual: np.ndarray
    t: float = 0.0
    sample_time: float | None = None

    @property
    def is_discrete(self) -> bool:
        """True for a sampled system (a diagram's step), False for continuous time."""
        return self.sample_time is not None

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A`` (1/s in continuous time; z-plane values in discrete time),
        sorted by real part, then imaginary part."""
        ev = np.linalg.eigvals(self.A) if self.A.size else np.zeros(0, dtype=complex)
        return np.asarray(sorted(ev, key=lambda z: (z.real, z.imag)), dtype=complex)

    def is_stable(self) -> bool:
        """Asymptotic stability of the linearization: Re(pole) < 0, or |pole| < 1 if sampled."""
        poles = self.poles()
        return bool(np.all(np.abs(poles) < 1.0) if self.is_discrete else np.all(poles.real < 0))

    def to_control(self):
        """This system as a python-control ``StateSpace`` with the state, input and output names.

        Python-control refuses ``.`` in signal names, so ``plant.F`` becomes ``plant_F``; a
        sampled system gets ``dt = sample_time``. Needs the optional extra (see CONTROL_EXTRA).
        """
        control = _import_control()
        if not self.inputs or not self.outputs:
            missing = "inputs" if not self.inputs else "outputs"
            raise LinearizationError(
                f"{self.kind} {self.name}: the linearization has no {missing}, and python-"
                f"control's StateSpace needs at least one; "
                + ("add an Inport or input" if missing == "inputs" else
                   "declare an output or choose outputs=[...] (states or signals)"))
        return control.StateSpace(
            self.A, self.B, self.C, self.D, dt=self.sample_time if self.is_discrete else 0,
            states=control_names(self.states), inputs=control_names(self.inputs),
            outputs=control_names(self.outputs), name=self.name)

    def zeros(self) -> np.ndarray:
        """Transmission zeros (python-control; square systems: as many inputs as outputs)."""
        if len(self.inputs) != len(self.outputs):
            raise LinearizationError(
                f"{self.kind} {self.name}: zeros need as many inputs as outputs, this "
                f"linearization has {len(self.inputs)} inputs and {len(self.outputs)} outputs; "
                "choose outputs=[...] to make it square")
        return np.asarray(self.to_control().zeros(), dtype=complex)

    def text(self) -> str:
        """The matrices with row and column names, the operating point and the poles."""
        if self.is_discrete:
            head = (f"linearization of {self.kind} {self.name} at t = {self.t:g} s, sampled "
                    f"every {self.sample_time:g} s: dx[k+1] = A dx[k] + B du[k], "
                    "dy[k] = C dx[k] + D du[k]")
            res_name = "x_next - x"
        else:
            head = (f"linearization of {self.kind} {self.name} at t = {self.t:g} s, continuous "
                    "time: d(dx)/dt = A dx + B du, dy = C dx + D du")
            res_name = "dx/dt"
        lines = [head, "operating point:"]
        for what, names, units, vals in (("state", self.states, self.state_units, self.x0),
                                         ("input", self.inputs, self.input_units, self.u0)):
            for n, unit, v in zip(names, units, vals):
                lines.append(f"  {what:<6} {n} = {v:.6g}" + (f" {unit}" if unit else ""))
        res = float(np.max(np.abs(self.residual))) if self.residual.size else 0.0
        lines.append(f"  max |{res_name}| = {res:.3g}"
                     + ("" if res <= TRIM_TOLERANCE else
                        "  (not an equilibrium: the linearization holds along a trajectory "
                        "through this point; use trim to find one)"))
        for label, mat, rows, cols in (("A", self.A, self.states, self.states),
                                       ("B", self.B, self.states, self.inputs),
                                       ("C", self.C, self.outputs, self.states),
                                       ("D", self.D, self.outputs, self.inputs)):
            lines += ["", f"{label} ({len(rows)} x {len(cols)}):", *_matrix_lines(mat, rows, cols)]
        poles = self.poles()
        if self.is_stable():
            verdict = "stable: all |z| < 1" if self.is_discrete else "stable: all Re < 0"
        else:
            verdict = "not stable: some |z| >= 1" if self.is_discrete else \
                "not stable: some Re >= 0"
        lines += ["", f"poles ({verdict}):" if poles.size else "poles: none"]
        lines += [f"  {_complex_text(z)}" for z in poles]
        return "\n".join(lines)


def _matrix_lines(mat: np.ndarray, rows: Sequence[str], cols: Sequence[str]) -> list[str]:
    if not rows or not cols:
        return ["  (empty)"]
    cells = [[f"{v + 0.0:.6g}" for v in row] for row in mat]  # + 0.0: no "-0"
    width = max([len(c) for c in cols] + [len(c) for r in cells for c in r])
    label = max(len(r) for r in rows)
    out = ["  " + " " * label + "".join(f"  {c:>{width}}" for c in cols)]
    out += ["  " + f"{r:<{label}}" + "".join(f"  {c:>{width}}" for c in cells[i])
            for i, r in enumerate(rows)]
    return out


def _complex_text(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.6g}j"


def control_names(names: Sequence[str]) -> list[str]:
    """Names as python-control accepts them: ``.`` becomes ``_``; a clash gets a ``_2`` suffix."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        base = n.replace(".", "_")
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}_{seen[base]}")
    return out


def _import_control():
    try:
        import control
    except ImportError:
        raise LinearizationError(
            f"python-control is not installed; install the optional extra: {CONTROL_EXTRA}"
        ) from None
    return control


def linearize(system, x0=None, u0=None, p=None, *, outputs: Sequence[str] | None = None,
              t: float = 0.0) -> LinearSystem:
    """Linearize a finalized Model (continuous time) or a Diagram / FlatDiagram (sampled).

    ``x0`` states, ``u0`` inputs and ``p`` parameters: full vectors or ``{name: value}``; what is
    not given takes the start values and the current parameter values. A diagram's names are its
    layout keys (``"plant.x"``, ``"plant.x[0]"``, ``"k.k"``). ``outputs`` picks the rows of C and
    D by name (a model's outputs or states; a diagram's Outports, block signals such as
    ``"x.y"`` or states); default: all outputs. ``t`` is the time [s] of the point. Raises
    :class:`LinearizationError` naming an unknown state, input, parameter or output.
    """
    sys = _system(system)
    x, u, pv = sys.vectors(x0, u0, p, LinearizationError)
    jac, out_names, out_units = sys.jacobians(outputs, LinearizationError)
    A, B, C, D, f0, y0 = _numbers(jac, float(t), x, u, pv)
    for label, mat in (("A", A), ("B", B), ("C", C), ("D", D)):
        if not np.all(np.isfinite(mat)):
            raise LinearizationError(
                f"{sys.owner}: the Jacobian {label} is not finite at this point (an expression "
                "is not differentiable there, e.g. sqrt(0) or a division by zero); move the "
                "operating point")
    residual = f0.ravel() - (x if sys.sample_time is not None else 0.0)
    return LinearSystem(
        name=sys.name, kind=sys.kind, A=A, B=B, C=C, D=D,
        states=sys.states.names, inputs=sys.inputs.names, outputs=tuple(out_names),
        state_units=sys.states.units, input_units=sys.inputs.units,
        output_units=tuple(out_units), x0=x, u0=u, p=pv, y0=y0.ravel(),
        residual=np.asarray(residual, dtype=float), t=float(t), sample_time=sys.sample_time)


# ----------------------------------------------------------------------------------- trim
@dataclass(frozen=True, eq=False)
class OperatingPoint:
    """An equilibrium found by :func:`trim`: states ``x``, inputs ``u``, parameters ``p``.

    ``residual`` is ``ẋ`` (model) or ``x_next - x`` (diagram) there; ``fixed`` names what was
    held; ``method`` is ``"newton"`` (square: CasADi's rootfinder), ``"ipopt"`` (nlpsol) or
    ``"none"`` (everything fixed).
    """

    name: str
    kind: str
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    t: float
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    residual: np.ndarray
    fixed: tuple[str, ...]
    method: str

    def values(self) -> dict[str, float]:
        """``{name: value}`` of every state and input."""
        return dict(zip(self.states + self.inputs, map(float, np.concatenate([self.x, self.u]))))

    def text(self) -> str:
        """One line per state and input (``fixed`` or ``found``) and the residual."""
        res = float(np.max(np.abs(self.residual))) if self.residual.size else 0.0
        lines = [f"equilibrium of {self.kind} {self.name} at t = {self.t:g} s ({self.method}; "
                 f"max |residual| = {res:.3g}); fixed: {', '.join(self.fixed) or 'nothing'}"]
        fixed_rows = set(self.fixed)
        for what, names, units, vals in (("state", self.states, self.state_units, self.x),
                                         ("input", self.inputs, self.input_units, self.u)):
            for n, unit, v in zip(names, units, vals):
                how = "fixed" if n in fixed_rows else "found"
                lines.append(f"  {what:<6} {n} = {v:.9g}" + (f" {unit}" if unit else "")
                             + f"  ({how})")
        return "\n".join(lines)


def trim(system, fix: Mapping[str, float | None] | Iterable[str] = (), x0=None, u0=None,
         p=None, *, t: float = 0.0, tol: float = TRIM_TOLERANCE) -> OperatingPoint:
    """Find an equilibrium: hold the states and inputs named in ``fix``, solve for the rest.

    The equations are ``ẋ = 0`` for a model and ``x_next = x`` for a diagram's step at time
    ``t`` [s]. ``fix`` is a list of names (held at their value in ``x0``/``u0``, else the start
    value) or ``{name: value}`` (``None`` keeps that value). ``x0``, ``u0`` are also the initial
    guess of the unknowns; ``p`` the parameters. As many unknowns as states: Newton's method
    (CasADi's rootfinder), falling back to least squares with IPOPT if Newton fails; more
    unknowns than states: the equilibrium nearest the guess (IPOPT, declared bounds respected);
    fewer: least squares. Raises :class:`LinearizationError` when no point with
    ``max |residual| <= tol`` is found, reporting the smallest residual and where it is.
    """
    sys = _system(system)
    x, u, pv = sys.vectors(x0, u0, p, LinearizationError)
    nx = sys.states.size
    guess = np.concatenate([x, u])
    names = sys.states.names + sys.inputs.names
    held = np.zeros(guess.size, dtype=bool)
    if isinstance(fix, str):
        fix = [fix]  # one name, not its letters
    fix_items = fix.items() if isinstance(fix, Mapping) else ((n, None) for n in fix)
    fixed_names: list[str] = []
    for key, value in fix_items:
        key = str(key)
        axis = sys.axis_of(key)
        if axis is sys.parameters:
            raise LinearizationError(f"{sys.owner}: {key!r} is a parameter, not a state or "
                                     "input; parameters are always held: set its value with p")
        if axis is None:
            raise _unknown(sys.owner, "state or input", key, names, "", "states and inputs")
        a, b = axis.locate(key, sys.owner, LinearizationError)
        offset = 0 if axis is sys.states else nx
        if value is not None:
            v = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
            if v.size != b - a:
                raise LinearizationError(f"{sys.owner}: fixed {axis.what} {key!r} is {b - a} "
                                         f"wide, got {v.size} value(s)")
            guess[offset + a:offset + b] = v
        held[offset + a:offset + b] = True
        fixed_names += list(names[offset + a:offset + b])
    free = np.flatnonzero(~held)

    z = ca.SX(ca.DM(guess))
    zf = ca.SX.sym("z", free.size)
    for k, i in enumerate(free):
        z[int(i)] = zf[k]
    f = sys.evaluate(float(t), z[:nx], z[nx:], pv)[0]
    residual = f - z[:nx] if sys.sample_time is not None else f
    res_fn = ca.Function("trim_residual", [zf], [residual])

    lower = np.concatenate([sys.states.lower, sys.inputs.lower])[free]
    upper = np.concatenate([sys.states.upper, sys.inputs.upper])[free]
    start = np.clip(guess[free], lower, upper)
    method = "none"
    if free.size:
        solution, method = _solve(res_fn, zf, residual, start, lower, upper, nx, tol, sys.owner)
        guess[free] = solution
    final = _numbers(res_fn, guess[free])[0].ravel()
    worst = float(np.max(np.abs(final))) if final.size else 0.0
    if not np.isfinite(worst) or worst > tol:
        eq = "x_next - x" if sys.sample_time is not None else "der"
        k = int(np.nanargmax(np.abs(final))) if np.isfinite(worst) else 0
        values = [f"{n}={v:.6g}" for n, v in zip(names, guess)]
        point = ", ".join(values[:12]) + (f", … ({len(values) - 12} more)" if len(values) > 12
                                          else "")
        raise LinearizationError(
            f"{sys.owner}: no equilibrium found with {', '.join(fixed_names) or 'nothing'} "
            f"fixed: the smallest residual found is {worst:.3g} > tol {tol:g}, largest in "
            f"{eq}({sys.states.names[k]}), at {point}; fix other variables, change the fixed "
            "values or give a better guess")
    return OperatingPoint(
        name=sys.name, kind=sys.kind, x=guess[:nx].copy(), u=guess[nx:].copy(), p=pv,
        t=float(t), states=sys.states.names, inputs=sys.inputs.names,
        state_units=sys.states.units, input_units=sys.inputs.units, residual=final,
        fixed=tuple(fixed_names), method=method)


def _solve(res_fn: ca.Function, zf: ca.SX, residual: ca.SX, start: np.ndarray,
           lower: np.ndarray, upper: np.ndarray, nx: int, tol: float,
           owner: str) -> tuple[np.ndarray, str]:
    """The free unknowns: Newton when square (IPOPT as fallback), IPOPT otherwise."""
    quiet = {"show_eval_warnings": False}
    jac = ca.Function("trim_jacobian", [zf], [ca.jacobian(residual, zf)])
    # Newton only from a regular start: at a singular Jacobian (a free variable the equations do
    # not see, or a fold) its first step is infinite; least squares handles those points.
    if zf.numel() == nx and np.linalg.matrix_rank(_numbers(jac, start)[0]) == nx:
        newton = ca.rootfinder("trim_newton", "newton", res_fn,
                               {"abstol": tol * 1e-3, "max_iter": 100, "error_on_fail": False,
                                **quiet})
        try:
            z = np.asarray(newton(start).full(), dtype=float).ravel()
        except RuntimeError:
            z = np.full(start.size, np.nan)
        res = _numbers(res_fn, z)[0] if np.all(np.isfinite(z)) else np.array([np.inf])
        if np.all(np.isfinite(res)) and np.max(np.abs(res), initial=0.0) <= tol \
                and np.all(z >= lower) and np.all(z <= upper):
            return z, "newton"
    if zf.numel() > nx:
        # Underdetermined: of all equilibria, the one nearest the guess (scaled by its size).
        scale = np.maximum(1.0, np.abs(start))
        nlp = {"x": zf, "f": 0.5 * ca.sumsqr((zf - start) / scale), "g": residual}
        bounds = {"lbg": np.zeros(nx), "ubg": np.zeros(nx)}
    else:
        nlp = {"x": zf, "f": 0.5 * ca.sumsqr(residual)}
        bounds = {}
    opts = {**quiet, "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            "ipopt.tol": tol * 1e-3, "ipopt.constr_viol_tol": tol * 1e-1, "ipopt.max_iter": 500}
    try:
        solver = ca.nlpsol("trim_nlp", "ipopt", nlp, opts)
        sol = solver(x0=start, lbx=lower, ubx=upper, **bounds)
    except RuntimeError as exc:
        raise LinearizationError(f"{owner}: the equilibrium search failed in IPOPT: "
                                 f"{str(exc).splitlines()[-1]}") from None
    return np.asarray(sol["x"].full(), dtype=float).ravel(), "ipopt"


# ---------------------------------------------------------------------------------- figures
def write_figures(lin: LinearSystem, out: Path | str, *,
                  formats: Sequence[str] = ("png",)) -> list[Path]:
    """Pole-zero map, step response and Bode plot of ``lin`` into the folder ``out``.

    Files ``<name>_poles_zeros``, ``<name>_step`` and ``<name>_bode`` (each format). Zeros are
    drawn for square systems (python-control computes them only there without slycot). Needs
    the optional python-control extra. A system without inputs or outputs has no step response
    nor frequency response: only its pole map is drawn (:func:`figures_skipped` says why).
    Returns the written paths.
    """
    from toolkit.viz import plots

    out = Path(out)
    kind = f"sampled, Ts = {lin.sample_time:g} s" if lin.is_discrete else "continuous time"
    if figures_skipped(lin):
        return list(plots.pole_zero_map(
            lin.poles(), None, path=out / f"{lin.name}_poles_zeros", discrete=lin.is_discrete,
            title=f"{lin.name}: poles ({kind})", formats=formats).paths)
    control = _import_control()
    sys = lin.to_control()
    zeros = lin.zeros() if len(lin.inputs) == len(lin.outputs) else None
    in_labels = [_label(n, u) for n, u in zip(lin.inputs, lin.input_units)]
    out_labels = [_label(n, u) for n, u in zip(lin.outputs, lin.output_units)]
    step = control.step_response(sys, T=_unstable_horizon(lin), squeeze=False)
    freq = control.frequency_response(sys, squeeze=False)
    written = []
    written += plots.pole_zero_map(
        lin.poles(), zeros, path=out / f"{lin.name}_poles_zeros", discrete=lin.is_discrete,
        title=f"{lin.name}: poles and zeros ({kind})", formats=formats).paths
    written += plots.step_response_grid(
        np.asarray(step.time), np.asarray(step.outputs), out_labels, in_labels,
        path=out / f"{lin.name}_step", discrete=lin.is_discrete,
        title=f"{lin.name}: step responses ({kind})", formats=formats).paths
    written += plots.bode_plot(
        np.asarray(freq.omega), np.asarray(freq.magnitude), np.asarray(freq.phase),
        list(lin.outputs), list(lin.inputs), path=out / f"{lin.name}_bode",
        nyquist=np.pi / lin.sample_time if lin.is_discrete else None,
        title=f"{lin.name}: Bode plot ({kind})", formats=formats).paths
    return written


def figures_skipped(lin: LinearSystem) -> str | None:
    """Why :func:`write_figures` draws no step response and Bode plot of ``lin`` (one line), or
    None when it draws them."""
    if lin.inputs and lin.outputs:
        return None
    missing = "inputs" if not lin.inputs else "outputs"
    return (f"step response and Bode plot skipped: {lin.kind} {lin.name} has no {missing} "
            f"(they need at least one{' Inport or input' if missing == 'inputs' else ' output'});"
            " the matrices, poles and pole map are written")


def _unstable_horizon(lin: LinearSystem) -> float | None:
    """Final time [s] of a step response that grows about e^5-fold, for an unstable system
    (python-control's automatic horizon runs it up to 1e13); None (automatic) otherwise."""
    poles = lin.poles()
    if lin.is_discrete:
        growth = np.log(np.max(np.abs(poles), initial=0.0)) / lin.sample_time
    else:
        growth = np.max(poles.real, initial=0.0)
    if growth <= 1e-9:
        return None
    t_final = 5.0 / growth
    return max(round(t_final / lin.sample_time), 10) * lin.sample_time if lin.is_discrete \
        else t_final


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


__all__ = ["linearize", "trim", "write_figures", "figures_skipped", "split_point", "LinearSystem",
           "OperatingPoint", "control_names", "CONTROL_EXTRA", "TRIM_TOLERANCE"]
