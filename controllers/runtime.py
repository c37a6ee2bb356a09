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
from controllers.comm.bus import Bus
from controllers.comm.keys import Keys
from controllers.comm.protocol import Message, ProtocolError, Share, State


class AgentRuntime:
    """Wires one `Agent` to the bus: subscribes to its own state and its in-neighbours' shares
    only, and publishes its share and command after each step.

    `realtime=False` (lockstep): step k runs once, with state k and every share of k−1.
    `realtime=True` (wall-clock paced, no waiting on anyone): it runs on the newest state,
    skipping older ones, with each neighbour's newest share older than that state (propagated
    over its age by the agent), so a slow or lost neighbour never stalls it.
    """

    def __init__(
        self,
        agent: Agent,
        keys: Keys,
        bus: Bus,
        last_step: int,
        realtime: bool = False,
        mute_from: int | None = None,
    ) -> None:
        self.agent = agent
        self.keys = keys
        self.bus = bus
        self.last_step = last_step
        self.realtime = realtime
        self.mute_from = mute_from  # fault injection: from this step on, alive but silent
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
            if not self._acceptable(kind, msg.k, store):
                self.dropped["wrong_step"] += 1
                return
            store[msg.k] = msg
            self._advance()

        return receive

    def _acceptable(self, kind: type[Message], k: int, store: dict[int, Message]) -> bool:
        """Whether a message of step k can be an input still to come.

        Lockstep: the orchestrator publishes state k only once every command of step k−1 is
        in, so a genuine state is always of step `next_step` and a genuine share of step
        `next_step` − 1 or `next_step`; anything else is stale, duplicated or foreign.
        Real time: any state not older than `next_step`, any share not older than the one in
        use.
        """
        if k in store or k > self.last_step:
            return False
        if kind is State:
            return k >= self.next_step if self.realtime else k == self.next_step
        if self.realtime:
            return not store or k > min(store)
        return self.next_step - 1 <= k <= self.next_step

    def _inputs(self, k: int) -> dict[int, Share] | None:
        """The share of each in-neighbour to use at step k, or None while one is missing."""
        if k == 0:
            return {}
        chosen = {}
        for j, store in self._shares.items():
            usable = k - 1 if not self.realtime else max((s for s in store if s < k), default=None)
            if usable not in store:
                return None
            chosen[j] = store[usable]
        return chosen

    def _advance(self) -> None:
        while not self.done:
            if self.realtime and len(self._states) > 1:  # late: run on the newest state
                newest = max(self._states)
                for old in [k for k in self._states if k != newest]:
                    del self._states[old]
                    self.dropped["skipped_state"] += 1
            if self.realtime and self._states:
                self.next_step = next(iter(self._states))
            k = self.next_step
            shares = self._inputs(k) if k in self._states else None
            if shares is None or (self.mute_from is not None and k >= self.mute_from):
                return
            state = self._states.pop(k)
            for j, used in shares.items():  # forget what no later step can use
                store = self._shares[j]
                keep_from = used.k if self.realtime else used.k + 1
                for old in [s for s in store if s < keep_from]:
                    del store[old]
            share, cmd = self.agent.step(state, shares)
            self.bus.publish(self._share_key, share.encode())
            self.bus.publish(self._cmd_key, cmd.encode())
            self.next_step = k + 1
