"""Build the DiffDriveRobot FMU (FMI 2.0 Co-Simulation) from plant_fmu/src with gcc.

Layout of the C sources, as in the Modelica Reference-FMUs:

- ``src/fmi2/fmi2Functions.c``: the whole FMI 2.0 Co-Simulation API, written once;
- ``src/fmi2/model.h``: the interface between that layer and a model;
- ``src/DiffDriveRobot/model.c``: the model (equations, disturbance, RK4, PRNG);
- ``config.h``: generated here from the variable table below.

The variable table below is the single source of truth for the FMU's interface: it renders
both ``modelDescription.xml`` and the C header ``config.h`` (value references, start values,
GUID) that both C files include.  The GUID is derived from the
build hash, so a changed source, table or compile flag gives a new GUID and a new file name.

The result is cached as ``build/DiffDriveRobot-<hash12>.fmu`` under the checkout root; it is
rebuilt only when that file is missing (or ``force=True``) and always written atomically
(temporary file + ``os.replace``), so concurrent builders never expose a half-written zip.

Run ``python -m plant_fmu.build`` to build and print the path.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

MODEL_IDENTIFIER = "DiffDriveRobot"
SRC_DIR = Path(__file__).resolve().parent / "src"
FMI_LAYER_DIR = SRC_DIR / "fmi2"
MODEL_DIR = SRC_DIR / MODEL_IDENTIFIER
ROOT_DIR = Path(__file__).resolve().parents[1]
BUILD_DIR = ROOT_DIR / "build"
CONFIG_HEADER = "config.h"
C_SOURCES = (FMI_LAYER_DIR / "fmi2Functions.c", MODEL_DIR / "model.c")
SOURCE_FILES = tuple(p.name for p in C_SOURCES)  # <SourceFiles>, flat in the FMU's sources/
# Length of the model's continuous state vector (x, y, theta, v, omega in model.c).
N_STATES = 5
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-Werror")
LDFLAGS = ("-lm",)
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
GUID_PLACEHOLDER = "@GUID@"


@dataclass(frozen=True)
class Var:
    """One scalar variable of the FMU."""

    name: str
    vr: int
    type: str  # "Real" | "Integer"
    causality: str  # "parameter" | "input" | "output"
    description: str
    unit: str | None = None
    start: float | int | None = None
    min: int | None = None
    max: int | None = None


def _p(name: str, vr: int, start: float, unit: str, description: str) -> Var:
    return Var(name, vr, "Real", "parameter", description, unit, start)


def _o(name: str, vr: int, unit: str, description: str) -> Var:
    return Var(name, vr, "Real", "output", description, unit)


# Value references: Reals 0..28, Integers 29..31 (unique across types, ordered as listed, so
# the 1-based ModelVariables index of a variable is vr + 1).
VARIABLES: tuple[Var, ...] = (
    _p("l", 0, 0.0265, "m", "distance from the body centre to each wheel"),
    _p("h", 1, 0.04, "m", "distance from the body centre to the head point (> 0)"),
    _p("r", 2, 0.02, "m", "wheel radius (> 0)"),
    _p("m_b", 3, 0.018, "kg", "body mass"),
    _p("m_w", 4, 0.007, "kg", "wheel mass"),
    _p("I_b", 5, 1.44e-4, "kg.m2", "body moment of inertia"),
    _p("I_w", 6, 1.44e-6, "kg.m2", "wheel moment of inertia"),
    _p("x0", 7, 0.0, "m", "initial head-point x"),
    _p("y0", 8, 0.0, "m", "initial head-point y"),
    _p("theta0", 9, 0.0, "rad", "initial heading"),
    _p("v0", 10, 0.0, "m/s", "initial linear speed of the body centre"),
    _p("omega0", 11, 0.0, "rad/s", "initial turn rate"),
    _p("amp_x", 12, 0.0, "m/s2", "disturbance amplitude, x axis"),
    _p("amp_y", 13, 0.0, "m/s2", "disturbance amplitude, y axis"),
    _p("dist_period", 14, 0.001, "s", "uniform: resampling period; sine: period (> 0)"),
    _p("dist_phase", 15, 0.0, "rad", "sine disturbance phase"),
    Var("tau_l", 16, "Real", "input", "left wheel torque", "N.m", 0.0),
    Var("tau_r", 17, "Real", "input", "right wheel torque", "N.m", 0.0),
    _o("x", 18, "m", "head-point x"),
    _o("y", 19, "m", "head-point y"),
    _o("theta", 20, "rad", "heading (not wrapped)"),
    _o("v", 21, "m/s", "linear speed of the body centre"),
    _o("omega", 22, "rad/s", "turn rate"),
    _o("vx", 23, "m/s", "head-point velocity x"),
    _o("vy", 24, "m/s", "head-point velocity y"),
    _o("delta_x", 25, "m/s2", "disturbance acting now, x (eq. 9)"),
    _o("delta_y", 26, "m/s2", "disturbance acting now, y (eq. 9)"),
    _o("ax", 27, "m/s2", "head-point acceleration now, x"),
    _o("ay", 28, "m/s2", "head-point acceleration now, y"),
    Var(
        "dist_kind",
        29,
        "Integer",
        "parameter",
        "disturbance: 0 none, 1 uniform amp*U[-1,1] per period, 2 constant amp, 3 sine",
        start=0,
        min=0,
        max=3,
    ),
    Var("dist_seed", 30, "Integer", "parameter", "seed of the uniform disturbance", start=1, min=0),
    Var("substeps", 31, "Integer", "parameter", "RK4 sub-steps per doStep", start=4, min=1),
)

# name: (kg, m, s, rad) exponents
UNITS: dict[str, tuple[int, int, int, int]] = {
    "m": (0, 1, 0, 0),
    "kg": (1, 0, 0, 0),
    "kg.m2": (1, 2, 0, 0),
    "rad": (0, 0, 0, 1),
    "s": (0, 0, 1, 0),
    "m/s": (0, 1, -1, 0),
    "rad/s": (0, 0, -1, 1),
    "m/s2": (0, 1, -2, 0),
    "N.m": (1, 2, -2, 0),
}

REAL_VARS = tuple(v for v in VARIABLES if v.type == "Real")
INT_VARS = tuple(v for v in VARIABLES if v.type == "Integer")
OUTPUTS = tuple(v for v in VARIABLES if v.causality == "output")


def _check_table() -> None:
    assert [v.vr for v in VARIABLES] == list(range(len(VARIABLES)))
    assert all(v.vr < len(REAL_VARS) for v in REAL_VARS)
    assert [v.vr for v in OUTPUTS] == list(range(OUTPUTS[0].vr, OUTPUTS[0].vr + len(OUTPUTS)))
    assert all(v.unit is None or v.unit in UNITS for v in VARIABLES)


_check_table()


def render_model_description(guid: str) -> str:
    """The modelDescription.xml text for the given GUID."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f'  modelName="{MODEL_IDENTIFIER}"',
        f'  guid="{guid}"',
        '  description="Differential-drive robot (Qian et al. 2019, eqs. 3-9), head-point'
        ' outputs, additive head-acceleration disturbance, fixed-step RK4"',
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
        *[f'      <File name="{name}"/>' for name in SOURCE_FILES],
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
        '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>',
        "  <ModelVariables>",
    ]
    for i, v in enumerate(VARIABLES, start=1):
        if v.causality == "parameter":
            kind = 'causality="parameter" variability="fixed" initial="exact"'
        elif v.causality == "input":
            kind = 'causality="input" variability="continuous"'
        else:
            kind = 'causality="output" variability="continuous" initial="calculated"'
        attrs = []
        if v.unit is not None:
            attrs.append(f'unit="{v.unit}"')
        if v.min is not None:
            attrs.append(f'min="{v.min}"')
        if v.max is not None:
            attrs.append(f'max="{v.max}"')
        if v.start is not None:
            attrs.append(f'start="{v.start!r}"')
        lines += [
            f"    <!-- {i} -->",
            f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}"'
            f" description={quoteattr(v.description)} {kind}>",
            f"      <{v.type} {' '.join(attrs)}/>".replace(" />", "/>"),
            "    </ScalarVariable>",
        ]
    inputs = " ".join(str(v.vr + 1) for v in VARIABLES if v.causality == "input")
    lines += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    for v in OUTPUTS:
        # Only the head acceleration feeds the inputs through; everything else is state.
        deps = inputs if v.name in ("ax", "ay") else ""
        lines.append(f'      <Unknown index="{v.vr + 1}" dependencies="{deps}"/>')
    lines += ["    </Outputs>", "    <InitialUnknowns>"]
    lines += [f'      <Unknown index="{v.vr + 1}"/>' for v in OUTPUTS]
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(lines)


def render_header(guid: str) -> str:
    """The generated C header config.h (value references, start values, GUID)."""
    kinds = {"parameter": "KIND_PARAMETER", "input": "KIND_INPUT", "output": "KIND_OUTPUT"}
    guard = f"{MODEL_IDENTIFIER.upper()}_CONFIG_H"
    out = [
        "/* Generated by plant_fmu/build.py from its variable table. Do not edit. */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        f'#define MODEL_GUID "{guid}"',
        f'#define MODEL_IDENTIFIER "{MODEL_IDENTIFIER}"',
        f"#define N_REAL {len(REAL_VARS)}",
        f"#define N_INT {len(INT_VARS)}",
        f"#define INT_VR_BASE {INT_VARS[0].vr}",
        f"#define N_OUTPUTS {len(OUTPUTS)}",
        f"#define FIRST_OUTPUT_VR {OUTPUTS[0].vr}",
        f"#define N_STATES {N_STATES}",
        "",
        "enum { KIND_PARAMETER = 0, KIND_INPUT = 1, KIND_OUTPUT = 2 };",
        "",
        "enum {",
        *[f"    VR_{v.name} = {v.vr}," for v in VARIABLES],
        "};",
        "",
        "static const char *const real_names[N_REAL] = {",
        *[f'    "{v.name}",' for v in REAL_VARS],
        "};",
        "static const int real_kinds[N_REAL] = {",
        *[f"    {kinds[v.causality]}, /* {v.name} */" for v in REAL_VARS],
        "};",
        "static const double real_starts[N_REAL] = {",
        *[f"    {float(v.start or 0.0)!r}, /* {v.name} */" for v in REAL_VARS],
        "};",
        "static const char *const int_names[N_INT] = {",
        *[f'    "{v.name}",' for v in INT_VARS],
        "};",
        "static const int int_starts[N_INT] = {",
        *[f"    {int(v.start or 0)}, /* {v.name} */" for v in INT_VARS],
        "};",
        "",
        "#endif",
        "",
    ]
    return "\n".join(out)


def _shipped_sources() -> dict[str, Path]:
    """The C files shipped in the FMU's sources/ directory, flat: name -> file."""
    files: dict[str, Path] = {}
    for directory in (FMI_LAYER_DIR, MODEL_DIR):
        for path in sorted(directory.glob("*.[ch]")):
            if path.name in files or path.name == CONFIG_HEADER:
                raise RuntimeError(f"plant_fmu/src: {path} clashes with another source file")
            files[path.name] = path
    return files


def _fmi_include_dir() -> Path:
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def build_hash() -> str:
    """sha256 over the C sources, the rendered templates, the FMI headers and the flags."""
    digest = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        digest.update(f"{label}\0{len(data)}\0".encode())
        digest.update(data)

    feed("cflags", " ".join(CFLAGS).encode())
    feed("ldflags", " ".join(LDFLAGS).encode())
    for path in sorted(p for p in SRC_DIR.rglob("*") if p.is_file()):
        feed(f"src/{path.relative_to(SRC_DIR).as_posix()}", path.read_bytes())
    feed("modelDescription.xml", render_model_description(GUID_PLACEHOLDER).encode())
    feed(CONFIG_HEADER, render_header(GUID_PLACEHOLDER).encode())
    include = _fmi_include_dir()
    for name in FMI_HEADERS:
        feed(f"fmi/{name}", (include / name).read_bytes())
    return digest.hexdigest()


def guid_from_hash(digest: str) -> str:
    """The FMU GUID for a build hash: the first 128 bits formatted as a UUID."""
    return "{" + str(uuid.UUID(hex=digest[:32])) + "}"


def fmu_path_for(digest: str) -> Path:
    """Where the FMU of a given build hash is cached."""
    return BUILD_DIR / f"{MODEL_IDENTIFIER}-{digest[:12]}.fmu"


def _atomic_write(target: Path, write) -> None:
    """Call write(fileobj) on a temp file next to target, then os.replace it into place."""
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _zip_entry(zf: zipfile.ZipFile, name: str, data: bytes, mode: int = 0o644) -> None:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o100000 | mode) << 16
    zf.writestr(info, data)


def build_fmu(force: bool = False) -> Path:
    """Build (or reuse) the FMU and return the path of the cached .fmu file."""
    if not sys.platform.startswith("linux"):
        raise RuntimeError(f"building the plant FMU is only supported on Linux, not {sys.platform}")
    digest = build_hash()
    target = fmu_path_for(digest)
    if target.is_file() and not force:
        return target
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError(
            "gcc not found on PATH: the plant FMU is compiled from C at first use; "
            "install gcc (e.g. `apt-get install gcc`) and retry"
        )
    guid = guid_from_hash(digest)
    header = render_header(guid)
    xml = render_model_description(guid)
    sources = _shipped_sources()
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=BUILD_DIR, prefix=".build-") as tmpdir:
        tmp = Path(tmpdir)
        (tmp / CONFIG_HEADER).write_text(header)
        so = tmp / f"{MODEL_IDENTIFIER}.so"
        cmd = [
            gcc,
            *CFLAGS,
            "-I",
            str(tmp),
            "-I",
            str(FMI_LAYER_DIR),
            "-I",
            str(_fmi_include_dir()),
            "-o",
            str(so),
            *map(str, C_SOURCES),
            *LDFLAGS,
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(
                f"compiling the plant FMU failed ({' '.join(cmd)}):\n{proc.stdout}{proc.stderr}"
            )
        binary = so.read_bytes()

        def write_zip(f) -> None:
            with zipfile.ZipFile(f, "w") as zf:
                _zip_entry(zf, "modelDescription.xml", xml.encode())
                _zip_entry(zf, f"binaries/linux64/{MODEL_IDENTIFIER}.so", binary, 0o755)
                for name, path in sources.items():
                    _zip_entry(zf, f"sources/{name}", path.read_bytes())
                _zip_entry(zf, f"sources/{CONFIG_HEADER}", header.encode())

        _atomic_write(target.with_suffix(".xml"), lambda f: f.write(xml.encode()))
        _atomic_write(target, write_zip)
    return target


def model_description_path(fmu_path: Path | None = None) -> Path:
    """Path of a modelDescription.xml identical to the one inside the FMU.

    It is written next to the cached FMU as ``DiffDriveRobot-<hash12>.xml`` (e.g. for
    attaching to a log).  With ``fmu_path=None`` the FMU is built first if needed.
    """
    fmu = build_fmu() if fmu_path is None else Path(fmu_path)
    xml_path = fmu.with_suffix(".xml")
    if not xml_path.is_file():
        with zipfile.ZipFile(fmu) as zf:
            data = zf.read("modelDescription.xml")
        _atomic_write(xml_path, lambda f: f.write(data))
    return xml_path


if __name__ == "__main__":
    print(build_fmu(force="--force" in sys.argv[1:]))
