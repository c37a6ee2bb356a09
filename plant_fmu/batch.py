"""The per-step calls of many plants at once: doStep, and the state and truth reads.

A step of a large formation makes three FMI calls per robot; from Python each is a ctypes call
of a few microseconds, most of it ctypes' own (converting and checking the arguments, the
GIL), against well under a microsecond in the FMU.  `PlantBatch` makes them from C instead
(``batch.c``: one ctypes call a phase for the FMI 2.0 instances, one for the FMI 3.0 ones):
the same calls, on the same instances, in the same order, so the same numbers.  It needs gcc,
as the built-in robot does; without it the calls are made one by one.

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
from plant_fmu.plant import BatchCalls, RobotPlant

SOURCE = Path(__file__).resolve().parent / "batch.c"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-Werror")
# batch.c's doStep and get of reals, per FMI version; *status of an instance that ended
FUNCTIONS = {2: ("batch_do_step", "batch_get_real"), 3: ("batch3_do_step", "batch3_get_float64")}
TERMINATED = -1
GET_NAME = {2: "fmi2GetReal", 3: "fmi3GetFloat64"}
_POINTERS = ctypes.c_void_p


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
    for version in FUNCTIONS.values():
        step, get = (getattr(lib, name) for name in version)
        step.argtypes = [size, pointer, pointer, ctypes.c_double, ctypes.c_double, pointer]
        get.argtypes = [size, *[pointer] * 6]
        step.restype = get.restype = ctypes.c_long
    return lib


class _Read:
    """One batched get of reals over a group's instances: their references, the values."""

    def __init__(self, calls: Sequence[tuple[int, int]]) -> None:
        n = len(calls)
        self.refs = (_POINTERS * n)(*(address for address, _ in calls))
        self.counts = (ctypes.c_size_t * n)(*(count for _, count in calls))
        self.values = (ctypes.c_double * sum(self.counts))()
        self.doubles = memoryview(self.values).cast("B").cast("d")  # tolist() in one C call
        ends = [sum(self.counts[: i + 1]) for i in range(n)]
        self.slices = [slice(start, end) for start, end in zip([0, *ends[:-1]], ends, strict=True)]


class _Group:
    """The instances of one FMI version, called together: `members` index the batch's plants."""

    def __init__(self, lib: ctypes.CDLL, fmi: int, members: list[int], calls: list[BatchCalls]):
        n = len(members)
        self.fmi, self.members = fmi, members
        step, get = (getattr(lib, name) for name in FUNCTIONS[fmi])
        components = (_POINTERS * n)(*(c.component for c in calls))
        do_steps = (_POINTERS * n)(*(c.do_step for c in calls))
        gets = (_POINTERS * n)(*(c.get for c in calls))
        self.status = ctypes.c_int()
        at = ctypes.byref(self.status)
        self.step = functools.partial(step, n, components, do_steps)
        self.reads: dict[str, tuple[_Read, Callable[[], int]]] = {}
        for port in ("state", "truth"):
            read = _Read([getattr(c, port) for c in calls])
            into = (read.refs, read.counts, read.values, at)
            self.reads[port] = read, functools.partial(get, n, components, gets, *into)

    def read(self, port: str) -> tuple[int, list[list[float]]]:
        """The index (in the group) of the instance that failed, −1: none; every value."""
        read, call = self.reads[port]
        failed = call()
        values = read.doubles.tolist()
        return failed, [values[part] for part in read.slices]


class PlantBatch:
    """The per-step calls of `plants`: made from C for each FMI version's instances in plant
    order, the FMI 2.0 ones first (when gcc is there and `use_helper`), else one by one.  The
    values, and the PlantError of the first instance that fails, are those of the calls one by
    one (of a formation of mixed versions: the first failing one of its version)."""

    def __init__(self, plants: Sequence[RobotPlant], use_helper: bool = True) -> None:
        self.plants = list(plants)
        lib = helper() if use_helper else None
        self._groups: list[_Group] = []
        if lib is not None:
            calls = [p.batch_calls() for p in self.plants]
            for fmi in sorted({c.fmi for c in calls}):
                members = [i for i, c in enumerate(calls) if c.fmi == fmi]
                self._groups.append(_Group(lib, fmi, members, [calls[i] for i in members]))

    def do_step(self, t: float, h: float) -> None:
        """doStep from t by h on every plant."""
        if not self._groups:
            for plant in self.plants:
                plant.do_step(t, h)
            return
        for group in self._groups:
            failed = group.step(t, h, ctypes.byref(group.status))
            done = group.members if failed < 0 else group.members[:failed]
            for i in done:
                self.plants[i].stepped(t, h)
            if failed >= 0:
                plant = self.plants[group.members[failed]]
                if group.status.value == TERMINATED:
                    plant.ended(t, h)
                plant.raise_failed(group.status.value, f"DoStep(t={t!r}, h={h!r})")

    def state_outputs(self) -> list[list[float]]:
        """Every plant's `state` ports now."""
        return self._read("state", RobotPlant.state_outputs)

    def truth_outputs(self) -> list[list[float]]:
        """Every plant's `truth` ports under the inputs set now."""
        return self._read("truth", RobotPlant.truth_outputs)

    def _read(self, port: str, one: Callable[[RobotPlant], list[float]]) -> list[list[float]]:
        if not self._groups:
            return [one(plant) for plant in self.plants]
        if len(self._groups) == 1:
            return self._values(self._groups[0], port)
        out: list[list[float]] = [[] for _ in self.plants]
        for group in self._groups:
            for i, values in zip(group.members, self._values(group, port), strict=True):
                out[i] = values
        return out

    def _values(self, group: _Group, port: str) -> list[list[float]]:
        failed, values = group.read(port)
        if failed >= 0:
            plant = self.plants[group.members[failed]]
            plant.raise_failed(group.status.value, GET_NAME[group.fmi])
        return values
