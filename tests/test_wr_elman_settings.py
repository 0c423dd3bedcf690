"""The Elman compensator takes its construction as one frozen settings object
(:class:`ElmanSettings`), and the Fig. 1 diagram builds its two networks from one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.control.blocks import (FORCE_ERROR_SCALE, ElmanCompensator,
                                                         ElmanSettings)


def test_elman_settings_are_frozen_and_name_every_choice_of_the_block():
    settings = ElmanSettings(n_hidden=4, seed=3, learning_rate=0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.seed = 4
    assert {f.name for f in dataclasses.fields(ElmanSettings)} == {
        "enn_out", "n_hidden", "seed", "learning_rate", "phi_max", "filter_time",
        "error_scale", "rate_scale", "enable", "error_units", "rate_units", "code_shape"}
    block = ElmanCompensator("enn", settings, branch="force")
    assert block.settings is settings and block.layout.n_hidden == 4
    params = {name: p.value for name, p in block.params.items()}
    assert float(np.ravel(params["eta"])[0]) == 0.01
    np.testing.assert_array_equal(block.discrete_states["w"].initial,
                                  block.layout.initial_weights(3))


def test_the_fig1_networks_are_built_from_settings_of_the_scenario():
    build = fig1.assemble("E4", "enn_fpd", {"enn_hidden": 6, "enn_learning_rate": 0.004})
    position = build.diagram.blocks[fig1.ENN_POSITION].settings
    force = build.diagram.blocks[fig1.ENN_FORCE].settings
    assert position.n_hidden == force.n_hidden == 6
    assert position.learning_rate == force.learning_rate == 0.004
    assert position.seed != force.seed
    assert tuple(force.error_scale) == tuple(FORCE_ERROR_SCALE) and force.error_units[0] == "N"
    assert dataclasses.replace(force, seed=position.seed, error_scale=position.error_scale,
                               rate_scale=position.rate_scale, error_units=position.error_units,
                               rate_units=position.rate_units) == position
