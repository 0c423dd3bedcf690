"""What a Fig. 1 run carries besides its signals: the metadata keys.

The signals a run records are named once, by ``Diagram.record`` in :func:`.fig1.assemble`; their
components, units and descriptions are declared once, on the block ports that produce them
(:mod:`.blocks`, and the plant ports from the model's variables). Metrics, figures, the report,
the CSV header, the FMU outputs and the Rerun layout read them from the diagram
(``fig1.build_diagram(scenario).recorded_info()``) or from the SimResult of a run. Scenario
facts needed to draw the map travel in ``SimResult.metadata`` (see :data:`METADATA_KEYS`).
"""

#: Metadata a Fig. 1 run carries (all JSON-serialisable):
#: scenario: {name, mode ("position"|"force"|"hybrid"), obstacles [[ox, oy, R], ...],
#:            influence_width ρ0 [m], desired_clearance ρ_d [m], start [x, y, phi], goal [x, y, phi],
#:            duration [s], reference ("step"|"minjerk"|"path")}
#: controller: "pd" | "fpd" | "enn_pd" | "enn_fpd"
#: path: [[x, y], ...] sampled planned path of the task point (when reference == "path")
#: robot: {r, l, d} [m]; sample_time [s]
METADATA_KEYS = ("scenario", "controller", "path", "robot", "sample_time")
