"""The per-step calls of many plants at once: doStep, and the state and truth reads.

A step of a large formation makes three FMI calls per robot; from Python each is a ctypes call
of a few microseconds, most of it ctypes' own (converting and checking the arguments, the
GIL), against well under a microsecond in the FMU.  `PlantBatch` makes the calls of the FMI 2.0
instances from C instead (``batch.c``, one ctypes call a phase for all of them): the same
calls, on the same instances, in the same order, so the same numbers.  It needs gcc, as the
built-in robot does; without it, and for FMI 3.0 instances, the calls are made one by one.

The helper is compiled once into the per-user cache (``batch-<hash12>.so`` next to the FMU,
``plant_fmu.build.BUILD_DIR``), its name the hash of its source, the flags and the compiler.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

from plant_fmu.build import BUILD_DIR, _atomic_write, compiler_identity
from plant_fmu.plant import RobotPlant

SOURCE = Path(__file__).resolve().parent / "batch.c"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-Werror")
_POINTERS = ctypes.c_void_p
_Array = ctypes.Array  # a ctypes array (of pointers, counts or doubles)


@functools.cache
def helper() -> ctypes.CDLL | None:
    """The compiled batch.c (built at first use), or None without gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    source = SOURCE.read_bytes()
    digest = hashlib.sha256(source)
    digest.update("\0".join((*CFLAGS, compiler_identity(gcc))).encode())
    target = BUILD_DIR / f"batch-{digest.hexdigest()[:12]}.so"
    if not target.is_file():
        BUILD_DIR.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=BUILD_DIR, prefix=".build-") as tmp:
            so = Path(tmp) / "batch.so"
            command = [gcc, *CFLAGS, "-o", str(so), str(SOURCE)]
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"compiling {SOURCE.name} failed: {done.stderr.strip()}")
            _atomic_write(target, lambda f: f.write(so.read_bytes()))
    lib = ctypes.CDLL(str(target))
    size, pointer = ctypes.c_size_t, ctypes.c_void_p
    lib.batch_do_step.argtypes = [size, pointer, pointer, ctypes.c_double, ctypes.c_double]
    lib.batch_do_step.argtypes += [pointer]
    lib.batch_get_real.argtypes = [size, *[pointer] * 6]
    for function in (lib.batch_do_step, lib.batch_get_real):
        function.restype = ctypes.c_long
    return lib


class _Read:
    """One batched fmi2GetReal over the instances: their references, where the values go."""

    def __init__(self, calls: Sequence[tuple[int, int]], components: _Array, get: _Array) -> None:
        n = len(calls)
        self.components, self.get = components, get
        self.refs = (_POINTERS * n)(*(address for address, _ in calls))
        self.counts = (ctypes.c_size_t * n)(*(count for _, count in calls))
        self.values = (ctypes.c_double * sum(self.counts))()
        self._doubles = memoryview(self.values).cast("B").cast("d")  # tolist() in one C call
        ends = [sum(self.counts[: i + 1]) for i in range(n)]
        self.slices = [slice(start, end) for start, end in zip([0, *ends[:-1]], ends, strict=True)]

    def __call__(self, lib: ctypes.CDLL, status: ctypes.c_int) -> tuple[int, list[list[float]]]:
        """The index of the instance that failed (−1: none) and every instance's values."""
        n = len(self.counts)
        failed = lib.batch_get_real(
            n, self.components, self.get, self.refs, self.counts, self.values, ctypes.byref(status)
        )
        values = self._doubles.tolist()
        return failed, [values[part] for part in self.slices]


class PlantBatch:
    """The per-step calls of `plants`, in their order: those of the FMI 2.0 instances from C
    (when gcc is there, `use_helper`), the others one by one.  Values, order and errors (the
    PlantError of the first instance that fails) are those of the calls one by one."""

    def __init__(self, plants: Sequence[RobotPlant], use_helper: bool = True) -> None:
        self.plants = list(plants)
        lib = helper() if use_helper else None
        calls = [p.fmi2_calls() if lib is not None else None for p in self.plants]
        self._lib = lib
        self._batched = [i for i, c in enumerate(calls) if c is not None]
        self._single = [i for i, c in enumerate(calls) if c is None]
        batched = [c for c in calls if c is not None]
        self._status = ctypes.c_int()
        if batched:
            n = len(batched)
            self._components = (_POINTERS * n)(*(c.component for c in batched))
            self._do_step = (_POINTERS * n)(*(c.do_step for c in batched))
            get = (_POINTERS * n)(*(c.get_real for c in batched))
            self._state = _Read([c.state for c in batched], self._components, get)
            self._truth = _Read([c.truth for c in batched], self._components, get)

    def do_step(self, t: float, h: float) -> None:
        """doStep from t by h on every plant."""
        if self._batched:
            status = self._status
            n = len(self._batched)
            failed = self._lib.batch_do_step(
                n, self._components, self._do_step, t, h, ctypes.byref(status)
            )
            for i in self._batched[: n if failed < 0 else failed]:
                self.plants[i].stepped(t, h)
            if failed >= 0:
                plant = self.plants[self._batched[failed]]
                plant.raise_failed(status.value, f"DoStep(t={t!r}, h={h!r})")
        for i in self._single:
            self.plants[i].do_step(t, h)

    def state_outputs(self) -> list[list[float]]:
        """Every plant's `state` ports now."""
        return self._read(self._state if self._batched else None, RobotPlant.state_outputs)

    def truth_outputs(self) -> list[list[float]]:
        """Every plant's `truth` ports under the inputs set now."""
        return self._read(self._truth if self._batched else None, RobotPlant.truth_outputs)

    def _read(
        self, batched: _Read | None, one: Callable[[RobotPlant], list[float]]
    ) -> list[list[float]]:
        if batched is None:
            return [one(plant) for plant in self.plants]
        failed, values = batched(self._lib, self._status)
        if failed >= 0:
            self.plants[self._batched[failed]].raise_failed(self._status.value, "fmi2GetReal")
        if not self._single:
            return values
        out: list[list[float]] = [[] for _ in self.plants]
        for i, v in zip(self._batched, values, strict=True):
            out[i] = v
        for i in self._single:
            out[i] = one(self.plants[i])
        return out
