"""A connection file written as a standard SSP 1.0 archive (``toolkit export-ssp``).

::

    export_ssp(open_setup(load_connections("loop.toml"), build_diagram), "build/ssp/loop.ssp")

The archive holds ``SystemStructure.ssd`` (one ``ssd:System`` with a component per participant,
its connectors: every input and output, kind and ``ssc:Real`` type with unit, and a
``kind="parameter"`` connector per other value the file sets; one ``ssd:Connection`` per
scalar connection; ``ssd:Units`` with the SI base units of every unit used; the
``ssd:DefaultExperiment``), ``resources/<participant>.fmu`` (an FMU participant's file as it is;
a diagram exported as a Co-Simulation FMU the way ``toolkit cosim`` exports one for its
container, glass-box files included) and ``resources/parameters.ssv``: the values of the file's
``[participant.start]``, ``[participant.parameters]`` and ``[participant.inputs]`` tables as
hierarchical names ``participant.variable``, bound at the system (SSP 1.0, 5.3.3).

What SSP 1.0 cannot say is kept in annotations of type ``org.toolkit.cosim`` (other tools
ignore them): the macro step (on the DefaultExperiment), and per component ``interface``,
``substeps``, ``feedthrough``, ``validate`` and ``run="diagram"`` for a diagram participant, so
that :func:`toolkit.fmi.ssp.load_ssp` runs the archive exactly as the connection file runs.
The SSD validates against the SSP 1.0 schemas; the archive is written atomically.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

from toolkit.errors import FmiError
from toolkit.fmi.connections import OpenSetup
from toolkit.fmi.participants import DiagramParticipant
from toolkit.fmi.ssp import ANNOTATION, NS, SSD
from toolkit.fmi.units import unit_definition

PARAMETERS = "resources/parameters.ssv"
#: Fixed timestamp of the archive members: identical inputs give an identical archive.
_EPOCH = (1980, 1, 1, 0, 0, 0)


def _e(parent, prefix: str, tag: str, **attributes):
    from lxml import etree

    element = etree.SubElement(parent, f"{{{NS[prefix]}}}{tag}")
    for key, value in attributes.items():
        if value is not None:
            element.set(key, str(value))
    return element


def _settings(parent, **attributes) -> None:
    annotations = _e(parent, "ssd", "Annotations")   # of ssc:TAnnotations, in ssd's namespace
    annotation = _e(annotations, "ssc", "Annotation", type=ANNOTATION)
    _e(annotation, "tk", "Settings", **attributes)


def _variables(fmu: Path) -> dict[str, tuple[str, str, str]]:
    """``{name: (causality, type, unit)}`` of an FMU's variables (a declared type's unit too)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    found = {}
    for v in md.modelVariables:
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""
        found[v.name] = (v.causality, "Real" if v.type in ("Real", "Float64") else v.type, unit)
    return found


def _number(value: float) -> str:
    return repr(float(value))


def _diagram_fmu(opened: OpenSetup, name: str, out_dir: Path, fmi_version: int) -> Path:
    from toolkit.fmi.export import build_fmu

    s = opened.setup
    diagram = opened.diagrams.get(name)
    p = next(x for x in opened.participants if x.name == name)
    source = diagram if diagram is not None else p.flat
    return build_fmu(source, fmi_version, out_dir, stop_time=s.stop_time,
                     model_identifier=name).path


def ssd_document(opened: OpenSetup, fmus: dict[str, Path]):
    """The lxml root of ``SystemStructure.ssd`` for ``opened`` whose participants' FMUs are
    ``fmus`` (participant name -> file)."""
    from lxml import etree

    s = opened.setup
    root = etree.Element(f"{{{NS['ssd']}}}SystemStructureDescription",
                         nsmap={k: v for k, v in NS.items() if k in ("ssd", "ssc", "tk")},
                         version="1.0", name=s.path.stem, generationTool="toolkit")
    system = _e(root, "ssd", "System", name=s.path.stem, description=s.description or None)
    units: dict[str, None] = {}
    values: dict[str, float] = {}
    elements = _e(system, "ssd", "Elements")
    for spec, p in zip(s.participants, opened.participants):
        variables = _variables(fmus[p.name])
        # a diagram of ours runs as that diagram again; a participant given as an FMU file (a
        # glass-box one runs as a diagram here) stays the FMU component it was
        diagram = isinstance(p, DiagramParticipant) and spec.fmu is None
        given = {**spec.parameters, **spec.start, **spec.inputs}
        comp = _e(elements, "ssd", "Component", name=p.name, type="application/x-fmu-sharedlibrary",
                  source=f"resources/{p.name}.fmu",
                  implementation={"CS": "CoSimulation", "ME": "ModelExchange"}.get(
                      spec.interface) if not diagram else "CoSimulation")
        connectors = _e(comp, "ssd", "Connectors")
        names = [(n, "input") for n in p.inputs] + [(n, "output") for n in p.outputs]
        # a parameter gets a connector of its own; a start value of a state or an output is
        # bound by its variable's name (SSP 1.0: "parameters or other variables")
        names += [(n, "parameter") for n in given
                  if n not in p.inputs and n not in p.outputs
                  and variables.get(n, ("parameter",))[0] == "parameter"]
        for name, kind in names:
            causality, vtype, unit = variables.get(name, ("", "Real", ""))
            c = _e(connectors, "ssd", "Connector", name=name, kind=kind)
            if vtype == "Real":
                _e(c, "ssc", "Real", unit=unit or None)
                if unit:
                    units[unit] = None
            elif vtype in ("Integer", "Boolean", "String"):
                _e(c, "ssc", vtype)
        values.update({f"{p.name}.{k}": v for k, v in given.items()})
        settings = {"run": "diagram"} if diagram else {
            "interface": spec.interface, "substeps": spec.substeps,
            "feedthrough": None if spec.feedthrough is None else str(spec.feedthrough).lower(),
            "validate": str(spec.validate).lower()}
        _settings(comp, **settings)
    if values:
        bindings = _e(system, "ssd", "ParameterBindings")
        system.insert(0, bindings)
        _e(bindings, "ssd", "ParameterBinding", source=PARAMETERS)
    connections = _e(system, "ssd", "Connections")
    for a, b in opened.connections:
        (pa, va), (pb, vb) = a.split(".", 1), b.split(".", 1)
        _e(connections, "ssd", "Connection", startElement=pa, startConnector=va,
           endElement=pb, endConnector=vb)
    if units:
        table = _e(root, "ssd", "Units")
        for unit in units:
            definition = unit_definition(unit)
            u = _e(table, "ssc", "Unit", name=unit)
            base = dict(definition.base)
            _e(u, "ssc", "BaseUnit", factor=_number(definition.factor) if definition.factor != 1
               else None, offset=_number(definition.offset) if definition.offset else None,
               **{k: v for k, v in base.items()})
    experiment = _e(root, "ssd", "DefaultExperiment", startTime=_number(s.start_time),
                    stopTime=_number(s.stop_time))
    _settings(experiment, stepSize=_number(s.step_size))
    return root, values


def ssv_document(values: dict[str, float], name: str):
    """The lxml root of an ``.ssv`` parameter set of Real ``values``."""
    from lxml import etree

    root = etree.Element(f"{{{NS['ssv']}}}ParameterSet", nsmap={"ssv": NS["ssv"]},
                         version="1.0", name=name)
    params = _e(root, "ssv", "Parameters")
    for key, value in values.items():
        _e(_e(params, "ssv", "Parameter", name=key), "ssv", "Real", value=_number(value))
    return root


def export_ssp(opened: OpenSetup, out: Path | str, *, fmi_version: int = 2) -> Path:
    """Write the connection setup ``opened`` as the SSP ``out`` (diagrams exported as FMI
    ``fmi_version`` FMUs; FMPy's SSP master takes FMI 2.0 only) and return its path."""
    from lxml import etree

    from toolkit.paths import atomic_write, build_dir

    out = Path(out)
    if out.suffix.lower() != ".ssp":
        raise FmiError(f"{out}: an SSP file is named *.ssp")
    work = build_dir() / "ssp" / f"{out.stem}_fmus"
    fmus = {}
    for spec, p in zip(opened.setup.participants, opened.participants):
        fmus[p.name] = (spec.fmu if spec.fmu is not None
                        else _diagram_fmu(opened, p.name, work, fmi_version))
    root, values = ssd_document(opened, fmus)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        def add(name: str, data: bytes) -> None:
            zf.writestr(zipfile.ZipInfo(name, _EPOCH), data, zipfile.ZIP_DEFLATED)

        add(SSD, etree.tostring(root, xml_declaration=True, encoding="UTF-8",
                                pretty_print=True))
        if values:
            add(PARAMETERS, etree.tostring(ssv_document(values, f"{out.stem} parameters"),
                                           xml_declaration=True, encoding="UTF-8",
                                           pretty_print=True))
        for name, path in fmus.items():
            add(f"resources/{name}.fmu", Path(path).read_bytes())
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FmiError(f"cannot create the folder of {out}: {exc.strerror}") from None
    atomic_write(out, buffer.getvalue())
    return out


__all__ = ["export_ssp", "ssd_document", "ssv_document", "PARAMETERS"]
