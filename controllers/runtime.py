"""An agent on the bus: buffers its inputs by step and runs the controller in lockstep.

At step k the agent needs its own state of step k and, for k ≥ 1, every in-neighbour's share
of step k−1 (DESIGN.md "Lockstep is deterministic").  Inputs may arrive in any order and
early; the controller runs exactly once per step, in step order, when they are complete, so
what it computes never depends on scheduling.  The same class runs over LocalBus (in-process)
and ZenohBus (one OS process per agent).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

from controllers.agent import Agent
from controllers.bus import Bus
from controllers.protocol import Keys, Message, ProtocolError, Share, State


class AgentRuntime:
    """Wires one `Agent` to the bus: subscribes to its own state and its in-neighbours' shares
    only, and publishes its share and command after each step."""

    def __init__(self, agent: Agent, keys: Keys, bus: Bus, last_step: int) -> None:
        self.agent = agent
        self.keys = keys
        self.bus = bus
        self.last_step = last_step
        self.next_step = 0
        self.dropped: Counter[str] = Counter()
        self._states: dict[int, State] = {}
        self._shares: dict[int, dict[int, Share]] = {j: {} for j in agent.in_neighbours}
        self._share_key = keys.agent(agent.id, Share.KIND)
        self._cmd_key = keys.agent(agent.id, "cmd")
        self.subscriptions = [keys.agent(agent.id, State.KIND)] + [
            keys.agent(j, Share.KIND) for j in agent.in_neighbours
        ]
        bus.subscribe(self.subscriptions[0], self._receiver(State, self._states))
        for j in agent.in_neighbours:
            bus.subscribe(keys.agent(j, Share.KIND), self._receiver(Share, self._shares[j]))

    @property
    def done(self) -> bool:
        return self.next_step > self.last_step

    def _receiver(
        self, kind: type[Message], store: dict[int, Message]
    ) -> Callable[[str, bytes], None]:
        def receive(key: str, payload: bytes) -> None:
            try:
                msg = kind.decode(payload)
            except ProtocolError:
                self.dropped["malformed"] += 1
                return
            lag = 1 if kind is Share else 0  # shares of step k−1 are inputs of step k
            if msg.k + lag < self.next_step or msg.k in store or msg.k > self.last_step:
                self.dropped["wrong_step"] += 1
                return
            store[msg.k] = msg
            self._advance()

        return receive

    def _ready(self, k: int) -> bool:
        return k in self._states and (k == 0 or all(k - 1 in s for s in self._shares.values()))

    def _advance(self) -> None:
        while not self.done and self._ready(self.next_step):
            k = self.next_step
            state = self._states.pop(k)
            shares = {j: s.pop(k - 1) for j, s in self._shares.items()} if k > 0 else {}
            share, cmd = self.agent.step(state, shares)
            self.bus.publish(self._share_key, share.encode())
            self.bus.publish(self._cmd_key, cmd.encode())
            self.next_step = k + 1
