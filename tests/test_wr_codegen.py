"""The robot's plant variants in C (moved from test_codegen.py, issue 19): for each variant,
every compiled function equals its symbolic self. The code generation itself is tested on the
cart-pole in test_codegen.py."""

import numpy as np
import pytest

from toolkit.codegen import compile_functions
from toolkit.models.wheeled_robot.model.plant import VARIANTS, wheeled_robot_plant

from test_codegen import random_args


@pytest.fixture(scope="module", params=VARIANTS)
def compiled(request):
    plant = wheeled_robot_plant(request.param)
    return plant, compile_functions(list(plant.functions().values()), plant.name)


def test_compiled_C_equals_symbolic_for_every_variant(compiled):
    plant, lib = compiled
    rng = np.random.default_rng(7)
    for kind, symbolic in plant.functions().items():
        c_fn = lib[symbolic.name()]
        for _ in range(5):
            args = random_args(symbolic, rng)
            args[3] = plant.p * rng.uniform(0.5, 1.5, plant.p.size)  # keep D invertible
            want = symbolic(*args)
            got = c_fn(*args)
            want, got = (want,) if symbolic.n_out() == 1 else want, \
                (got,) if symbolic.n_out() == 1 else got
            for w, g in zip(want, got):
                w, g = np.array(w), np.array(g)
                assert w.shape == g.shape and np.all(np.isfinite(w))
                assert np.max(np.abs(w - g), initial=0.0) <= 1e-12 * max(1.0, np.abs(w).max())
