"""The robot's tuned comparison: the adjoint gradient through the whole Fig. 1 loop against
finite differences, the tuning specs against the compiled step's runtime parameters, and the
report section rendered from a result object."""

import dataclasses
from pathlib import Path

import numpy as np

from toolkit.models.wheeled_robot.control import fig1
from toolkit.models.wheeled_robot.reproduction import tuning
from toolkit.report import FAIL, PASS, Check, Document
from toolkit.sensitivity import Run, RunDerivatives, select_parameters

#: A short E1 horizon [s]: enough for the fuzzy PD and the ENN to act, fast to differentiate.
SHORT = 0.05
PARAMETERS = ["fuzzy_position.fuzzy_gain", "enn_position.eta"]


def test_adjoint_gradient_of_the_robot_matches_central_differences():
    exp = fig1.experiment("E1", "enn_fpd")
    run = Run.of(exp.flat, duration=SHORT, x0=exp.x0, p=exp.p)
    engine = RunDerivatives(run, ["ise(errors.e_P)"], PARAMETERS)
    theta = run.p[engine.selection.index].copy()
    values, _, jac, used = engine.evaluate([{0: 1.0}], theta, mode="adjoint")
    assert used == "adjoint"
    fd = []
    for i in range(theta.size):
        h = 1e-4 * max(abs(theta[i]), 1e-3)
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        fd.append((engine.values(up)[0] - engine.values(down)[0]) / (2 * h))
    fd = np.array(fd)
    assert np.all(fd != 0.0)   # both parameters act within the horizon
    np.testing.assert_allclose(jac[0], fd, rtol=1e-5)


def test_specs_load_and_name_only_runtime_parameters_shared_by_the_configurations():
    specs = tuning.load_specs()
    assert set(specs) == {"enn_fpd", "pd"}
    flat = fig1.experiment("E1", "pd").flat
    runtime = {n.partition("[")[0] for n in flat.params.component_names()}
    for controller, spec in specs.items():
        assert set(spec.parameters) <= runtime, controller
        select_parameters(flat, list(spec.parameters))   # raises for a structural name
    # the same experiments, objective, constraints and budget for both
    a, b = specs["enn_fpd"], specs["pd"]
    assert (a.experiments, a.solver) == (b.experiments, b.solver)
    assert [(t.metric.text, t.weight, t.experiments) for t in a.objective] == \
        [(t.metric.text, t.weight, t.experiments) for t in b.objective]
    assert [(t.metric.text, t.lower, t.experiments) for t in a.constraints] == \
        [(t.metric.text, t.lower, t.experiments) for t in b.constraints]
    # PD is the configuration with fuzzy scheduling and the ENNs held off
    pd = fig1.experiment("E1", "pd")
    for name in ("fuzzy_position.fuzzy_gain", "enn_position.enable"):
        fixed = b.parameters[name]
        assert fixed["min"] == fixed["max"] == pd.p[select_parameters(flat, [name]).index][0]


def _tuned(controller: str, names, paper, tuned, held=()) -> tuning.Tuned:
    return tuning.Tuned(controller, f"{controller}.toml", tuple(names), tuple(paper),
                        tuple(tuned), 2.0, 1.5, 0.0, ("Solve_Succeeded",), 12, 30.0,
                        {"E1": {"ise(errors.e_P)": (2.0, 1.5)}},
                        ("non-smooth blocks: fuzzy_position (fmin)",), tuple(held))


def _result(cached: bool = True, seconds: float = 3.0) -> tuning.TuningResult:
    return tuning.TuningResult(
        {"enn_fpd": _tuned("enn_fpd", ["enn_position.eta"], [0.002], [0.0071]),
         "pd": _tuned("pd", ["fuzzy_position.K_P0[0]", "enn_position.enable"], [3000.0, 0.0],
                      [4200.0, 0.0], held=["enn_position.enable"])},
        [Check("B1", "E1 |e_ss| halves", FAIL, "ratio 0.9"),
         Check("B5", "E1 heading oscillation", PASS, "")],
        [Check("B1", "E1 |e_ss| halves", PASS, "ratio 0.4"),
         Check("B5", "E1 heading oscillation", FAIL, "ENN+fuzzy 0.2, PD 0.1")],
        1.0, cached, seconds)


def test_section_renders_from_a_result_object(tmp_path: Path):
    doc = Document(tmp_path / "r.md", "r")
    tuning.section_markdown(_result(), doc)
    text = doc.text()
    assert "| B1 | E1 |e_ss| halves |" in text.replace("\\|", "|")
    assert f"{FAIL} | {PASS}" in text and f"{PASS} | {FAIL}" in text
    assert "B1 fail → pass" in text.replace(FAIL, "fail").replace(PASS, "pass")
    assert "`enn_position.eta` | 0.002 | 0.0071" in text
    assert "`fuzzy_position.K_P0[0]` | 3000 | 4200" in text
    assert "-25.0 %" in text and "cached in `build/wr_tuning`" in text
    assert "Held by the configuration (bounds min = max): PD `enn_position.enable` = 0" in text
    assert "| `enn_position.enable` |" not in text
    assert "Still failing with the best values found: B5" in text


def test_the_section_holds_no_wall_time_and_not_whether_the_cache_answered(tmp_path: Path):
    texts = []
    for cached, seconds, tuned_seconds in ((True, 3.0, 30.0), (False, 181.0, 126.0)):
        result = _result(cached, seconds)
        result.tuned = {c: dataclasses.replace(t, seconds=tuned_seconds)
                        for c, t in result.tuned.items()}
        doc = Document(tmp_path / "r.md", "r")
        tuning.section_markdown(result, doc)
        texts.append(doc.text())
    assert texts[0] == texts[1]
    assert "took" not in texts[0] and "time [s]" not in texts[0]
    assert "computed" not in texts[0] and "read from the cache" not in texts[0]


def test_cache_key_follows_the_spec_text():
    spec = tuning.load_specs()["pd"]
    assert tuning.cache_key(spec) == tuning.cache_key(dataclasses.replace(spec))
    assert tuning.cache_key(spec) != tuning.cache_key(
        dataclasses.replace(spec, text=spec.text + "\n# changed"))
    assert tuning.cache_key(spec) != tuning.cache_key(dataclasses.replace(spec, duration=1.0))


def test_a_shortened_report_says_how_to_get_the_tuned_comparison(tmp_path: Path):
    class Shortened:           # what the hook reads of a --quick reproduction
        duration_scale = 0.2

    doc = Document(tmp_path / "r.md", "r")
    tuning.write_tuning_section(doc, Shortened())
    assert "run `toolkit report` for the comparison with both controllers tuned" in doc.text()
