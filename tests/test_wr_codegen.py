"""The robot's plant variants in C (moved from test_codegen.py, issue 19): for each variant,
every compiled function equals its symbolic self. The code generation itself is tested on the
cart-pole in test_codegen.py."""

import pytest

from toolkit.codegen import compile_functions
from toolkit.models.wheeled_robot.model.plant import VARIANTS, wheeled_robot_plant

from test_codegen import assert_compiled_equals_symbolic


@pytest.fixture(scope="module", params=VARIANTS)
def compiled(request):
    plant = wheeled_robot_plant(request.param)
    return plant, compile_functions(list(plant.functions().values()), plant.name)


def test_compiled_C_equals_symbolic_for_every_variant(compiled):
    assert_compiled_equals_symbolic(*compiled)
