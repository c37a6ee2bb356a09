import math

import pytest

from controllers.control.ndo import DisturbanceObserver


def double_integrator(delta, u, steps, h, v0=0.0):
    v = v0
    yield v
    for k in range(steps):
        v += h * (u(k) + delta(k))
        yield v


def test_constant_disturbance_error_decays_at_rate_lambda():
    h, lam, delta = 0.001, 6.0, 0.015
    ndo = DisturbanceObserver([0.0, lam], h)
    u = lambda k: 0.3 * math.sin(0.01 * k)  # noqa: E731
    errors = []
    for k, v in enumerate(double_integrator(lambda k: delta, u, 2000, h)):
        dhat = ndo.update(v, u(k - 1) if k else 0.0)
        errors.append(delta - dhat)
    # e(t) = e(0) exp(−λ t), eq. (17): the measured rate is λ
    t1, t2 = 0.5, 1.5
    rate = math.log(errors[round(t1 / h)] / errors[round(t2 / h)]) / (t2 - t1)
    assert rate == pytest.approx(lam, rel=1e-9)
    assert errors[0] == delta and abs(errors[-1]) < delta * math.exp(-lam * 1.9)


def test_first_entry_of_gain_does_not_change_estimate():
    h = 0.001
    a, b = DisturbanceObserver([0.0, 6.0], h), DisturbanceObserver([3.0, 6.0], h)
    for k, v in enumerate(double_integrator(lambda k: 0.01 * (k % 7), lambda k: 0.1, 100, h)):
        assert a.update(v, 0.1 if k else 0.0) == b.update(v, 0.1 if k else 0.0)


@pytest.mark.parametrize("gain", [[0.0, 0.0], [1.0, -2.0], [6.0]])
def test_rejects_gains_without_positive_lambda(gain):
    with pytest.raises(ValueError):
        DisturbanceObserver(gain, 0.001)
