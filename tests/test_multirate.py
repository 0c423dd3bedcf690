"""Multi-rate diagrams: blocks with their own sample times, scheduled in the compiled step."""

import casadi as ca
import numpy as np
import pytest
from fmpy import simulate_fmu

from toolkit.blocks import Block, Gain, PlantBlock, RateTransition, Step, Sum
from toolkit.diagram import Diagram
from toolkit.errors import DiagramError
from toolkit.fmi.export import export_fmu
from toolkit.model import Model
from toolkit.simulation import simulate

BASE = 1e-3          # the 1 kHz controller
SLOW = 0.1           # the 10 Hz supervisor


class Supervisor(Block):
    """Counts its own sample instants (a discrete state) and raises the setpoint by 0.1 at
    each; ``seen`` is the plant's position as the supervisor samples it."""

    kind = "Supervisor"

    def __init__(self, name):
        super().__init__(name)
        self.add_input("position")
        self.add_discrete_state("count", 0.0)
        self.add_output("setpoint", depends_on=[])
        self.add_output("seen", depends_on=["position"])

    def output(self, ctx):
        return {"setpoint": 1.0 + 0.1 * ctx.xd["count"], "seen": ctx.u["position"]}

    def update(self, ctx):
        return {"count": ctx.xd["count"] + 1.0}


def _cart():
    m = Model("cart")
    x, v, f = m.state("x"), m.state("v"), m.input("f")
    m.der(x, v)
    m.der(v, f - 0.5 * v)
    m.output("position", x)
    return m.finalize()


def two_rate_diagram(transition: bool = True) -> Diagram:
    d = Diagram("two_rate", sample_time=BASE)
    d.add(PlantBlock("plant", _cart()), Supervisor("supervisor"), Sum("error", "+-"),
          Gain("kp", 20.0))
    if transition:
        d.add(RateTransition("hold"))
        d.connect("supervisor.setpoint", "hold.u")
        d.connect("hold.y", "error.u1")
    else:
        d.connect("supervisor.setpoint", "error.u1")
    d.connect("plant.y", "error.u2", "supervisor.position")
    d.connect("error.y", "kp.u")
    d.connect("kp.y", "plant.u")
    d.set_sample_time("supervisor", SLOW)
    d.record("setpoint", "supervisor.setpoint")
    d.record("position", "plant.y")
    return d


@pytest.fixture(scope="module")
def flat():
    return two_rate_diagram().flatten()


def test_the_supervisor_runs_every_100th_base_step_and_holds_its_outputs(flat):
    assert flat.rates == {"supervisor": SLOW, "hold": SLOW}
    res = simulate(flat, 1000, progress=False)
    setpoint, seen = res["supervisor.setpoint"].ravel(), res["supervisor.seen"].ravel()
    k = np.arange(1000)
    assert np.array_equal(np.flatnonzero(np.diff(setpoint)) + 1, np.arange(100, 1000, 100))
    assert np.allclose(setpoint, 1.0 + 0.1 * (k // 100), rtol=0, atol=1e-12)
    # the slow block samples the fast signal at its own instants
    position = res["plant.y"].ravel()
    assert np.array_equal(seen, position[100 * (k // 100)])
    assert np.flatnonzero(np.diff(seen)).size == 9
    # the fast controller sees the setpoint through the transition, held (zero-order hold)
    assert np.array_equal(res["hold.y"].ravel(), setpoint)
    # the discrete state advances at the slow instants only: 10 in 1000 base steps
    count = flat.states.component_names().index("supervisor.count")
    assert res.metadata["x_final"][count] == 10.0


def test_the_two_rate_diagram_runs_with_a_variable_step_solver_too(flat):
    rk4 = simulate(flat, 1000, progress=False)
    dopri5 = simulate(flat, 1000, progress=False, solver="dopri5", rtol=1e-10, atol=1e-12)
    assert np.array_equal(rk4["supervisor.setpoint"], dopri5["supervisor.setpoint"])
    assert np.max(np.abs(rk4["plant.y"] - dopri5["plant.y"])) < 1e-8


def test_a_connection_across_rates_needs_a_rate_transition():
    with pytest.raises(DiagramError, match=r"connection supervisor.setpoint -> error.u1 crosses "
                                           r"sample rates \(0.1 s -> 0.001 s\); put a "
                                           r"RateTransition block between them"):
        two_rate_diagram(transition=False).flatten()


@pytest.mark.parametrize("seconds", [0.0015, 0.0, -0.1, float("nan"), "fast"])
def test_a_sample_time_must_be_a_whole_multiple_of_the_base_rate(seconds):
    d = Diagram("rates", sample_time=BASE).add(Step("ref"), Gain("g", 2.0))
    d.connect("ref.y", "g.u")
    with pytest.raises(DiagramError, match=rf"block 'g': sample time {seconds!r} s is not a "
                                           r"whole multiple of the diagram's sample time "
                                           r"0.001 s"):
        d.set_sample_time("g", seconds)


def test_continuous_blocks_take_no_sample_time():
    d = two_rate_diagram()
    with pytest.raises(DiagramError, match="block 'plant' is continuous-time; only sampled"):
        d.set_sample_time("plant", SLOW)


def test_a_single_rate_diagram_flattens_as_before():
    d = two_rate_diagram()
    d.set_sample_time("supervisor", BASE)     # back to the base rate
    flat = d.flatten()
    assert flat.rates == {} and "_held" not in " ".join(flat.states.names())


def test_the_two_rate_diagram_exports_as_a_co_simulation_fmu_that_fmpy_runs(flat, tmp_path):
    fmu = export_fmu(flat, 2, tmp_path, fixed_step=BASE, stop_time=0.5)
    res = simulate(flat, 501, progress=False)
    out = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=0.5, output_interval=BASE,
                       output=["setpoint", "position.position"])
    n = min(out.size, res.time.size)
    assert n >= 500
    assert np.allclose(out["time"][:n], res.time[:n], rtol=0, atol=1e-12)
    assert np.array_equal(out["setpoint"][:n], res["supervisor.setpoint"].ravel()[:n])
    assert np.max(np.abs(out["position.position"][:n] - res["plant.y"].ravel()[:n])) < 1e-12


def test_toolkit_export_fmu_and_simulate_agree_on_the_two_rate_diagram(tmp_path):
    from pathlib import Path

    from toolkit.cli import main

    target = f"{Path(__file__).resolve()}:two_rate_diagram"
    assert main(["export-fmu", target, "--fmi", "3", "--out", str(tmp_path),
                 "--stop-time", "0.5"]) == 0
    assert main(["simulate", target, "--duration", "0.5", "--no-progress", "--out",
                 str(tmp_path)]) == 0
    run = np.load(tmp_path / "two_rate_diagram_default.npz")
    out = simulate_fmu(str(tmp_path / "two_rate_fmi3.fmu"), fmi_type="CoSimulation",
                       stop_time=0.5, output_interval=BASE,
                       output=["setpoint", "position.position"])
    n = run["time"].size
    assert out.size >= n == 500
    assert np.array_equal(out["setpoint"][:n], run["signal/supervisor.setpoint"].ravel())
    assert np.max(np.abs(out["position.position"][:n]
                         - run["signal/plant.y"].ravel())) < 1e-12
    assert np.flatnonzero(np.diff(out["setpoint"][:n])).tolist() == [99, 199, 299, 399]


def test_the_summary_names_the_slower_blocks(flat):
    assert "  rates: supervisor every 0.1 s, hold every 0.1 s" in flat.summary().splitlines()
