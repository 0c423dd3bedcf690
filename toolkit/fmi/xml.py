"""The ``modelDescription.xml`` of FMI 2.0 and FMI 3.0, written from a :class:`~toolkit.fmi.description.ModelDescription`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:
    from toolkit.fmi.description import ModelDescription, ScalarVariable, Unknown


# ---------------------------------------------------------------------------------------- render
def _esc(text: str) -> str:
    """XML attribute value: escapes &, <, >, quotes and line breaks."""
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;").replace("\n", "&#10;").replace("\r", "&#13;")
            .replace("\t", "&#9;"))


def _num(value: float) -> str:
    """Shortest decimal that reads back as the same double."""
    text = repr(float(value))
    return "0" if text == "-0.0" else text


def _attrs(pairs) -> str:
    return "".join(f' {k}="{_esc(v)}"' for k, v in pairs if v is not None and v != "")


def _unit_xml(md: ModelDescription, indent: str) -> list[str]:
    lines = [f"{indent}<UnitDefinitions>"]
    for u in md.units:
        if not u.base:
            lines.append(f'{indent}  <Unit name="{_esc(u.name)}"/>')
            continue
        base = [(k, str(v)) for k, v in u.base]
        if u.factor != 1.0:
            base.append(("factor", _num(u.factor)))
        if u.offset != 0.0:
            base.append(("offset", _num(u.offset)))
        lines += [f'{indent}  <Unit name="{_esc(u.name)}">',
                  f"{indent}    <BaseUnit{_attrs(base)}/>", f"{indent}  </Unit>"]
    lines.append(f"{indent}</UnitDefinitions>")
    return lines if md.units else []


def _bounds(v: ScalarVariable) -> list[tuple[str, str]]:
    out = []
    if math.isfinite(v.min):
        out.append(("min", _num(v.min)))
    if math.isfinite(v.max):
        out.append(("max", _num(v.max)))
    return out


def _capabilities(md: ModelDescription, version: int, kind: str) -> list[tuple[str, str]]:
    if version == 2:
        common = [("modelIdentifier", md.model_identifier),
                  ("canNotUseMemoryManagementFunctions", "true"),
                  ("canGetAndSetFMUstate", "true"), ("canSerializeFMUstate", "true"),
                  ("providesDirectionalDerivative", "true")]
        if kind == "ModelExchange":  # with events, completedIntegratorStep keeps the reference
            return common[:1] + [("completedIntegratorStepNotNeeded",
                                  "false" if md.n_event_indicators else "true")] + common[1:]
        return common[:1] + [("canHandleVariableCommunicationStepSize", "true"),
                             ("canInterpolateInputs", "false"),
                             ("maxOutputDerivativeOrder", "0"),
                             ("canRunAsynchronuously", "false")] + common[1:]
    common = [("modelIdentifier", md.model_identifier), ("canGetAndSetFMUState", "true"),
              ("canSerializeFMUState", "true"), ("providesDirectionalDerivatives", "true"),
              ("providesAdjointDerivatives", "true")]
    if kind == "ModelExchange":
        return common + [("needsCompletedIntegratorStep",
                          "true" if md.n_event_indicators else "false")]
    return common + [("canHandleVariableCommunicationStepSize", "true"),
                     ("maxOutputDerivativeOrder", "0"), ("hasEventMode", "false"),
                     ("providesIntermediateUpdate", "false")]


def _header(md: ModelDescription, version: int) -> list[str]:
    token = ("guid", md.instantiation_token) if version == 2 else (
        "instantiationToken", md.instantiation_token)
    attrs = [("fmiVersion", "2.0" if version == 2 else "3.0"), ("modelName", md.model_name),
             token, ("description", md.description), ("generationTool", md.generation_tool),
             ("variableNamingConvention", "structured")]
    if version == 2:
        attrs.append(("numberOfEventIndicators", str(md.n_event_indicators)))
    return ['<?xml version="1.0" encoding="UTF-8"?>', f"<fmiModelDescription{_attrs(attrs)}>"]


def _experiment(md: ModelDescription) -> str:
    e = md.default_experiment
    return (f'  <DefaultExperiment startTime="{_num(e.start_time)}" stopTime="{_num(e.stop_time)}"'
            f' tolerance="{_num(e.tolerance)}" stepSize="{_num(e.step_size)}"/>')


def _log_categories(md: ModelDescription) -> list[str]:
    return (["  <LogCategories>"]
            + [f"    <Category{_attrs([('name', n), ('description', d)])}/>"
               for n, d in md.log_categories]
            + ["  </LogCategories>"])


def render_fmi2_xml(md: ModelDescription, source_files: Sequence[str] = ()) -> str:
    """``modelDescription.xml`` for FMI 2.0 (``source_files``: C files in ``sources/``)."""
    index = {v.value_reference: i + 1 for i, v in enumerate(md.variables)}  # 1-based, FMI 2
    lines = _header(md, 2)
    for kind in md.interfaces:
        files = [f'      <File name="{_esc(f)}"/>' for f in source_files]
        body = ["    <SourceFiles>", *files, "    </SourceFiles>"] if files else []
        attrs = _attrs(_capabilities(md, 2, kind))
        lines += ([f"  <{kind}{attrs}>", *body, f"  </{kind}>"] if body
                  else [f"  <{kind}{attrs}/>"])
    lines += _unit_xml(md, "  ") + _log_categories(md) + [_experiment(md), "  <ModelVariables>"]
    for v in md.variables:
        attrs = [("name", v.name), ("valueReference", str(v.value_reference)),
                 ("description", v.description), ("causality", v.causality),
                 ("variability", v.variability), ("initial", v.initial)]
        real = [("unit", v.unit)]
        if v.causality != "independent":
            real += _bounds(v)
        if v.start is not None:
            real.append(("start", _num(v.start)))
        if v.derivative_of is not None:
            real.append(("derivative", str(index[v.derivative_of])))
        lines += [f"    <!-- index {index[v.value_reference]} -->",
                  f"    <ScalarVariable{_attrs(attrs)}>", f"      <Real{_attrs(real)}/>",
                  "    </ScalarVariable>"]
    lines += ["  </ModelVariables>", "  <ModelStructure>"]

    def unknowns(tag: str, items: Sequence[Unknown]) -> list[str]:
        if not items:
            return []
        rows = [f'      <Unknown index="{index[u.value_reference]}" dependencies="'
                + " ".join(str(index[d]) for d in u.dependencies) + '"/>' for u in items]
        return [f"    <{tag}>", *rows, f"    </{tag}>"]

    lines += unknowns("Outputs", md.outputs) + unknowns("Derivatives", md.derivatives)
    lines += unknowns("InitialUnknowns", md.initial_unknowns)
    lines += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def render_fmi3_xml(md: ModelDescription) -> str:
    """``modelDescription.xml`` for FMI 3.0."""
    lines = _header(md, 3)
    for kind in md.interfaces:
        lines.append(f"  <{kind}{_attrs(_capabilities(md, 3, kind))}/>")
    lines += _unit_xml(md, "  ") + _log_categories(md) + [_experiment(md), "  <ModelVariables>"]
    for v in md.variables:
        attrs = [("name", v.name), ("valueReference", str(v.value_reference)),
                 ("description", v.description), ("causality", v.causality),
                 ("variability", v.variability), ("initial", v.initial), ("unit", v.unit)]
        if v.causality != "independent":
            attrs += _bounds(v)
        if v.start is not None:
            attrs.append(("start", _num(v.start)))
        if v.derivative_of is not None:
            attrs.append(("derivative", str(v.derivative_of)))
        lines.append(f"    <Float64{_attrs(attrs)}/>")
    lines += ["  </ModelVariables>", "  <ModelStructure>"]

    def unknowns(tag: str, items: Sequence[Unknown]) -> list[str]:
        return [f'    <{tag} valueReference="{u.value_reference}" dependencies="'
                + " ".join(str(d) for d in u.dependencies) + '"/>' for u in items]

    lines += unknowns("Output", md.outputs) + unknowns("ContinuousStateDerivative", md.derivatives)
    lines += unknowns("InitialUnknown", md.initial_unknowns)
    lines += [f'    <EventIndicator valueReference="{v.value_reference}"/>'
              for v in md.by_role("event_indicator")]
    lines += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


__all__ = ["render_fmi2_xml", "render_fmi3_xml"]
