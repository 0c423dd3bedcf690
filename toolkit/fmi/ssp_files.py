"""The XML files of an SSP 1.0 archive: the namespaces, each file parsed with its line numbers
(:class:`SspFile`, whose errors name the archive, the file and the line), the archive members
a ``source`` names, and the parameter values of an ``ssd:ParameterBinding`` (inline or ``.ssv``,
its ``prefix``, an ``ssd:ParameterMapping`` inline or ``.ssm``, units converted to the
connector's). The structure of the system: :mod:`toolkit.fmi.ssp`."""

from __future__ import annotations

import re
import zipfile
from pathlib import Path, PurePosixPath

from toolkit.errors import FmiError

#: The namespaces of SSP 1.0 (and this toolkit's annotation).
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
      "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
      "tk": "urn:toolkit:cosim"}
#: ``type`` of this toolkit's annotations.
ANNOTATION = "org.toolkit.cosim"
SSD = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET = "application/x-ssp-parameter-set"
PARAMETER_MAPPING = "application/x-ssp-parameter-mapping"


def tag(prefix: str, name: str) -> str:
    return f"{{{NS[prefix]}}}{name}"


class SspFile:
    """One XML file of the archive, parsed with line numbers, and its error messages."""

    def __init__(self, ssp: Path, zf: zipfile.ZipFile, name: str, referrer: str = ""):
        from lxml import etree

        self.ssp, self.name = ssp, name
        try:
            data = zf.read(name)
        except KeyError:
            raise FmiError(f"{ssp}:{referrer}: names {name!r}, which the archive does not "
                           "contain" if referrer else f"{ssp}: the archive has no {name}") from None
        try:
            self.root = etree.fromstring(data, etree.XMLParser(resolve_entities=False))
        except etree.XMLSyntaxError as exc:
            raise FmiError(f"{ssp}:{name}:{exc.lineno}: not well-formed XML: {exc.msg}") from None

    def error(self, element, text: str) -> FmiError:
        line = getattr(element, "sourceline", None)
        return FmiError(f"{self.ssp}:{self.name}" + (f":{line}" if line else "") + f": {text}")


def number(doc: SspFile, element, attribute: str, default: float | None = None) -> float:
    raw = element.get(attribute)
    if raw is None:
        if default is None:
            raise doc.error(element, f"{describe(element)} lacks the attribute {attribute}")
        return default
    try:
        return float(raw)
    except ValueError:
        raise doc.error(element, f"{describe(element)} {attribute}={raw!r} is not a "
                        "number") from None


def describe(element) -> str:
    tag = element.tag if isinstance(element.tag, str) else "?"
    name = element.get("name")
    return f"<{tag.rsplit('}', 1)[-1]}" + (f" name={name!r}>" if name else ">")


def member(doc: SspFile, element, source: str) -> str:
    """The archive member a relative ``source`` URI names."""
    if not source or re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", source) or source.startswith("/"):
        raise doc.error(element, f"{describe(element)} source={source!r}: only files inside the "
                        "archive (a relative path such as resources/plant.fmu) are supported")
    parts = PurePosixPath(source).parts
    if ".." in parts:
        raise doc.error(element, f"{describe(element)} source={source!r} leaves the archive")
    return str(PurePosixPath(*parts))


def unit_table(doc: SspFile, element) -> dict[str, tuple[dict[str, int], float, float]]:
    """``{name: (SI base exponents, factor, offset)}`` of the ``ssc:Unit`` definitions in the
    ``Units`` child of ``element`` (of an SSD or an SSV)."""
    table = {}
    for u in element.findall("*/ssc:Unit", NS):
        base = u.find("ssc:BaseUnit", NS)
        if base is None:
            raise doc.error(u, f"unit {u.get('name')!r} has no ssc:BaseUnit")
        exponents = {k: int(v) for k, v in base.attrib.items() if k not in ("factor", "offset")
                     and int(v)}
        table[u.get("name")] = (exponents, number(doc, base, "factor", 1.0),
                                number(doc, base, "offset", 0.0))
    return table


def convert(doc: SspFile, element, value: float, unit: str, target: str | None,
             units: dict) -> float:
    """``value`` [``unit``] in the unit ``target`` of the connector it binds (by the files'
    ssc:Unit definitions, else the Modelica unit syntax of :mod:`toolkit.fmi.units`)."""
    from toolkit.fmi.units import unit_definition

    if not unit or unit == target:
        return value
    name = element.get("name")
    if not target:
        raise doc.error(element, f"parameter {name!r} is given in {unit!r}, and the connector "
                        "it binds declares no unit; declare the connector's unit (ssc:Real "
                        "unit=...) so that the value can be converted")

    def definition(u: str):
        if u in units:
            return units[u]
        d = unit_definition(u)
        return dict(d.base), d.factor, d.offset

    (base_a, fa, oa), (base_b, fb, ob) = definition(unit), definition(target)
    if not base_a or base_a != base_b:
        raise doc.error(element, f"parameter {name!r} is given in {unit!r}, which does not "
                        f"convert to the connector's unit {target!r}")
    return (fa * value + oa - ob) / fb


def parameter_values(doc: SspFile, parameter_set) -> list[tuple[str, float, object]]:
    values = []
    for p in parameter_set.findall("ssv:Parameters/ssv:Parameter", NS):
        name = p.get("name")
        typed = [t for t in p if isinstance(t.tag, str) and t.tag.startswith(f"{{{NS['ssv']}}}")]
        kind = typed[0].tag.rsplit("}", 1)[-1] if typed else "?"
        if kind == "Real" or kind == "Integer":
            values.append((name, number(doc, typed[0], "value"), p, typed[0].get("unit")))
        elif kind == "Boolean":
            raw = typed[0].get("value")
            values.append((name, 1.0 if raw in ("true", "1") else 0.0, p, None))
        else:
            raise doc.error(p, f"parameter {name!r} is of type {kind}; the master takes "
                            "Real, Integer and Boolean values only")
    return values


def mapping_entries(doc: SspFile, mapping) -> dict[str, tuple[str, float, float, object]]:
    """``{source name: (target name, factor, offset, element)}`` of an ssm:ParameterMapping."""
    entries = {}
    for e in mapping.findall("ssm:MappingEntry", NS):
        factor, offset = 1.0, 0.0
        for t in e:
            if not isinstance(t.tag, str) or t.tag.endswith("}Annotations"):
                continue
            if t.tag == tag("ssc", "LinearTransformation"):
                factor = number(doc, t, "factor", 1.0)
                offset = number(doc, t, "offset", 0.0)
            else:
                raise doc.error(t, f"mapping entry {e.get('source')!r}: {describe(t)} is not "
                                "supported (only ssc:LinearTransformation)")
        entries[e.get("source")] = (e.get("target"), factor, offset, e)
    return entries


def binding_values(doc: SspFile, zf, binding) -> list[tuple]:
    """``(name, value, element, document, unit, unit definitions)`` of one
    ssd:ParameterBinding, prefix and mapping applied."""
    btype = binding.get("type", PARAMETER_SET)
    if btype != PARAMETER_SET:
        raise doc.error(binding, f"parameter binding of type {btype!r}; only {PARAMETER_SET} "
                        "(.ssv) is supported")
    if binding.get("sourceBase", "SSD") != "SSD":
        raise doc.error(binding, "parameter binding with sourceBase='component' is not "
                        "supported; give the .ssv relative to the SSD")
    sets = []
    if binding.get("source"):
        ssv = SspFile(doc.ssp, zf, member(doc, binding, binding.get("source")),
                        f"{doc.name}:{binding.sourceline}")
        sets.append((ssv, ssv.root))
    sets += [(doc, s) for s in binding.findall("ssd:ParameterValues/ssv:ParameterSet", NS)]
    mapping = {}
    m = binding.find("ssd:ParameterMapping", NS)
    if m is not None:
        if m.get("type", PARAMETER_MAPPING) != PARAMETER_MAPPING:
            raise doc.error(m, f"parameter mapping of type {m.get('type')!r}; only "
                            f"{PARAMETER_MAPPING} (.ssm) is supported")
        if m.get("source"):
            ssm = SspFile(doc.ssp, zf, member(doc, m, m.get("source")),
                            f"{doc.name}:{m.sourceline}")
            mapping = mapping_entries(ssm, ssm.root)
        else:
            inline = m.find("ssm:ParameterMapping", NS)
            mapping = mapping_entries(doc, inline) if inline is not None else {}
    prefix = binding.get("prefix", "")
    values = []
    for where, s in sets:
        units = {**unit_table(doc, doc.root), **unit_table(where, s)}
        for name, value, element, unit in parameter_values(where, s):
            name = prefix + name
            if name in mapping:
                name, factor, offset, _ = mapping[name]
                if (factor, offset) != (1.0, 0.0):   # the transformation gives the unit
                    value, unit = factor * value + offset, None
            values.append((name, value, element, where, unit, units))
    return values


__all__ = ["NS", "ANNOTATION", "SSD", "FMU_TYPE", "PARAMETER_SET", "PARAMETER_MAPPING", "SspFile",
           "tag", "number", "describe", "member", "unit_table", "convert", "parameter_values",
           "mapping_entries", "binding_values"]
