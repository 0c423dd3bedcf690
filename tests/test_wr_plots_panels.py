"""Clearance figures with one panel per clearance signal (e.g. several points of a body)."""

import numpy as np

from toolkit.result import SignalInfo, SimResult
from toolkit.models.wheeled_robot.reproduction import plots as figures


def _runs():
    t = np.linspace(0.0, 1.0, 11)
    runs = {}
    for i, label in enumerate(("PD", "ENN+fuzzy")):
        data = {n: np.column_stack([t + i, 2 * t - i]) for n in ("near", "far")}
        info = {n: SignalInfo(n, ("o0", "o1"), ("m", "m")) for n in data}
        runs[label] = SimResult(t, data, info, {})
    return runs


def test_panels_stack_one_signal_each_with_the_reference_lines_in_the_first(tmp_path):
    saved = figures.clearance_over_time(_runs(), 0.27, influence_width=0.3, path=tmp_path / "c",
                                      panels=[("near", "task point"), ("far", "wheels")])
    axes = saved.figure.axes
    assert [ax.get_title() for ax in axes] == ["task point", "wheels"]
    first = {line.get_label() for line in axes[0].get_lines()}
    second = {line.get_label() for line in axes[1].get_lines()}
    assert {"desired ρ_d = 0.27 m", "zone edge ρ0 = 0.3 m", "collision (ρ = 0)"} <= first
    assert "collision (ρ = 0)" in second and "desired ρ_d = 0.27 m" not in second
    np.testing.assert_allclose(axes[1].get_lines()[1].get_ydata(), 2 * np.linspace(0, 1, 11))
    legend = [t.get_text() for t in saved.figure.legends[0].get_texts()]
    assert legend[:4] == ["PD, obstacle o0", "PD, obstacle o1", "ENN+fuzzy, obstacle o0",
                          "ENN+fuzzy, obstacle o1"]
    assert saved.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
