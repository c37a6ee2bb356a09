import math

import pytest

from controllers.control.leader import (
    CircleReference,
    LineReference,
    WaypointReference,
    make_reference,
    tracking_accel,
)


def numeric_derivative(f, t, h=1e-6):
    a, b = f(t - h), f(t + h)
    return tuple((y - x) / (2 * h) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize(
    "ref",
    [
        LineReference((0.0, 0.6), (0.2, 0.1)),
        CircleReference((1.0, -1.0), 0.5, 0.3, phase=0.7),
        CircleReference((0.0, 0.0), 2.0, -0.1),
    ],
)
def test_velocity_and_acceleration_are_the_derivatives(ref):
    for t in (0.0, 1.3, 7.9):
        p = ref.at(t)
        assert p.vel == pytest.approx(numeric_derivative(lambda s: ref.at(s).pos, t), abs=1e-7)
        assert p.acc == pytest.approx(numeric_derivative(lambda s: ref.at(s).vel, t), abs=1e-7)


def test_the_paper_line():
    p = make_reference({"trajectory": "line", "start": [0.0, 0.6], "velocity": [0.2, 0.1]}).at(10)
    assert p.pos == pytest.approx((2.0, 1.6)) and p.vel == (0.2, 0.1) and p.acc == (0.0, 0.0)


def test_circle_stays_on_its_radius():
    ref = make_reference(
        {"trajectory": "circle", "center": [1, 2], "radius": 0.5, "angular_speed": 0.4}
    )
    for t in range(20):
        x, y = ref.at(t).pos
        assert math.hypot(x - 1, y - 2) == pytest.approx(0.5)


def test_waypoints_at_constant_speed_then_stop():
    ref = WaypointReference(((0.0, 0.0), (3.0, 0.0), (3.0, 4.0)), speed=0.5)
    assert ref.at(2.0).pos == pytest.approx((1.0, 0.0)) and ref.at(2.0).vel == (0.5, 0.0)
    assert ref.at(10.0).pos == pytest.approx((3.0, 2.0))
    assert ref.at(10.0).vel == pytest.approx((0.0, 0.5))
    assert ref.at(100.0).pos == (3.0, 4.0) and ref.at(100.0).vel == (0.0, 0.0)
    with pytest.raises(ValueError, match="at least 2"):
        WaypointReference(((0.0, 0.0),), 1.0)
    with pytest.raises(ValueError, match="twice"):
        WaypointReference(((0.0, 0.0), (0.0, 0.0)), 1.0)
    with pytest.raises(ValueError, match="speed"):
        WaypointReference(((0.0, 0.0), (1.0, 0.0)), 0.0)


def test_tracking_accel_is_pd_plus_feedforward():
    ref = CircleReference((0.0, 0.0), 1.0, 0.5).at(0.0)
    assert tracking_accel(ref, ref.pos, ref.vel, 4.0, 4.0) == pytest.approx(ref.acc)
    ax, ay = tracking_accel(ref, (ref.pos[0] - 0.1, ref.pos[1]), ref.vel, 4.0, 2.0)
    assert ax == pytest.approx(ref.acc[0] + 0.4) and ay == pytest.approx(ref.acc[1])


def test_unknown_trajectory():
    with pytest.raises(ValueError, match="unknown leader trajectory"):
        make_reference({"trajectory": "spiral"})
