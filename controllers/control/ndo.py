"""Nonlinear disturbance observer of eq. (16), one per axis.

For the axis subsystem (15) ẋ = 𝔸x + 𝔹u + 𝔹δ with x = [position, velocity], the observer (16)

    ṗ = −𝕃ᵀ𝔹 p − 𝕃ᵀ(𝔹𝕃ᵀx + 𝔸x + 𝔹u),    δ̂ = p + 𝕃ᵀx

gives, along the plant's motion, d δ̂/dt = λ (δ − δ̂) with λ = 𝕃ᵀ𝔹 (eq. 17): the first entry of
𝕃 cancels out of δ̂.  With u and δ held over a step of length h (zero-order hold, as the
plant sees them) this linear ODE is integrated exactly:

    δ̂_k = e^{−λh} δ̂_{k−1} + (1 − e^{−λh}) δ̄_k,    δ̄_k = (v_k − v_{k−1})/h − u_{k−1}

where δ̄_k is the disturbance implied by the measured velocity change over the step.  The
estimation error then decays exactly as e^{−λt} for a constant δ (eq. 17's solution).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class DisturbanceObserver:
    """NDO (16) for one axis, discretised exactly for zero-order-hold u and δ."""

    def __init__(self, gain: Sequence[float], step: float) -> None:
        if len(gain) != 2:
            raise ValueError(f"NDO gain 𝕃 must have 2 entries, got {list(gain)}")
        self.rate = float(gain[1])  # λ = 𝕃ᵀ𝔹 with 𝔹 = [0, 1]ᵀ
        if not self.rate > 0.0:
            raise ValueError(f"NDO needs λ = 𝕃ᵀ𝔹 = {self.rate} > 0 (eq. 16)")
        if not step > 0.0:
            raise ValueError(f"NDO step must be positive, got {step}")
        self.step = step
        self._decay = math.exp(-self.rate * step)
        self.estimate = 0.0  # δ̂(0) = 0, i.e. p(0) = −𝕃ᵀx(0)
        self._last_velocity: float | None = None

    def update(self, velocity: float, applied_u: float) -> float:
        """Take the velocity measured now and the u applied over the last step; return δ̂."""
        if self._last_velocity is not None:
            implied = (velocity - self._last_velocity) / self.step - applied_u
            self.estimate = self._decay * self.estimate + (1.0 - self._decay) * implied
        self._last_velocity = velocity
        return self.estimate
