"""Where a step's derivative is one-sided: its non-smooth operations per block."""

from __future__ import annotations

import casadi as ca

from toolkit.diagram import Diagram, FlatDiagram


NONSMOOTH_OPS = {
    ca.OP_FMIN: "min/max", ca.OP_FMAX: "min/max", ca.OP_IF_ELSE_ZERO: "switch (if_else)",
    ca.OP_FABS: "abs", ca.OP_SIGN: "sign", ca.OP_FLOOR: "rounding", ca.OP_CEIL: "rounding",
    ca.OP_FMOD: "modulo", ca.OP_REMAINDER: "modulo", ca.OP_COPYSIGN: "sign",
}


def _nonsmooth_in(fn: ca.Function) -> dict[str, int]:
    counts: dict[str, int] = {}
    for k in range(fn.n_instructions()):
        what = NONSMOOTH_OPS.get(fn.instruction_id(k))
        if what:
            counts[what] = counts.get(what, 0) + 1
    return counts


def nonsmooth_operations(diagram: Diagram | FlatDiagram) -> dict[str, dict[str, int]]:
    """Non-smooth operations (min/max, switches, abs, sign, rounding) per block of ``diagram``
    (a FlatDiagram: for the whole step, under its name): where its derivative is one-sided."""
    if isinstance(diagram, FlatDiagram):
        found = _nonsmooth_in(diagram.step)
        return {diagram.name: found} if found else {}
    out = {}
    for name, block in diagram.blocks.items():
        if not hasattr(block, "symbolic"):
            continue
        try:
            e = block.symbolic(diagram.sample_time)
        except Exception:  # noqa: BLE001 - an Inport and the like have nothing to scan
            continue
        exprs = [*e.outputs.values(), *e.updates.values(), *e.derivatives.values()]
        if not exprs:
            continue
        args = [e.t, *e.u.values(), *e.xd.values(), *e.xc.values(), *e.p.values()]
        found = _nonsmooth_in(ca.Function("scan", args, exprs, {"allow_free": True}))
        if found:
            out[name] = found
    return out
