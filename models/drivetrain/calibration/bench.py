"""Synthetic test-bench data of the drivetrain: a voltage step, then a braking load step.

The "bench" is the compiled plant with :data:`TRUE` parameters (a motor with 20 % more
resistance and 10 % more torque constant than the datasheet defaults, a load a third heavier),
simulated finely (:data:`FINE_STEP`) and sampled every :data:`SAMPLE` seconds like a data
logger would; measurement noise of :data:`NOISE` (standard deviation per signal) is added from
a seeded generator. ``python -m toolkit.models.drivetrain.calibration.bench`` rewrites the two
CSV files beside this module (``step_response.csv`` to fit, ``validation.csv`` held out); the
test suite re-runs it and checks that the files are reproduced byte for byte.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: The bench's (unknown to the fit) parameters, the model's names.
TRUE = {"motor.R": 1.2, "motor.k": 0.055, "load.J": 4e-3}
#: Measurement noise (standard deviation) per measured signal, in its unit.
NOISE = {"motor.l.i": 0.05, "load.w": 0.1}
#: Units of the columns (the model's).
UNITS = {"motor.v": "V", "load_torque.tau": "N.m", "motor.l.i": "A", "load.w": "rad/s"}
DESCRIPTIONS = {"motor.v": "terminal voltage (commanded)",
                "load_torque.tau": "load torque of the brake (commanded)",
                "motor.l.i": "armature current (measured)", "load.w": "load speed (measured)"}
SAMPLE = 1e-3       # [s] data logger
FINE_STEP = 5e-5    # [s] the bench's simulation
#: name: (duration [s], voltage step (time [s], V), load step (time [s], N.m), seed)
RECORDS = {
    "step_response": (0.3, (0.02, 12.0), (0.15, -0.5), 1),
    "validation": (0.3, (0.01, 18.0), (0.2, -0.8), 2),
}


def inputs(name: str) -> dict:
    """The commanded inputs of record ``name`` as input tables."""
    from toolkit.experiment import InputTable

    _, (tv, v), (tl, tau), _ = RECORDS[name]
    return {"motor.v": InputTable((0.0, tv), (0.0, v)),
            "load_torque.tau": InputTable((0.0, tl), (0.0, tau))}


def truth(name: str, parameters: dict | None = None) -> dict[str, np.ndarray]:
    """Noise-free samples of record ``name`` every :data:`SAMPLE` s: ``time`` and each column."""
    from toolkit.models.drivetrain.plant import drivetrain_plant
    from toolkit.open_loop import simulate_model

    duration = RECORDS[name][0]
    res = simulate_model(drivetrain_plant(), duration=duration + SAMPLE, sample_time=FINE_STEP,
                         inputs=inputs(name), parameters=parameters or TRUE, progress=False)
    every = int(round(SAMPLE / FINE_STEP))
    n = int(round(duration / SAMPLE)) + 1
    out = {"time": np.arange(n) * SAMPLE}
    for col in UNITS:
        out[col] = np.asarray(res[col], dtype=float).reshape(-1)[::every][:n]
    return out


def noisy(clean: dict[str, np.ndarray], seed: int) -> dict[str, np.ndarray]:
    """``clean`` with seeded Gaussian noise of :data:`NOISE` on the measured signals."""
    rng = np.random.default_rng(seed)
    out = dict(clean)
    for col, sigma in NOISE.items():
        out[col] = clean[col] + rng.normal(0.0, sigma, clean[col].shape)
    return out


def data_set(name: str, seed: int, clean: dict[str, np.ndarray] | None = None):
    """Record ``name`` with the noise of ``seed`` as an in-memory data set of the fit (``clean``:
    its noise-free samples, when already computed)."""
    from toolkit.fit.data import data_from_columns

    return data_from_columns(f"{name} (seed {seed})", noisy(clean or truth(name), seed), UNITS)


def coverage(seeds, spec_path: Path | None = None, progress=None) -> dict[str, int]:
    """How many of the fits of ``step_response`` under the noise of each of ``seeds`` hold
    each true parameter inside their 95 % interval (one compiled target for all fits)."""
    from toolkit.fit import fit, load_spec, resolve_target

    spec = load_spec(spec_path or HERE / "motor_and_load.toml")
    target = resolve_target(spec)
    clean = truth("step_response")
    inside = {e.name: 0 for e in spec.parameters}
    for n, seed in enumerate(seeds):
        result = fit(spec, target=target, files={"step_response": data_set(
            "step_response", seed, clean)})
        for (lo, hi), name in zip(result.intervals(), result.names):
            inside[name] += int(lo <= TRUE[name] <= hi)
        if progress is not None:
            progress(n + 1, len(seeds))
    return inside


def csv_text(columns: dict[str, np.ndarray], title: str) -> str:
    """The columns as CSV with the toolkit's commented header (units in brackets)."""
    buf = io.StringIO()
    buf.write(f"# {title}\n# time: time [s]\n")
    for col in UNITS:
        buf.write(f"# {col}: {DESCRIPTIONS[col]} [{UNITS[col]}]\n")
    buf.write(",".join(["time", *UNITS]) + "\n")
    for k in range(columns["time"].size):
        buf.write(",".join([f"{columns['time'][k]:.4f}"]
                           + [f"{columns[c][k]:.6g}" for c in UNITS]) + "\n")
    return buf.getvalue()


def write(folder: Path = HERE) -> list[Path]:
    """Write every record's CSV into ``folder``; returns the paths."""
    written = []
    for name, (_, (tv, v), (tl, tau), seed) in RECORDS.items():
        title = (f"drivetrain test bench (synthetic): {v:g} V step at {tv:g} s, {tau:g} N.m "
                 f"load step at {tl:g} s, noise seed {seed}")
        path = Path(folder) / f"{name}.csv"
        path.write_text(csv_text(noisy(truth(name), seed), title), encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    for p in write():
        print(f"wrote {p}")
