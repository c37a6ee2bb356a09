"""The plants' per-step calls made together from C (plant_fmu.batch) against one by one."""

from __future__ import annotations

import math
from contextlib import ExitStack

import pytest

from plant_fmu import build_fmu
from plant_fmu.batch import PlantBatch, helper
from plant_fmu.plant import PlantError, RobotPlant


def _plants(stack: ExitStack, fmus: list) -> list[RobotPlant]:
    start = [{"x0": 0.1 * n, "theta0": 0.2 * n} for n in range(len(fmus))]
    return [stack.enter_context(RobotPlant(f, f"r{n}", start[n])) for n, f in enumerate(fmus)]


def test_the_helper_is_built_here():
    assert helper() is not None  # gcc is there (the plant FMU needs it): the batch is used


def test_batched_calls_give_the_values_of_the_calls_one_by_one(fmu_path):
    """FMI 2.0 instances and an FMI 3.0 one among them (a call from C per version), in
    plant order."""
    fmi3 = build_fmu(fmi=3)
    fmus = [fmu_path, fmu_path, fmi3, fmu_path]
    h = 0.001
    with ExitStack() as stack:
        together = PlantBatch(_plants(stack, fmus))
        alone = PlantBatch(_plants(stack, fmus), use_helper=False)
        for k in range(300):
            states = together.state_outputs()
            assert states == alone.state_outputs()
            for n, (a, b) in enumerate(zip(together.plants, alone.plants, strict=True)):
                torque = (0.01 * math.sin(0.01 * k + n), 0.01 * math.cos(0.02 * k))
                a.set_inputs(*torque)
                b.set_inputs(*torque)
            assert together.truth_outputs() == alone.truth_outputs()
            together.do_step(k * h, h)
            alone.do_step(k * h, h)
        assert [p.time for p in together.plants] == [p.time for p in alone.plants]
        assert together.state_outputs() == alone.state_outputs()
        assert len({tuple(s) for s in together.state_outputs()}) == len(fmus)  # not one robot


def test_a_failing_instance_is_named_and_those_before_it_have_stepped(fmu_path):
    h = 0.001
    with ExitStack() as stack:
        batch = PlantBatch(_plants(stack, [fmu_path] * 3))
        batch.plants[1].do_step(0.0, h)  # ahead of the others: t = 0 is not its time
        with pytest.raises(PlantError) as failed:
            batch.do_step(0.0, h)
        assert failed.value.plant == "r1"
        assert "currentCommunicationPoint 0 differs from the FMU time 0.001" in str(failed.value)
        assert [p.time for p in batch.plants] == [h, h, 0.0]  # r2 not stepped, as one by one
        with pytest.raises(PlantError) as alone:
            batch.plants[1].do_step(0.0, h)
        assert str(alone.value) == str(failed.value)  # the same words as the call alone
