"""One robot's controller as a step function: inputs of step k in, share and command out.

`make_agent(config)` builds a follower (SMC-NDO, SMC or AFSMC) or the leader from its
typed configuration (controllers.config.AgentConfig).
Neighbour information arrives with one step of delay (DESIGN.md): at step k a follower has
its own state of step k and its in-neighbours' shares of step k−1.  It propagates each share
over that step with the neighbour's applied u and δ̂ (`predict`), so that the law sees
quantities at t_k as the paper's delay-free analysis assumes.

On an impaired network (the scenario's `[network]`) a share may be older (it is propagated
over its age) or missing: a neighbour whose newest share is older than the network's
max_age is left out of eqs. (18)–(24), which then run over the others (D = their number).
With every neighbour lost the follower coasts: u relaxes through the law's own first-order
dynamics to −δ̂, i.e. no acceleration but the disturbance's rejection, until a neighbour
is heard again.  The paper has no rule for this; coasting keeps a follower of a moving
formation near its course, where stopping would leave it behind.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from controllers.comm.messages import Command, Share, State
from controllers.config import AgentConfig, FollowerLaw, LeaderLaw
from controllers.control.afsmc import FuzzySwitching
from controllers.control.leader import tracking_accel
from controllers.control.ndo import DisturbanceObserver
from controllers.control.robot import RobotParams, torques_from_accel
from controllers.control.smc import (
    Neighbour,
    formation_error,
    formation_error_rate,
    integrate_law,
    law_target,
    sign,
    sliding_variable,
)

AXES = (0, 1)


class Agent(Protocol):
    id: int
    in_neighbours: tuple[int, ...]

    def step(self, state: State, shares: Mapping[int, Share]) -> tuple[Share, Command]: ...


def predict(share: Share, dt: float, offset: tuple[float, float]) -> tuple[Neighbour, ...]:
    """A neighbour's share carried over its age dt to now, per axis (x, y): dt = h for the
    share of step k−1 at step k (lockstep); more when it is older (real time)."""
    out = []
    for pos, vel, u, du, dhat, d in (
        (share.x, share.vx, share.ux, share.dux, share.dhat_x, offset[0]),
        (share.y, share.vy, share.uy, share.duy, share.dhat_y, offset[1]),
    ):
        acc = u + dhat
        pos_now = pos + dt * vel + 0.5 * dt * dt * acc
        out.append(Neighbour(pos_now, vel + dt * acc, u, du, dhat, d))
    return tuple(out)


class Follower:
    """A follower running law (24) with the switching term of its method."""

    def __init__(self, config: AgentConfig, law: FollowerLaw) -> None:
        if not config.links:
            raise ValueError(f"follower {config.id} has no in-neighbours")
        self.id = config.id
        self.method = law.method
        self.h = config.step
        self.c = law.c
        self.rho = law.rho
        self.u_max = config.u_max
        self.robot = config.robot
        self.in_neighbours = config.in_neighbours
        self.offsets = {link.source: link.offset for link in config.links}
        self.kappa = law.kappa
        self.dhat_in_surface = law.dhat_in_surface
        self.observers = (
            [DisturbanceObserver(law.ndo_gain, self.h) for _ in AXES]
            if self.method == "smc_ndo"
            else None
        )
        gains = law.fuzzy
        self.fuzzy = (
            [
                FuzzySwitching(gains.centers, gains.width, gains.gamma, gains.theta_max, self.h)
                for _ in AXES
            ]
            if self.method == "afsmc"
            else None
        )
        self.u = [0.0, 0.0]  # u applied over the last step; u(0) = 0 (law 24)

    def _switching(self, axis: int, s: float) -> float:
        if self.fuzzy is not None:
            return self.fuzzy[axis].output_and_adapt(s)
        return self.kappa * sign(s)

    def step(self, state: State, shares: Mapping[int, Share]) -> tuple[Share, Command]:
        pos, vel = (state.x, state.y), (state.vx, state.vy)
        dhat = [0.0, 0.0]
        if self.observers is not None:
            dhat = [self.observers[a].update(vel[a], self.u[a]) for a in AXES]
        u_prev = list(self.u)
        s = [0.0, 0.0]
        predicted = [
            predict(shares[j], (state.k - shares[j].k) * self.h, self.offsets[j])
            for j in self.in_neighbours
            if j in shares  # a neighbour lost to the network is left out (controllers.neighbours)
        ]
        if state.k == 0:  # nobody has shared yet: u(0) = 0 is applied
            pass
        elif not predicted:  # every neighbour lost: coast (u relaxes to −δ̂: no acceleration)
            for a in AXES:
                target = -dhat[a]
                self.u[a] = integrate_law(u_prev[a], target, self.c, self.rho, self.h, self.u_max)
        else:
            for a in AXES:
                nbrs = [per_axis[a] for per_axis in predicted]
                e = formation_error(pos[a], vel[a], nbrs, self.rho)
                e_rate = formation_error_rate(vel[a], u_prev[a] + dhat[a], nbrs, self.rho)
                s[a] = sliding_variable(e, e_rate, self.c, dhat[a] if self.dhat_in_surface else 0.0)
                switching = self._switching(a, s[a])
                target = law_target(vel[a], dhat[a], nbrs, self.c, self.rho, switching)
                self.u[a] = integrate_law(u_prev[a], target, self.c, self.rho, self.h, self.u_max)
        du = [(self.u[a] - u_prev[a]) / self.h for a in AXES]
        return _outputs(state, self.robot, self.u, du, s, dhat)


class Leader:
    """The leader: PD tracking of its reference, no neighbours, no disturbance estimate."""

    in_neighbours: tuple[int, ...] = ()

    def __init__(self, config: AgentConfig, law: LeaderLaw) -> None:
        self.id = config.id
        self.h = config.step
        self.u_max = config.u_max
        self.robot = config.robot
        self.reference = law.reference
        self.kp, self.kv = law.kp, law.kv
        self.u = [0.0, 0.0]

    def step(self, state: State, shares: Mapping[int, Share]) -> tuple[Share, Command]:
        ref = self.reference.at(state.t)
        wanted = tracking_accel(ref, (state.x, state.y), (state.vx, state.vy), self.kp, self.kv)
        u_prev = list(self.u)
        self.u = [min(self.u_max, max(-self.u_max, w)) for w in wanted]
        du = [0.0, 0.0] if state.k == 0 else [(self.u[a] - u_prev[a]) / self.h for a in AXES]
        return _outputs(state, self.robot, self.u, du, [0.0, 0.0], [0.0, 0.0])


def _outputs(
    state: State,
    robot: RobotParams,
    u: list[float],
    du: list[float],
    s: list[float],
    dhat: list[float],
) -> tuple[Share, Command]:
    tau_l, tau_r = torques_from_accel(u[0], u[1], state.theta, state.v, state.omega, robot)
    k, t = state.k, state.t
    share = Share(k, t, state.x, state.y, state.vx, state.vy, u[0], u[1], du[0], du[1], *dhat)
    cmd = Command(k, t, tau_l, tau_r, u[0], u[1], s[0], s[1], dhat[0], dhat[1])
    return share, cmd


def make_agent(config: AgentConfig) -> Follower | Leader:
    """Build the controller an agent configuration describes."""
    if isinstance(config.law, LeaderLaw):
        return Leader(config, config.law)
    return Follower(config, config.law)
