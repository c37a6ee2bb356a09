"""Thin, fast wrapper around one instance of the DiffDriveRobot FMU (via fmpy's FMU2Slave).

Per step the orchestrator calls ``set_torques``, ``do_step`` and ``outputs``; each is a single
FMI call through ctypes with pre-built argument arrays.  The FMU zip is extracted and its
model description read once per file per process.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import math
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Integral, Real
from pathlib import Path
from types import TracebackType

import fmpy
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Component,
    fmi2Real,
    fmi2ValueReference,
    fmi2Warning,
)
from fmpy.model_description import ModelDescription

OUTPUT_NAMES: tuple[str, ...] = (
    "x",
    "y",
    "theta",
    "v",
    "omega",
    "vx",
    "vy",
    "delta_x",
    "delta_y",
    "ax",
    "ay",
)
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


@functools.cache
def _load(path: str, mtime_ns: int, size: int) -> tuple[str, ModelDescription]:
    """Extract the FMU once (per path and file version) and read its model description."""
    del mtime_ns, size  # only part of the cache key
    model_description = fmpy.read_model_description(path)
    unzip_dir = tempfile.mkdtemp(prefix="DiffDriveRobot-fmu-")
    atexit.register(shutil.rmtree, unzip_dir, True)
    fmpy.extract(path, unzip_dir)
    return unzip_dir, model_description


def load_fmu(fmu_path: Path) -> tuple[str, ModelDescription]:
    """(extraction directory, model description) of an FMU file, cached per process."""
    path = Path(fmu_path).resolve()
    st = path.stat()
    return _load(str(path), st.st_mtime_ns, st.st_size)


@dataclass
class PlantState:
    """An FMU-state snapshot and the communication time it belongs to."""

    handle: object
    time: float


class RobotPlant:
    """One robot: an instantiated, initialised DiffDriveRobot FMU in step mode."""

    def __init__(
        self,
        fmu_path: Path,
        instance_name: str,
        parameters: Mapping[str, float | int],
        start_time: float = 0.0,
    ) -> None:
        """Instantiate, set ``parameters`` (FMU parameter names), initialise at start_time.

        Raises ValueError naming the offending parameter(s) if a name is unknown, a value
        has the wrong type, or the FMU rejects the values.
        """
        unzip_dir, md = load_fmu(fmu_path)
        self.instance_name = instance_name
        self.model_description = md
        self._messages: list[str] = []
        self._component: int | None = None
        self._time = float(start_time)

        variables = {v.name: v for v in md.modelVariables}
        params = {n: v for n, v in variables.items() if v.causality == "parameter"}
        unknown = sorted(set(parameters) - set(params))
        if unknown:
            raise ValueError(
                f"{instance_name}: unknown plant parameter(s) {unknown}; "
                f"valid names: {sorted(params)}"
            )
        real_vr: list[int] = []
        real_val: list[float] = []
        int_vr: list[int] = []
        int_val: list[int] = []
        for name, value in parameters.items():
            var = params[name]
            if var.type == "Integer":
                if isinstance(value, bool) or not (
                    isinstance(value, Integral) or (isinstance(value, float) and value.is_integer())
                ):
                    raise ValueError(f"{instance_name}: parameter {name} must be an integer")
                int_vr.append(var.valueReference)
                int_val.append(int(value))
            else:
                if isinstance(value, bool) or not isinstance(value, Real):
                    raise ValueError(f"{instance_name}: parameter {name} must be a number")
                if not math.isfinite(value):
                    raise ValueError(f"{instance_name}: parameter {name} = {value} is not finite")
                real_vr.append(var.valueReference)
                real_val.append(float(value))

        self._fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzip_dir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=instance_name,
        )
        # Own callbacks per instance (no fmpy logger proxy: it is process-global).  The FMU
        # pre-formats its messages and escapes '%' as '%%'.
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            self._fmu.instantiate(callbacks=self._callbacks)
        except Exception as exc:
            self._fmu.freeLibrary()
            raise RuntimeError(f"{instance_name}: {self._take_messages() or exc}") from exc
        self._component = self._fmu.component
        try:
            self._fmu.setupExperiment(startTime=self._time)
            if real_vr:
                self._fmu.setReal(real_vr, real_val)
            if int_vr:
                self._fmu.setInteger(int_vr, int_val)
            self._fmu.enterInitializationMode()
            self._fmu.exitInitializationMode()
        except FMICallException as exc:
            message = self._take_messages() or str(exc)
            self.close()
            raise ValueError(f"{instance_name}: invalid plant parameters: {message}") from exc
        except BaseException:
            self.close()
            raise

        dll = self._fmu.dll
        self._get_real = dll.fmi2GetReal
        self._set_real = dll.fmi2SetReal
        self._do_step = dll.fmi2DoStep
        for fn in (self._get_real, self._set_real):
            fn.argtypes = [
                fmi2Component,
                ctypes.POINTER(fmi2ValueReference),
                ctypes.c_size_t,
                ctypes.POINTER(fmi2Real),
            ]
            fn.restype = ctypes.c_int
        self._do_step.argtypes = [fmi2Component, fmi2Real, fmi2Real, ctypes.c_int]
        self._do_step.restype = ctypes.c_int
        n = len(OUTPUT_NAMES)
        self._out_vr = (fmi2ValueReference * n)(
            *(variables[name].valueReference for name in OUTPUT_NAMES)
        )
        self._out_buf = (fmi2Real * n)()
        self._tau_vr = (fmi2ValueReference * 2)(
            variables["tau_l"].valueReference, variables["tau_r"].valueReference
        )
        self._tau_buf = (fmi2Real * 2)()

    # -- logging ---------------------------------------------------------------------------

    def _log(self, env: object, name: bytes, status: int, category: bytes, msg: bytes) -> None:
        text = (msg or b"").decode("utf-8", "replace").replace("%%", "%")
        self._messages.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] {text}")
        del self._messages[:-20]

    def _take_messages(self) -> str:
        text = "; ".join(self._messages)
        self._messages.clear()
        return text

    def _check(self, status: int, what: str) -> None:
        if status > fmi2Warning:
            if self._component is None:
                raise RuntimeError(f"{self.instance_name}: {what} on a closed plant")
            message = self._take_messages() or f"status {_STATUS[status]}"
            raise RuntimeError(f"{self.instance_name}: {what} failed: {message}")

    # -- per step --------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """The FMU's current time (start_time plus the steps taken)."""
        return self._time

    @property
    def fmu(self) -> FMU2Slave:
        """The underlying fmpy FMU2Slave (for FMU-state handling and the like)."""
        return self._fmu

    def outputs(self) -> dict[str, float]:
        """All 11 outputs (state, head velocity, disturbance and head acceleration now)."""
        self._check(
            self._get_real(self._component, self._out_vr, len(OUTPUT_NAMES), self._out_buf),
            "fmi2GetReal",
        )
        return dict(zip(OUTPUT_NAMES, self._out_buf[:], strict=True))

    def set_torques(self, tau_l: float, tau_r: float) -> None:
        """Set the wheel torques (N m) held over the next step."""
        buf = self._tau_buf
        buf[0] = tau_l
        buf[1] = tau_r
        self._check(self._set_real(self._component, self._tau_vr, 2, buf), "fmi2SetReal")

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point t (must equal ``time``) by h > 0."""
        self._check(self._do_step(self._component, t, h, 1), f"fmi2DoStep(t={t!r}, h={h!r})")
        self._time = t + h

    # -- FMU state -----------------------------------------------------------------------

    def get_state(self) -> PlantState:
        """Snapshot of the whole instance (fmi2GetFMUstate); free it with ``free_state``."""
        return PlantState(self._fmu.getFMUstate(), self._time)

    def set_state(self, state: PlantState) -> None:
        """Restore a snapshot taken by ``get_state`` (state, time, inputs, parameters)."""
        self._fmu.setFMUstate(state.handle)
        self._time = state.time

    def free_state(self, state: PlantState) -> None:
        """Release a snapshot (fmi2FreeFMUstate)."""
        if state.handle is not None:
            self._fmu.freeFMUstate(state.handle)
            state.handle = None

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
