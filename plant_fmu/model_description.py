"""Render the FMU's ``modelDescription.xml`` (FMI 2.0 Co-Simulation) from the variable table."""

from __future__ import annotations

from collections.abc import Sequence
from xml.sax.saxutils import quoteattr

from plant_fmu.variables import (
    DEFAULT_STEP_SIZE,
    INPUTS,
    MODEL_DESCRIPTION,
    MODEL_IDENTIFIER,
    OUTPUTS,
    UNITS,
    VARIABLES,
    Var,
)

_KINDS = {
    "parameter": 'causality="parameter" variability="fixed" initial="exact"',
    "input": 'causality="input" variability="continuous"',
    "output": 'causality="output" variability="continuous" initial="calculated"',
}


def render_model_description(guid: str, source_files: Sequence[str]) -> str:
    """The modelDescription.xml text for the given GUID; ``source_files`` are the C files
    (relative to the FMU's sources/ directory) an importer compiles."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  guid="{guid}"',
        f"  description={quoteattr(MODEL_DESCRIPTION)}",
        '  generationTool="formation-cosim plant_fmu/build.py"',
        '  variableNamingConvention="flat"',
        '  numberOfEventIndicators="0">',
        "  <CoSimulation",
        f'    modelIdentifier="{MODEL_IDENTIFIER}"',
        '    needsExecutionTool="false"',
        '    canHandleVariableCommunicationStepSize="true"',
        '    canInterpolateInputs="false"',
        '    maxOutputDerivativeOrder="0"',
        '    canRunAsynchronuously="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false"',
        '    canNotUseMemoryManagementFunctions="false"',
        '    canGetAndSetFMUstate="true"',
        '    canSerializeFMUstate="false"',
        '    providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f"      <File name={quoteattr(name)}/>" for name in source_files],
        "    </SourceFiles>",
        "  </CoSimulation>",
        "  <UnitDefinitions>",
    ]
    for name, (kg, m, s, rad) in UNITS.items():
        exps = {"kg": kg, "m": m, "s": s, "rad": rad}
        attrs = " ".join(f'{k}="{e}"' for k, e in exps.items() if e)
        lines.append(f'    <Unit name="{name}"><BaseUnit {attrs}/></Unit>')
    lines += [
        "  </UnitDefinitions>",
        "  <LogCategories>",
        '    <Category name="logError" description="errors (always reported)"/>',
        "  </LogCategories>",
        f'  <DefaultExperiment startTime="0" stopTime="1" stepSize="{DEFAULT_STEP_SIZE!r}"/>',
        "  <ModelVariables>",
    ]
    for i, v in enumerate(VARIABLES, start=1):
        lines += [f"    <!-- {i} -->", *_scalar_variable(v)]
    inputs = " ".join(str(v.vr + 1) for v in INPUTS)
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    for v in OUTPUTS:
        deps = inputs if v.feedthrough else ""
        lines.append(f'      <Unknown index="{v.vr + 1}" dependencies="{deps}"/>')
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{v.vr + 1}"/>' for v in OUTPUTS]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def _scalar_variable(v: Var) -> list[str]:
    attrs = []
    if v.unit is not None:
        attrs.append(f'unit="{v.unit}"')
    if v.min is not None:
        attrs.append(f'min="{v.min}"')
    if v.max is not None:
        attrs.append(f'max="{v.max}"')
    if v.start is not None:
        attrs.append(f'start="{v.start!r}"')
    return [
        f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}"'
        f" description={quoteattr(v.description)} {_KINDS[v.causality]}>",
        f"      <{v.type} {' '.join(attrs)}/>".replace(" />", "/>"),
        "    </ScalarVariable>",
    ]
