import math
import random

import pytest

from controllers.control.afsmc import FuzzySwitching
from controllers.control.smc import (
    Neighbour,
    formation_error,
    formation_error_rate,
    integrate_law,
    kappa_bounds,
    law_target,
    sign,
    sliding_variable,
)


def test_error_and_surface_match_eqs_18_21():
    nbrs = [Neighbour(0.5, 0.1, 0.2, 1.0, 0.01, 0.3), Neighbour(-0.2, 0.3, -0.1, 0.0, 0.0, -0.4)]
    pos, vel, rho = 1.0, 0.2, 1.5
    e = formation_error(pos, vel, nbrs, rho)
    assert e == pytest.approx((1.0 - 0.5 - 0.3 + 1.5 * 0.1) + (1.0 + 0.2 + 0.4 + 1.5 * -0.1))
    acc = 0.05
    e_rate = formation_error_rate(vel, acc, nbrs, rho)
    assert e_rate == pytest.approx((0.1 + 1.5 * (0.05 - 0.21)) + (-0.1 + 1.5 * (0.05 + 0.1)))
    assert sliding_variable(e, e_rate, 9.0, 0.02) == pytest.approx(e_rate + 9.0 * e + 0.02)


def test_law_24_gives_sliding_dynamics():
    """With u following law (24) exactly, ṡ of eq. (23) equals −κ sgn(s) + NDO error terms."""
    rng = random.Random(3)
    c, rho, kappa = 9.0, 1.0, 0.4
    for _ in range(20):
        nbrs = [
            Neighbour(*(rng.uniform(-1, 1) for _ in range(5)), rng.uniform(-0.5, 0.5))
            for _ in range(rng.randint(1, 3))
        ]
        vel, dhat, s = rng.uniform(-1, 1), rng.uniform(-0.05, 0.05), rng.uniform(-1, 1)
        u = rng.uniform(-1, 1)
        target = law_target(vel, dhat, nbrs, c, rho, kappa * sign(s))
        g = c * rho + 1.0
        u_dot = (target - u) * g / rho  # (24): (ρ/g) u̇ + u = target
        # eq. (23) with δ_i = δ̂_i and δ_j = δ̂_j (perfect observer), δ̇ = 0, d/dt δ̂ = 0:
        s_dot = sum(
            (u - n.u)
            + (dhat - n.dhat)
            + rho * (u_dot - n.du)
            + c * ((vel - n.vel) + rho * (u - n.u) + rho * (dhat - n.dhat))
            for n in nbrs
        )
        assert s_dot == pytest.approx(-kappa * sign(s), abs=1e-12)


def test_integrate_law_is_exact_and_saturates():
    c, rho, h = 9.0, 1.0, 0.001
    u = 0.0
    for _ in range(100):
        u = integrate_law(u, 0.3, c, rho, h, 0.5)
    assert u == pytest.approx(0.3 * (1 - math.exp(-100 * h * (c * rho + 1) / rho)), rel=1e-12)
    assert integrate_law(0.49, 5.0, c, rho, 1.0, 0.5) == 0.5
    assert integrate_law(-0.49, -5.0, c, rho, 1.0, 0.5) == -0.5


def test_sign():
    assert (sign(2.0), sign(-1e-300), sign(0.0)) == (1.0, -1.0, 0.0)


def test_fuzzy_switching_adapts_towards_sign_and_stays_bounded():
    fz = FuzzySwitching([-1, -0.5, 0, 0.5, 1], width=0.3, gamma=50.0, theta_max=2.0, step=0.001)
    assert fz.output_and_adapt(0.5) == 0.0  # θ(0) = 0
    for _ in range(20000):
        fz.output_and_adapt(0.5)
        fz.output_and_adapt(-0.5)
    assert fz.output_and_adapt(0.5) > 0.5 and fz.output_and_adapt(-0.5) < -0.5
    assert max(abs(t) for t in fz.theta) <= 2.0
    assert sum(fz.memberships(0.3)) == pytest.approx(1.0)
    assert fz.memberships(1e6) == [0, 0, 0, 0, 1]


def test_kappa_bounds_of_theorem_1():
    # paper gains: c = 9, ρ = 1, λ = 6; follower 3 (d̄ = 0, b̄ = 1) and follower 1 (d̄ = b̄ = 1)
    f3 = kappa_bounds(9.0, 1.0, 6.0, d_bar=0, b_bar=1, e_star=0.02)
    assert f3 == pytest.approx({"theorem1": 0.32, "proof_end": 0.14, "sufficient": 0.32})
    f1 = kappa_bounds(9.0, 1.0, 6.0, d_bar=1, b_bar=1, e_star=0.02)
    assert f1["sufficient"] == pytest.approx(0.72) and f1["theorem1"] == pytest.approx(0.32)


def test_sufficient_bound_dominates_the_disturbance_terms_of_eq_26():
    """|(D g + λ) e_i − g Σ a_ij e_j| ≤ sufficient bound, for any errors within ±e*."""
    rng = random.Random(5)
    c, rho, lam, e_star = 9.0, 1.0, 6.0, 0.02
    g = c * rho + 1
    for _ in range(500):
        d_bar, b_bar = rng.randint(0, 3), rng.randint(0, 1)
        if d_bar + b_bar == 0:
            continue
        e_i = rng.uniform(-e_star, e_star)
        e_js = [rng.choice([-e_star, e_star]) for _ in range(d_bar)]
        term = ((d_bar + b_bar) * g + lam) * e_i - g * sum(e_js)
        bound = kappa_bounds(c, rho, lam, d_bar, b_bar, e_star)["sufficient"]
        assert abs(term) <= bound + 1e-15
