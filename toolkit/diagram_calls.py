"""The step of a diagram with called blocks: an MX frame around SX stages (see ``Block.called``).

A called block's work is linear algebra on wide vectors (an Elman network's weights): inlined as
SX, every scalar operation would be a line of C. Its Function (MX, so ``mtimes`` is a loop) goes
into an MX step instead, and the rest of the diagram stays SX, generated in a few straight-line
stage Functions::

    stage 0 (SX): (t, x, u, p) -> inputs of the calls of wave 0
    the calls of wave 0, on slices of x and p (pointers into the vectors in C, no copies);
    a block's MX Function is expanded into the step's graph, any other Function is called
    stage 1 (SX): (t, x, u, p, outputs of wave 0) -> inputs of the calls of wave 1
    ...
    final stage (SX): (t, x, u, p, every call output) -> next inlined states, y, signals, and the
                      inputs of update-only calls
    update-only calls; x_next assembled in the state layout.

A call's wave is one more than that of the latest call its feedthrough inputs need. A block is
called once per sample when its other inputs (a learning flag) are known by then; when one of
them depends on its own outputs or on a later call, it is called twice: in its wave for the
outputs, with those inputs zero (they do not reach an output: ``depends_on``, checked), and after
the final stage for the next states. A stage recomputes the SX values an earlier stage computed
(the price of cutting the graph; small beside the calls).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca

from toolkit.errors import DiagramError

if TYPE_CHECKING:
    from toolkit.diagram import _Flattener


def _sx_stage(fl: "_Flattener", name: str, extra: list[ca.SX], outputs: list[ca.SX]
              ) -> ca.Function:
    stage = ca.Function(name, [fl.t, fl.x, fl.u, fl.p, *extra], outputs,
                        {"cse": True, "allow_free": True})
    if stage.has_free():
        names = ", ".join(sorted({s.name() for s in stage.free_sx()}))
        raise DiagramError(f"diagram {fl.d.name!r}: the step uses free symbols {names}; a block "
                           "created SX symbols outside its declared inputs/states/params")
    return stage


def check_block_function(block, f: ca.Function) -> None:
    """Refuse a Function whose inputs and outputs are not those :meth:`Block.function` names:
    ``t``, the block's inputs, states and parameters; its outputs, then its next states."""
    want_in = {"t": 1, **{n: q.width for n, q in block.inputs.items()},
               **{n: q.width for n, q in block.discrete_states.items()},
               **{n: q.width for n, q in block.params.items()}}
    want_out = [*((n, q.width) for n, q in block.outputs.items()),
                *((n, q.width) for n, q in block.discrete_states.items())]
    got_in = dict(zip(f.name_in(), (f.numel_in(i) for i in range(f.n_in()))))
    got_out = list(zip(f.name_out(), (f.numel_out(i) for i in range(f.n_out()))))
    if got_in != want_in or got_out != want_out:
        raise DiagramError(
            f"block {block.name!r}: function() must map {list(want_in.items())} to {want_out} "
            f"((name, width) pairs), got {list(got_in.items())} to {got_out}")
    names_in = f.name_in()
    for k, out in enumerate(block.outputs):
        hidden = [i for i in block.inputs if i not in block.feedthrough(out)
                  and f.jac_sparsity(k, names_in.index(i)).nnz()]
        if hidden:
            raise DiagramError(
                f"block {block.name!r}: output {out!r} of function() depends directly on "
                f"input(s) {', '.join(hidden)} but declares depends_on="
                f"{list(block.feedthrough(out))}")


def step_with_calls(fl: "_Flattener", sig: dict, x_next_inline: dict) -> ca.Function:
    """The MX step ``(t, x, u, p) -> (x_next, y, signals)`` of flattener ``fl``.

    ``sig`` holds every signal as SX (a called block's outputs are its placeholders) and
    ``x_next_inline`` the next value of every state of an inlined block.
    """
    d, blocks, calls, ph = fl.d, fl.d.blocks, fl.calls, fl.placeholders
    for b, f in calls.items():
        check_block_function(blocks[b], f)
    lookup = lambda b, o: sig[(b, o)]  # noqa: E731
    inputs = {b: {i: fl._input(b, i, lookup) for i in blocks[b].inputs} for b in calls}
    own = {b: [ph[(b, o)] for o in blocks[b].outputs] for b in calls}
    every_own = ca.vertcat(*(s for b in calls for s in own[b]))
    owner = [b for b in calls for s in own[b] for _ in range(s.numel())]  # by element

    def needs(exprs) -> set[str]:
        """The calls whose outputs ``exprs`` depend on (one dependency sweep for all)."""
        exprs = [e for e in exprs if e.numel()]
        if not exprs or not owner:
            return set()
        return {owner[k] for k in ca.jacobian_sparsity(ca.vertcat(*exprs), every_own).get_col()}

    feedthrough = {b: [i for i in blk.inputs if any(i in blk.feedthrough(o) for o in blk.outputs)]
                   for b, blk in ((b, blocks[b]) for b in calls)}
    ft_needs = {b: needs([inputs[b][i] for i in feedthrough[b]]) for b in calls}
    wave: dict[str, int] = {}

    def wave_of(b: str, path: tuple = ()) -> int:
        if b in path:  # check() rejects algebraic loops; this is a safety net
            raise DiagramError(f"diagram {d.name!r}: algebraic loop through the called blocks "
                               + " -> ".join(path + (b,)))
        if b not in wave:
            wave[b] = 1 + max((wave_of(c, path + (b,)) for c in ft_needs[b]), default=-1)
        return wave[b]

    for b in calls:
        wave_of(b)
    once = {b: all(wave[c] < wave[b] for c in needs(list(inputs[b].values()))) for b in calls}

    T, X, U, P = (ca.MX.sym("t"), ca.MX.sym("x", fl.states.size), ca.MX.sym("u", fl.inputs.size),
                  ca.MX.sym("p", fl.params.size))
    results: dict[str, dict[str, ca.MX]] = {}

    def call(b: str, given: dict[str, ca.MX]) -> dict[str, ca.MX]:
        blk = blocks[b]
        args = {"t": T, **given}
        args.update({n: X[fl.states[f"{b}.{n}"].start:fl.states[f"{b}.{n}"].stop]
                     for n in blk.discrete_states})
        args.update({n: P[fl.params[f"{b}.{n}"].start:fl.params[f"{b}.{n}"].stop]
                     for n in blk.params})
        # An MX Function's graph joins the step's (its matrix operations stay loops): a call
        # would copy each output once more, 1.3 MB per network and sample at 400 neurons,
        # measured 1.2-1.5x slower. Any other Function (SX, external) is called.
        return calls[b].call(args, calls[b].is_a("MXFunction"))

    def stage_inputs(b: str, all_inputs: bool) -> list[tuple[str, ca.SX]]:
        blk = blocks[b]
        return [(i, inputs[b][i] if all_inputs or i in feedthrough[b]
                 else ca.SX.zeros(blk.inputs[i].width)) for i in blk.inputs]

    order = list(calls)
    for s in range(max(wave.values()) + 1):
        earlier = [b for b in order if wave[b] < s]
        members = [b for b in order if wave[b] == s]
        wanted = {b: stage_inputs(b, once[b]) for b in members}
        stage = _sx_stage(fl, f"{d.code_name}_stage{s}", [p for b in earlier for p in own[b]],
                          [e for b in members for _, e in wanted[b]])
        values = iter(stage.call([T, X, U, P] + [results[b][o] for b in earlier
                                                 for o in blocks[b].outputs]))
        for b in members:
            results[b] = call(b, {i: next(values) for i, _ in wanted[b]})

    # final stage: everything inlined, with every call's outputs known
    inline_states = [sl for sl in fl.states if sl.name.split(".", 1)[0] not in calls]
    late = [b for b in order if not once[b]]
    y = ca.vertcat(*(fl._input(sl.name, "u", lookup) for sl in fl.outputs)) \
        if len(fl.outputs) else ca.SX(0, 1)
    signals = ca.vertcat(*(sig[tuple(sl.name.split(".", 1))] for sl in fl.signals)) \
        if len(fl.signals) else ca.SX(0, 1)
    late_inputs = [(b, stage_inputs(b, True)) for b in late]
    final = _sx_stage(
        fl, f"{d.code_name}_stage{max(wave.values()) + 1}", [p for b in order for p in own[b]],
        [ca.vertcat(ca.SX(0, 1), *(x_next_inline[sl.name] for sl in inline_states)), y, signals,
         *(e for _, ins in late_inputs for _, e in ins)])
    x_inline, y_mx, signals_mx, *rest = final.call(
        [T, X, U, P] + [results[b][o] for b in order for o in blocks[b].outputs])
    rest = iter(rest)
    next_states = {b: results[b] for b in order if once[b]}
    for b, ins in late_inputs:
        next_states[b] = call(b, {i: next(rest) for i, _ in ins})

    pieces, at = [], 0
    for sl in fl.states:
        b, n = sl.name.split(".", 1)
        if b in calls:
            pieces.append(next_states[b][n])
        else:
            pieces.append(x_inline[at:at + sl.width])
            at += sl.width
    x_next = ca.vertcat(*pieces) if pieces else ca.MX(0, 1)
    return ca.Function(d.code_name, [T, X, U, P], [x_next, y_mx, signals_mx],
                       ["t", "x", "u", "p"], ["x_next", "y", "signals"])
