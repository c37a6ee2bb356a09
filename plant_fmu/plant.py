"""Thin, fast wrapper around one instance of a Co-Simulation FMU (FMI 2.0 through fmpy's
FMU2Slave, FMI 3.0 through FMU3Slave, chosen from its model description).

The variables it reads and sets each step are named once, in `Ports` (the built-in robot's
own names by default); per step the orchestrator calls ``state_outputs``, ``set_inputs``,
``truth_outputs`` and ``do_step``, each a single FMI call through ctypes with argument
arrays bound when the instance is made.  The FMU zip is extracted once per file per process.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import math
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from numbers import Integral, Real
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import fmpy
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave, fmi3Boolean
from fmpy.model_description import ModelDescription

from plant_fmu.fmu_file import INTEGER_TYPES, FmuInfo, Variable, read_fmu

STATE_OUTPUTS = ("x", "y", "theta", "v", "omega", "vx", "vy")  # the state the agents see
TRUTH_OUTPUTS = ("delta_x", "delta_y", "ax", "ay")  # what only the log sees (under the torques)
OUTPUT_NAMES: tuple[str, ...] = STATE_OUTPUTS + TRUTH_OUTPUTS
TORQUE_INPUTS = ("tau_l", "tau_r")
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
_WARNING = 1  # fmi2Warning, fmi3Warning: a status above it is a failure


@dataclass(frozen=True)
class Ports:
    """The FMU variables of the per-step calls, by name: `state` (read before the step's
    inputs), the two `inputs`, and `truth` (read under them; any number, also none)."""

    state: tuple[str, ...] = STATE_OUTPUTS
    inputs: tuple[str, ...] = TORQUE_INPUTS
    truth: tuple[str, ...] = TRUTH_OUTPUTS


@functools.cache
def _extract(path: Path, guid: str) -> str:
    """Extract the FMU once per file version (its GUID is part of the key)."""
    del guid
    unzip_dir = tempfile.mkdtemp(prefix=f"{path.stem}-fmu-")
    atexit.register(shutil.rmtree, unzip_dir, True)
    try:
        fmpy.extract(str(path), unzip_dir)
    except OSError as exc:  # a full disk: said with the directory it could not fill
        raise OSError(exc.errno, exc.strerror, exc.filename or unzip_dir) from None
    return unzip_dir


class BatchCalls(NamedTuple):
    """An instance's per-step calls as addresses, for plant_fmu.batch: its FMI version, its
    component (instance), its doStep and its get of reals (fmi2GetReal, fmi3GetFloat64),
    and the value references of its state and truth ports (address, count)."""

    fmi: int
    component: int
    do_step: int
    get: int
    state: tuple[int, int]
    truth: tuple[int, int]


class PlantError(RuntimeError):
    """An FMI call of a running plant failed (e.g. its state became non-finite); `plant` is
    the instance name."""

    def __init__(self, plant: str, message: str) -> None:
        super().__init__(f"{plant}: {message}")
        self.plant = plant


def load_fmu(fmu_path: Path) -> tuple[str, ModelDescription]:
    """(extraction directory, model description) of an FMU file, cached per process."""
    info = read_fmu(fmu_path)
    return _extract(info.path, info.guid), info.model_description


# the fmpy setter of each variable type, per FMI major version
_SETTERS = {
    2: {"Real": "setReal", "Integer": "setInteger", "Enumeration": "setInteger"},
    3: {
        "Float64": "setFloat64",
        "Float32": "setFloat32",
        "Enumeration": "setInt64",
        **{t: f"set{t}" for t in INTEGER_TYPES if t not in ("Integer", "Enumeration")},
    },
}


def parameter_values(
    variables: Mapping[str, Variable], fmi: int, parameters: Mapping[str, Any], instance_name: str
) -> dict[str, tuple[list[int], list[Any]]]:
    """Check ``parameters`` (FMU parameter names) against the FMU's `variables` (FMI major
    version `fmi`) and group them by fmpy setter: setter → (value references, values).

    Raises ValueError, prefixed with ``instance_name``, naming an unknown parameter or one
    whose value has the wrong type (an integer type accepts integral floats; a float must be
    finite; a Boolean takes true or false).
    """
    params = {v.name: v for v in variables.values() if v.causality == "parameter"}
    unknown = sorted(set(parameters) - set(params))
    if unknown:
        raise ValueError(
            f"{instance_name}: unknown plant parameter(s) {unknown}; valid names: {sorted(params)}"
        )
    groups: dict[str, tuple[list[int], list[Any]]] = {}
    for name, value in parameters.items():
        var = params[name]
        setter = "setBoolean" if var.type == "Boolean" else _SETTERS[fmi].get(var.type)
        if setter is None:
            raise ValueError(f"{instance_name}: parameter {name} ({var.type}) cannot be set")
        if var.type == "Boolean":
            if not isinstance(value, bool):
                raise ValueError(f"{instance_name}: parameter {name} must be true or false")
        elif var.type in INTEGER_TYPES:
            if isinstance(value, bool) or not (
                isinstance(value, Integral) or (isinstance(value, float) and value.is_integer())
            ):
                raise ValueError(f"{instance_name}: parameter {name} must be an integer")
            value = int(value)
        else:
            if isinstance(value, bool) or not isinstance(value, Real):
                raise ValueError(f"{instance_name}: parameter {name} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"{instance_name}: parameter {name} = {value} is not finite")
            value = float(value)
        refs, values = groups.setdefault(setter, ([], []))
        refs.append(var.vr)
        values.append(value)
    return groups


class RobotPlant:
    """One robot: an instantiated, initialised Co-Simulation FMU in step mode, its per-step
    variables those of `ports`."""

    def __init__(
        self,
        fmu_path: Path,
        instance_name: str,
        parameters: Mapping[str, Any],
        start_time: float = 0.0,
        ports: Ports = Ports(),
    ) -> None:
        """Instantiate, set ``parameters`` (FMU parameter names), initialise at start_time.

        Raises ValueError naming the offending parameter(s) if a name is unknown, a value
        has the wrong type, or the FMU rejects the values; KeyError for a port the FMU lacks.
        """
        info = read_fmu(fmu_path)
        unzip_dir = _extract(info.path, info.guid)
        values = parameter_values(info.variables, info.fmi, parameters, instance_name)
        self.instance_name = instance_name
        self.fmi = info.fmi
        self._messages: list[str] = []
        self._component: int | None = None
        self._time = float(start_time)
        self._fmu = self._instantiate(unzip_dir, info)
        self._initialize(values)
        vr = {name: v.vr for name, v in info.variables.items()}
        self._bind_step_calls(vr, ports)

    # -- setting up ------------------------------------------------------------------------

    def _instantiate(self, unzip_dir: str, info: FmuInfo) -> FMU2Slave | FMU3Slave:
        """Load the binary and instantiate it with this plant's own callbacks.

        Own callbacks per instance: fmpy's logger proxy is process-global.  The FMU
        pre-formats its messages and escapes '%' as '%%'.
        """
        cls = FMU2Slave if info.fmi == 2 else FMU3Slave
        fmu = cls(
            guid=info.guid,
            unzipDirectory=unzip_dir,
            modelIdentifier=info.model_identifier,
            instanceName=self.instance_name,
        )
        try:
            if info.fmi == 2:
                self._callbacks = fmi2CallbackFunctions()  # kept alive as long as the instance
                self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
                self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
                self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
                fmu.instantiate(callbacks=self._callbacks)
            else:
                fmu.instantiate(logMessage=self._log3)
        except Exception as exc:
            fmu.freeLibrary()
            raise RuntimeError(f"{self.instance_name}: {self._take_messages() or exc}") from exc
        self._component = fmu.component
        return fmu

    def _initialize(self, values: Mapping[str, tuple[list[int], list[Any]]]) -> None:
        """Set the parameters and initialise at the start time, ending in step mode.

        The FMU's rejection of the values becomes a ValueError; the instance is freed.
        """
        fmu = self._fmu
        try:
            if self.fmi == 2:
                fmu.setupExperiment(startTime=self._time)
            for setter, (refs, vals) in values.items():
                getattr(fmu, setter)(refs, vals)
            if self.fmi == 2:
                fmu.enterInitializationMode()
            else:
                fmu.enterInitializationMode(startTime=self._time)
            fmu.exitInitializationMode()
        except FMICallException as exc:
            message = self._take_messages() or str(exc)
            self.close()
            raise ValueError(f"{self.instance_name}: invalid plant parameters: {message}") from exc
        except BaseException:
            self.close()
            raise

    def _bind_step_calls(self, vr: Mapping[str, int], ports: Ports) -> None:
        """The per-step FMI calls, each a partial of its ctypes function over pre-built
        arguments, ctypes instances that need no conversion per call (FMI 3.0's get and set
        also take the number of values, its doStep four pointers to results)."""
        dll, component = self._fmu.dll, ctypes.c_void_p(self._component)
        prefix, real = ("fmi2", "Real") if self.fmi == 2 else ("fmi3", "Float64")
        get, put = getattr(dll, f"{prefix}Get{real}"), getattr(dll, f"{prefix}Set{real}")
        values = [ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t, ctypes.POINTER(ctypes.c_double)]
        for fn in (get, put):
            fn.argtypes = [ctypes.c_void_p, *values, *([ctypes.c_size_t] * (self.fmi == 3))]
            fn.restype = ctypes.c_int

        self._refs: dict[tuple[str, ...], Any] = {}  # the value references of each call

        def call(fn: Callable[..., int], names: tuple[str, ...]) -> tuple[Callable[[], int], Any]:
            n = ctypes.c_size_t(len(names))
            refs = self._refs[names] = (ctypes.c_uint * len(names))(*(vr[v] for v in names))
            buf = (ctypes.c_double * len(names))()
            return partial(fn, component, refs, n, buf, *((n,) if self.fmi == 3 else ())), buf

        self._ports = ports
        self._get_state, self._state_buf = call(get, ports.state)
        self._get_truth, self._truth_buf = call(get, ports.truth)
        self._set_inputs, self._input_buf = call(put, ports.inputs)
        self._get_name, self._set_name = f"{prefix}Get{real}", f"{prefix}Set{real}"
        step = getattr(dll, f"{prefix}DoStep")
        step.restype = ctypes.c_int
        self._step = partial(step, component)
        if self.fmi == 2:
            step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
            self._step_flag: tuple[Any, ...] = (ctypes.c_int(1),)
            self._terminate = None
        else:
            self._results = (fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), ctypes.c_double())
            pointers = [ctypes.c_void_p(ctypes.addressof(r)) for r in self._results]
            step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, fmi3Boolean]
            step.argtypes += [ctypes.c_void_p] * 4
            self._step_flag = (fmi3Boolean(True), *pointers)
            self._terminate = self._results[1]  # terminateSimulation

    # -- logging ---------------------------------------------------------------------------

    def _log2(self, env: object, name: bytes, status: int, category: bytes, msg: bytes) -> None:
        self._keep(status, (msg or b"").decode("utf-8", "replace").replace("%%", "%"))

    def _log3(self, env: object, status: int, category: bytes, msg: bytes) -> None:
        self._keep(status, (msg or b"").decode("utf-8", "replace"))  # not a format in FMI 3

    def _keep(self, status: int, text: str) -> None:
        self._messages.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] {text}")
        del self._messages[:-20]

    def _take_messages(self) -> str:
        text = "; ".join(self._messages)
        self._messages.clear()
        return text

    def raise_failed(self, status: int, what: str) -> None:
        """The PlantError of a failed FMI call (status above Warning), with its messages."""
        if self._component is None:
            raise PlantError(self.instance_name, f"{what} on a closed plant")
        message = self._take_messages() or f"status {_STATUS[status]}"
        raise PlantError(self.instance_name, f"{what} failed: {message}")

    # -- per step --------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """The FMU's current time (start_time plus the steps taken)."""
        return self._time

    def state_outputs(self) -> list[float]:
        """The `state` ports now (they do not depend on the inputs)."""
        status = self._get_state()
        if status > _WARNING:
            self.raise_failed(status, self._get_name)
        return self._state_buf[:]

    def truth_outputs(self) -> list[float]:
        """The `truth` ports under the inputs set now."""
        status = self._get_truth()
        if status > _WARNING:
            self.raise_failed(status, self._get_name)
        return self._truth_buf[:]

    def set_inputs(self, first: float, second: float) -> None:
        """Set the two `inputs` ports, held over the next step."""
        buf = self._input_buf
        buf[0] = first
        buf[1] = second
        status = self._set_inputs()
        if status > _WARNING:
            self.raise_failed(status, self._set_name)

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point t (must equal ``time``) by h > 0."""
        status = self._step(t, h, *self._step_flag)
        if status > _WARNING:
            self.raise_failed(status, f"DoStep(t={t!r}, h={h!r})")
        if self._terminate is not None and self._terminate.value:
            self.ended(t, h)
        self._time = t + h

    def batch_calls(self) -> BatchCalls:
        """What plant_fmu.batch needs to make this instance's per-step calls itself."""
        dll, ports = self._fmu.dll, self._ports
        prefix, real = ("fmi2", "Real") if self.fmi == 2 else ("fmi3", "Float64")

        def address(name: str) -> int:
            return ctypes.cast(getattr(dll, name), ctypes.c_void_p).value or 0

        def refs(names: tuple[str, ...]) -> tuple[int, int]:
            return ctypes.addressof(self._refs[names]), len(names)

        return BatchCalls(
            self.fmi,
            self._component or 0,
            address(f"{prefix}DoStep"),
            address(f"{prefix}Get{real}"),
            refs(ports.state),
            refs(ports.truth),
        )

    def ended(self, t: float, h: float) -> None:
        """The PlantError of an FMU that set terminateSimulation in its doStep from t by h."""
        raise PlantError(self.instance_name, f"the FMU ended the simulation at t = {t + h!r}")

    def stepped(self, t: float, h: float) -> None:
        """A batch did this instance's doStep from t by h."""
        self._time = t + h

    # -- lifetime --------------------------------------------------------------------------

    def close(self) -> None:
        """Terminate and free the instance (idempotent)."""
        if self._component is None:
            return
        self._component = None
        with contextlib.suppress(FMICallException):  # not in step mode: nothing to end
            self._fmu.terminate()
        self._messages.clear()
        self._fmu.freeInstance()

    def __enter__(self) -> RobotPlant:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
