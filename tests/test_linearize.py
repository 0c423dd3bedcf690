"""Linearization and trim (toolkit.linearization) of models and diagrams, python-control hand-off
and the ``toolkit linearize`` command.

The models are defined here with the Model API; the factories at module level also serve the
command-line tests as ``tests/test_linearize.py:FACTORY``.
"""

import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import control
import numpy as np
import pytest

from toolkit import Model, linearize, trim
from toolkit.blocks import Gain, Integrator, Sum
from toolkit.blocks.library import Constant, Inport, Outport
from toolkit.blocks.plant import PlantBlock
from toolkit.cli import main
from toolkit.diagram import Diagram
from toolkit.errors import LinearizationError
from toolkit.linearization import split_point, write_figures

HERE = Path(__file__)

# Cart-pole: cart mass M [kg], point mass m [kg] at the end of a massless rod of length l [m],
# angle theta from the upright, force F [N] on the cart.
CART = {"M": 1.5, "m": 0.2, "l": 0.6, "g": 9.81}
# Mass-spring-damper: m x'' + c x' + k x = F.
MSD = {"m": 2.0, "c": 3.0, "k": 4.0}


def cart_pole():
    """The nonlinear cart-pole (Lagrange equations solved for the accelerations)."""
    m = Model("CartPole")
    M, mp, l, g = (m.parameter(n, v, unit=u, min=0.0) for (n, v), u in
                   zip(CART.items(), ("kg", "kg", "m", "m/s2")))
    x, v = m.state("x", unit="m"), m.state("v", unit="m/s")
    th, om = m.state("theta", start=0.1, unit="rad"), m.state("omega", unit="rad/s")
    F = m.input("F", unit="N")
    s, c = ca.sin(th), ca.cos(th)
    den = M + mp * s**2
    m.der(x, v)
    m.der(v, (F + mp * l * om**2 * s - mp * g * s * c) / den)
    m.der(th, om)
    m.der(om, ((M + mp) * g * s - (F + mp * l * om**2 * s) * c) / (l * den))
    m.output("cart_position", x, unit="m")
    m.output("angle", th, unit="rad")
    return m.finalize()


def mass_spring_damper():
    """G(s) = X(s)/F(s) = 1 / (m s^2 + c s + k); output ``lead`` = x + 0.5 v has a zero at -2."""
    m = Model("MassSpringDamper")
    mass, c, k = (m.parameter(n, v, min=0.0) for n, v in MSD.items())
    x, v = m.state("x", start=0.1, unit="m"), m.state("v", unit="m/s")
    F = m.input("F", unit="N")
    m.der(x, v)
    m.der(v, (F - c * v - k * x) / mass)
    m.output("pos", x, unit="m")
    m.output("lead", x + 0.5 * v, unit="m")
    return m.finalize()


def pendulum():
    """A damped pendulum with a torque input: held at angle θ it needs u = m g l sin θ."""
    m = Model("Pendulum")
    g = m.parameter("g", 9.81)
    th, om = m.state("theta", unit="rad"), m.state("omega", unit="rad/s")
    u = m.input("torque", unit="N.m")
    m.der(th, om)
    m.der(om, -g * ca.sin(th) - 0.3 * om + u)  # unit mass and length
    return m.finalize()


def first_order(k: float = 2.0, substeps: int = 1) -> Diagram:
    """The README's loop: x' = k (1 - x), sampled at 1 ms."""
    d = Diagram("first_order", sample_time=1e-3, substeps=substeps)
    d.add(Constant("r", 1.0), Sum("e", "+-", continuous_time=True),
          Gain("k", k, continuous_time=True), Integrator("x"))
    d.connect("r.y", "e.u1"); d.connect("e.y", "k.u"); d.connect("k.y", "x.u")
    d.connect("x.y", "e.u2")
    return d


def servo() -> Diagram:
    """The same loop with an external reference ``r`` and output ``y`` = x."""
    d = Diagram("servo", sample_time=1e-3)
    d.add(Inport("r", default=1.0, unit="m"), Sum("e", "+-", continuous_time=True),
          Gain("k", 2.0, continuous_time=True), Integrator("x", unit="m"), Outport("y", unit="m"))
    d.connect("r.y", "e.u1"); d.connect("e.y", "k.u"); d.connect("k.y", "x.u")
    d.connect("x.y", "e.u2"); d.connect("x.y", "y.u")
    return d


def rk4_polynomial(z):
    """The stability function of classical RK4: one step of x' = λx multiplies x by R(λh)."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


# ------------------------------------------------------------------------------ models
def test_cart_pole_equals_textbook_linearization_at_upright():
    M, m, l, g = CART.values()
    lin = linearize(cart_pole(), {"theta": 0.0}, {"F": 0.0})
    A = np.array([[0, 1, 0, 0],
                  [0, 0, -m * g / M, 0],
                  [0, 0, 0, 1],
                  [0, 0, (M + m) * g / (M * l), 0]])
    B = np.array([[0], [1 / M], [0], [-1 / (M * l)]])
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=1e-10)
    np.testing.assert_allclose(lin.B, B, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(lin.C, [[1, 0, 0, 0], [0, 0, 1, 0]])
    np.testing.assert_array_equal(lin.D, np.zeros((2, 1)))
    assert lin.states == ("x", "v", "theta", "omega") and lin.inputs == ("F",)
    assert lin.outputs == ("cart_position", "angle")
    assert lin.state_units == ("m", "m/s", "rad", "rad/s") and lin.input_units == ("N",)
    assert not lin.is_discrete and lin.sample_time is None
    # upright is an equilibrium, and unstable with the pendulum's ±sqrt((M+m) g / (M l))
    assert np.max(np.abs(lin.residual)) == 0.0
    rate = math.sqrt((M + m) * g / (M * l))
    np.testing.assert_allclose(lin.poles(), [-rate, 0, 0, rate], atol=1e-12)
    assert not lin.is_stable()


def test_linearization_away_from_equilibrium_reports_the_residual():
    lin = linearize(cart_pole())  # start values: theta = 0.1
    assert lin.x0[2] == 0.1
    assert lin.residual[3] > 1.0  # the pole is falling
    assert "not an equilibrium" in lin.text()


def test_mass_spring_damper_state_space_has_expected_poles_dc_gain_and_names():
    mass, c, k = MSD.values()
    lin = linearize(mass_spring_damper(), outputs=["pos"])
    sys_ = lin.to_control()
    assert isinstance(sys_, control.StateSpace) and sys_.dt == 0
    np.testing.assert_allclose(sorted(sys_.poles(), key=lambda z: z.imag),
                               sorted(np.roots([mass, c, k]), key=lambda z: z.imag), atol=1e-12)
    assert control.dcgain(sys_) == pytest.approx(1 / k, rel=1e-12)
    assert sys_.input_labels == ["F"] and sys_.output_labels == ["pos"]
    assert sys_.state_labels == ["x", "v"] and sys_.name == "MassSpringDamper"
    # the transfer function 1 / (m s^2 + c s + k), coefficient by coefficient
    tf = control.ss2tf(sys_)
    np.testing.assert_allclose(np.ravel(tf.num[0][0])[-1] / np.ravel(tf.den[0][0])[0], 1 / mass)
    np.testing.assert_allclose(np.ravel(tf.den[0][0]), [1, c / mass, k / mass], atol=1e-12)


def test_zeros_of_a_square_system_and_refusal_of_a_non_square_one():
    lin = linearize(mass_spring_damper(), outputs=["lead"])  # (0.5 s + 1) / (m s^2 + c s + k)
    np.testing.assert_allclose(lin.zeros(), [-2.0], atol=1e-10)
    with pytest.raises(LinearizationError, match="1 inputs and 2 outputs.*choose outputs"):
        linearize(mass_spring_damper()).zeros()


def test_outputs_may_name_states_and_the_point_may_be_a_vector():
    lin = linearize(mass_spring_damper(), [0.0, 1.0], [2.0], outputs=["v", "pos"])
    np.testing.assert_array_equal(lin.C, [[0, 1], [1, 0]])
    assert lin.output_units == ("m/s", "m")
    np.testing.assert_allclose(lin.residual, [1.0, (2.0 - 3.0) / 2.0])
    np.testing.assert_allclose(lin.y0, [1.0, 0.0])


def test_parameters_by_name_change_the_linearization():
    lin = linearize(mass_spring_damper(), p={"k": 8.0})
    assert lin.A[1, 0] == -4.0 and lin.p.tolist() == [2.0, 3.0, 8.0]


# ---------------------------------------------------------------------------- diagrams
@pytest.mark.parametrize("substeps", [1, 3])
def test_diagram_pole_is_the_rk4_stability_polynomial(substeps):
    k, ts = 2.0, 1e-3
    flat = first_order(k, substeps).flatten()
    lin = linearize(flat)
    h = ts / substeps
    assert lin.is_discrete and lin.sample_time == ts
    assert lin.states == ("x.x",) and lin.inputs == () and lin.B.shape == (1, 0)
    assert lin.A[0, 0] == pytest.approx(rk4_polynomial(-k * h) ** substeps, rel=1e-15, abs=0)
    # and RK4 is fourth order: the sampled pole matches exp(-k Ts) to ~ (k h)^5 / 120 per step
    assert abs(lin.A[0, 0] - math.exp(-k * ts)) < substeps * (k * h) ** 5 / 100
    assert lin.is_stable()


def test_diagram_with_ports_hands_a_sampled_state_space_to_python_control():
    lin = linearize(servo())  # a Diagram is flattened on the way
    a = rk4_polynomial(-2.0e-3)
    np.testing.assert_allclose(lin.A, [[a]], rtol=1e-15)
    np.testing.assert_allclose(lin.B, [[1 - a]], rtol=1e-12)  # x = r is the equilibrium
    sys_ = lin.to_control()
    assert sys_.dt == 1e-3 and sys_.input_labels == ["r"] and sys_.output_labels == ["y"]
    assert sys_.state_labels == ["x_x"]  # python-control refuses "." in names
    assert control.dcgain(sys_) == pytest.approx(1.0, rel=1e-10)


def test_diagram_outputs_may_be_block_signals():
    lin = linearize(first_order(), outputs=["e.y", "x.y"])
    np.testing.assert_array_equal(lin.C, [[-1.0], [1.0]])
    np.testing.assert_allclose(lin.y0, [1.0, 0.0])
    with pytest.raises(LinearizationError, match="no output, signal or state 'x.z'.*x.y"):
        linearize(first_order(), outputs=["x.z"])


def test_sampled_plant_block_is_the_rk4_map_of_the_continuous_linearization():
    plant = mass_spring_damper()
    d = Diagram("msd_loop", sample_time=0.05)
    d.add(Inport("F", unit="N"), PlantBlock("plant", plant), Outport("pos", width=2))
    d.connect("F.y", "plant.u"); d.connect("plant.y", "pos.u")
    disc = linearize(d, {"plant.x": [0.0, 0.0]})
    cont = linearize(plant, [0.0, 0.0])
    Ah = cont.A * 0.05
    eye = np.eye(2)
    phi = eye + Ah + Ah @ Ah / 2 + Ah @ Ah @ Ah / 6 + Ah @ Ah @ Ah @ Ah / 24
    gamma = 0.05 * (eye + Ah / 2 + Ah @ Ah / 6 + Ah @ Ah @ Ah / 24) @ cont.B
    np.testing.assert_allclose(disc.A, phi, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(disc.B, gamma, rtol=1e-13, atol=1e-15)
    assert disc.states == ("plant.x.x", "plant.x.v")


# ---------------------------------------------------------------------------------- trim
def test_trim_square_system_uses_newton():
    point = trim(pendulum(), fix={"theta": 0.3})
    assert point.method == "newton" and point.fixed == ("theta",)
    assert point.values()["torque"] == pytest.approx(9.81 * math.sin(0.3), rel=1e-12)
    assert point.values()["omega"] == pytest.approx(0.0, abs=1e-12)
    assert "torque = " in point.text() and "(found)" in point.text()


def test_trim_cart_pole_finds_the_upright_equilibrium():
    # cart position is not seen by the equations: hold it, solve the other 3 in least squares
    point = trim(cart_pole(), ["F", "x"], x0={"theta": 0.1})
    assert point.method == "ipopt"
    np.testing.assert_allclose(point.x, [0, 0, 0, 0], atol=1e-9)
    lin = linearize(cart_pole(), point.x, point.u, point.p)
    assert lin.A[3, 2] == pytest.approx(sum(list(CART.values())[:2]) * 9.81 / (1.5 * 0.6))


def test_trim_underdetermined_finds_an_equilibrium_near_the_guess():
    point = trim(mass_spring_damper(), x0={"x": 0.5})  # x, v and F all free
    assert point.method == "ipopt"
    x, v = point.x
    assert abs(v) < 1e-9 and point.u[0] == pytest.approx(MSD["k"] * x, abs=1e-8)
    assert np.max(np.abs(point.residual)) <= 1e-9


def test_trim_accepts_one_name_as_a_string():
    point = trim(pendulum(), "theta", x0={"theta": 0.2})
    assert point.fixed == ("theta",) and point.u[0] == pytest.approx(9.81 * math.sin(0.2))


def test_trim_diagram_holds_x_next_equal_x():
    point = trim(servo(), fix={"r": 0.25})
    assert point.method == "newton"
    assert point.x == pytest.approx([0.25], abs=1e-12)


def test_trim_without_equilibrium_reports_the_residual():
    m = Model("NoRest")
    y = m.state("y")
    m.der(y, 1 + y**2)
    with pytest.raises(LinearizationError,
                       match=r"no equilibrium found.*smallest residual found is 1 .*der\(y\)"):
        trim(m.finalize())


# -------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("call, message", [
    (lambda: linearize(cart_pole(), {"thetaa": 0}),
     r"model CartPole has no state 'thetaa' \(did you mean 'theta'\?\); its states are: x, v"),
    (lambda: linearize(cart_pole(), {"F": 0}), r"'F' is an input, not a state; give it in u0"),
    (lambda: linearize(cart_pole(), p={"mass": 1}), r"has no parameter 'mass'.*M, m, l, g"),
    (lambda: linearize(cart_pole(), [0, 0]), r"state vector has 2 values, expected 4"),
    (lambda: linearize(cart_pole(), outputs=["angel"]), r"no output 'angel' \(did you mean"),
    (lambda: linearize(first_order(), {"x.q": 1}), r"diagram first_order: no state 'x.q'"),
    (lambda: linearize(first_order(), p={"k.k": [1, 2]}), r"parameter 'k.k' is 1 wide"),
    (lambda: trim(cart_pole(), ["g"]), r"'g' is a parameter, not a state or input"),
    (lambda: trim(cart_pole(), ["Force"]), r"no state or input 'Force'.*x, v, theta, omega, F"),
    (lambda: split_point(cart_pole(), {"l": 1}), r"'l' is a parameter, not a state or input"),
    (lambda: linearize(Model("Open")), r"model Open is not finalized"),
    (lambda: linearize("plant.py"), r"cannot linearize a str"),
    (lambda: linearize(first_order()).to_control(), r"no inputs.*add an Inport"),
])
def test_bad_input_is_one_clear_error(call, message):
    with pytest.raises(LinearizationError, match=message):
        call()


def test_a_jacobian_that_is_not_finite_is_refused():
    m = Model("Root")
    y = m.state("y")
    m.der(y, -ca.sqrt(y))
    with pytest.raises(LinearizationError, match="Jacobian A is not finite"):
        linearize(m.finalize(), [0.0])


def test_without_python_control_the_error_names_the_extra(monkeypatch):
    lin = linearize(mass_spring_damper())
    monkeypatch.setitem(sys.modules, "control", None)  # import control -> ImportError
    lin.poles()  # needs numpy only
    with pytest.raises(LinearizationError, match=r"pip install 'toolkit\[control\]'"):
        lin.to_control()


def test_importing_the_toolkit_does_not_import_python_control():
    code = "import sys, toolkit, toolkit.cli; toolkit.cli.build_parser(); " \
           "print('control' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


# ----------------------------------------------------------------------- figures and CLI
def test_figures_are_written(tmp_path):
    paths = write_figures(linearize(mass_spring_damper(), outputs=["lead"]), tmp_path)
    assert [p.name for p in paths] == ["MassSpringDamper_poles_zeros.png",
                                       "MassSpringDamper_step.png", "MassSpringDamper_bode.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_cli_prints_named_matrices_and_writes_figures(tmp_path, capsys):
    rc = main(["linearize", f"{HERE}:cart_pole", "--at", "theta=0,F=0", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "A (4 x 4):" in out and "poles (not stable: some Re >= 0):" in out
    header = next(line for line in out.splitlines() if line.split() == ["x", "v", "theta",
                                                                          "omega"])
    assert header
    omega_row = [line for line in out.splitlines() if line.split()[:1] == ["omega"]]
    assert omega_row[0].split()[3] == f"{(1.5 + 0.2) * 9.81 / (1.5 * 0.6):.6g}"
    assert {p.name for p in tmp_path.iterdir()} == {
        "CartPole_linearization.txt", "CartPole_poles_zeros.png", "CartPole_step.png",
        "CartPole_bode.png"}


def test_cli_trim_then_linearize(capsys):
    rc = main(["linearize", f"{HERE}:pendulum", "--trim", "theta=0.3", "--at", "omega=0.1"])
    out = capsys.readouterr().out
    assert rc == 0 and "equilibrium of model Pendulum" in out
    assert f"input  torque = {9.81 * math.sin(0.3):.9g}" in out


def test_cli_parameter_files_for_models_and_diagrams(tmp_path, capsys):
    model_file = tmp_path / "stiff.toml"
    model_file.write_text("[parameters]\nk = 8.0\n")
    assert main(["linearize", f"{HERE}:mass_spring_damper", "--params", str(model_file)]) == 0
    assert ["v", "-4", "-1.5"] in [line.split() for line in capsys.readouterr().out.splitlines()]
    diagram_file = tmp_path / "gain.toml"
    diagram_file.write_text('[parameters]\nk.k = 4.0\n')
    assert main(["linearize", f"{HERE}:first_order", "--params", str(diagram_file)]) == 0
    assert f"{rk4_polynomial(-4e-3):.6g}" in capsys.readouterr().out
    diagram_file.write_text('[parameters]\nk.gain = 4.0\n')
    assert main(["linearize", f"{HERE}:first_order", "--params", str(diagram_file)]) == 1
    assert f"{diagram_file}:2: no parameter 'k.gain'" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--at", "theta"], "--at 'theta': expected NAME=VALUE"),
    (["--at", "theta=up"], "--at: theta = 'up' is not a number"),
    (["--at", "thet=0"], "no state or input 'thet' (did you mean 'theta'?)"),
    (["--trim", "F=0", "--at", "theta=1e300"], "no equilibrium found"),
])
def test_cli_errors_are_one_line(argv, message, capsys):
    assert main(["linearize", f"{HERE}:cart_pole", *argv]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_cli_model_argument_is_a_registered_name_or_file_and_factory(capsys):
    assert main(["linearize", "cart_pole", "--at", "theta=0"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("linearization of model CartPole") and "continuous time" in out
    assert main(["linearize", "cart_pole:balance", "--outputs", "plant.state"]) == 0
    assert "linearization of diagram CartPoleBalance" in capsys.readouterr().out
    assert main(["linearize", "cart_pol"]) == 1
    err = capsys.readouterr().err
    assert "no installed package offers a model or diagram 'cart_pol'" in err
    assert "did you mean 'cart_pole'?" in err and err.count("\n") == 1
    assert main(["linearize", f"{HERE}:cartpole"]) == 1
    assert "has no function 'cartpole' (did you mean 'cart_pole'?)" in capsys.readouterr().err


def test_linear_figures_refuse_mismatched_shapes(tmp_path):
    from toolkit.errors import SimulationError
    from toolkit.viz import plots

    with pytest.raises(SimulationError, match=r"expected \(outputs, inputs, times\) = \(1, 1, 3\)"):
        plots.step_response_grid(np.arange(3.0), np.zeros((2, 1, 3)), ["y"], ["u"],
                                 path=tmp_path / "step")
    with pytest.raises(SimulationError, match="positive frequencies"):
        plots.bode_plot(np.array([0.0, 1.0]), np.ones((1, 1, 2)), np.zeros((1, 1, 2)), ["y"],
                        ["u"], path=tmp_path / "bode")
    assert not list(tmp_path.iterdir())
