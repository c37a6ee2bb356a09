"""AgentRuntime over the in-process bus: lockstep semantics independent of arrival order."""

import random

from support import PAPER

from controllers.agent import make_agent
from controllers.comm.bus import LocalBus
from controllers.comm.keys import Keys
from controllers.comm.protocol import Command, Share, State
from controllers.runtime import AgentRuntime
from orchestrator.scenario import load_scenario

KEYS = Keys("test")


class ShufflingBus(LocalBus):
    """Delivers pending messages in a random order: arrival order is not to matter."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.rng = random.Random(seed)

    def pump(self, timeout: float) -> int:
        handled = 0
        while self._pending:
            batch = list(self._pending)
            self._pending.clear()
            self.rng.shuffle(batch)
            for key, payload in batch:
                for handler in self._handlers(key):
                    handler(key, payload)
                handled += 1
        return handled


def drive(bus: LocalBus, steps: int = 60) -> dict[tuple[int, int], bytes]:
    """Act as the lockstep master: publish the states of step k, pump until every command of
    step k is in, go on; return every command by (agent, k)."""
    sc = load_scenario(PAPER, ["controller.method=smc_ndo"])
    ids = sc.ids
    runtimes = [
        AgentRuntime(make_agent(sc.agent_config(i)), KEYS, bus, last_step=steps) for i in ids
    ]
    cmds: dict[tuple[int, int], bytes] = {}

    def on_cmd(key: str, payload: bytes) -> None:
        cmds[(int(key.split("/")[3]), Command.decode(payload).k)] = payload

    for i in ids:
        bus.subscribe(KEYS.agent(i, "cmd"), on_cmd)
    rng = random.Random(0)
    for k in range(steps + 1):
        for i in ids:
            x, y = rng.uniform(-1, 1), rng.uniform(-1, 1)
            state = State(k, k * 0.001, x, y, 0.1, 0.2, 0.0, 0.1, 0.05)
            bus.publish(KEYS.agent(i, "state"), state.encode())
        bus.pump(0)
        assert all((i, k) in cmds for i in ids)
    assert all(r.done for r in runtimes)
    return cmds


def test_results_do_not_depend_on_arrival_order():
    reference = drive(LocalBus())
    assert len(reference) == 4 * 61
    for seed in range(3):
        assert drive(ShufflingBus(seed)) == reference


def test_subscribes_to_own_state_and_in_neighbour_shares_only():
    sc = load_scenario(PAPER)
    bus = LocalBus()
    rt = AgentRuntime(make_agent(sc.agent_config(1)), KEYS, bus, last_step=10)
    assert rt.subscriptions == [
        KEYS.agent(1, "state"),
        KEYS.agent(2, "share"),
        KEYS.agent(4, "share"),
    ]
    assert [expr for expr, _ in bus._subs] == rt.subscriptions
    leader = AgentRuntime(make_agent(sc.agent_config(4)), KEYS, LocalBus(), last_step=10)
    assert leader.subscriptions == [KEYS.agent(4, "state")]


def test_stale_duplicate_and_malformed_inputs_are_dropped_and_counted():
    sc = load_scenario(PAPER)
    bus = LocalBus()
    rt = AgentRuntime(make_agent(sc.agent_config(3)), KEYS, bus, last_step=5)
    out = []
    bus.subscribe(KEYS.agent(3, "cmd"), lambda k, p: out.append(Command.decode(p)))
    state0 = State(0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0).encode()
    bus.publish(KEYS.agent(3, "state"), state0)
    bus.publish(KEYS.agent(3, "state"), state0)  # stale after step 0 ran
    bus.publish(KEYS.agent(3, "state"), b"not json")
    bus.publish(KEYS.agent(3, "state"), State(99, 0.0, 0, 0, 0, 0, 0, 0, 0).encode())
    bus.publish(KEYS.agent(3, "state"), State(2, 0.0, 0, 0, 0, 0, 0, 0, 0).encode())  # future
    bus.publish(KEYS.agent(4, "share"), Share(3, 0.0, *[0.0] * 10).encode())  # future
    bus.pump(0)
    assert [c.k for c in out] == [0]
    assert rt.dropped == {"wrong_step": 4, "malformed": 1}
    # step 1 needs the leader's share of step 0
    bus.publish(KEYS.agent(3, "state"), State(1, 0.001, 0, 0.3, 0, 0, 0, 0, 0).encode())
    bus.pump(0)
    assert [c.k for c in out] == [0]
    share = Share(0, 0.0, 0.0, 0.6, 0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    bus.publish(KEYS.agent(4, "share"), share.encode())
    bus.pump(0)
    assert [c.k for c in out] == [0, 1]


def test_realtime_runs_on_the_newest_state_with_older_shares_never_waiting():
    sc = load_scenario(PAPER)
    bus = LocalBus()
    rt = AgentRuntime(make_agent(sc.agent_config(3)), KEYS, bus, last_step=50, realtime=True)
    out = []
    bus.subscribe(KEYS.agent(3, "cmd"), lambda k, p: out.append(Command.decode(p)))

    def state(k):
        return State(k, k * 0.001, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0).encode()

    def share(k):
        return Share(k, k * 0.001, 0.0, 0.6, 0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).encode()

    bus.publish(KEYS.agent(3, "state"), state(0))
    bus.pump(0)
    for k in (1, 2, 3):  # the agent fell behind: three states, no share yet
        bus.publish(KEYS.agent(3, "state"), state(k))
    bus.pump(0)
    assert [c.k for c in out] == [0]
    bus.publish(KEYS.agent(4, "share"), share(1))
    bus.pump(0)
    assert [c.k for c in out] == [0, 3]  # ran on the newest state only
    assert rt.dropped["skipped_state"] == 2
    # the leader's share of step 1 is reused (2 steps older) when nothing newer came
    bus.publish(KEYS.agent(3, "state"), state(4))
    bus.publish(KEYS.agent(4, "share"), share(0))  # older than the one in use: stale
    bus.pump(0)
    assert [c.k for c in out] == [0, 3, 4]
    assert rt.dropped["wrong_step"] == 1
