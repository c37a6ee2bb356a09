"""Key expressions of the bus: the one place that spells them (DESIGN.md)."""

from __future__ import annotations

from dataclasses import dataclass

PREFIX = "formation"


def agent_topic(agent: int, kind: str) -> str:
    """Log topic (and bus key below formation/<run>) of agent `agent`'s messages of `kind`:
    /agent/<i>/<kind>, kind in state | cmd | share | truth | diagnostics."""
    return f"/agent/{agent}/{kind}"


DIAGNOSTICS_TOPIC = "/diagnostics"


@dataclass(frozen=True, slots=True)
class Keys:
    """The one place that spells key expressions.  `run` isolates runs sharing a bus."""

    run: str

    def __post_init__(self) -> None:
        if not self.run or any(ch in self.run for ch in "/*?#$ "):
            raise ValueError(f"run id must be non-empty without / * ? # $ or spaces: {self.run!r}")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.run}"

    def agent(self, agent: int, kind: str) -> str:
        """formation/<run>/agent/<i>/<kind>, kind in state | share | cmd | truth."""
        return self.root + agent_topic(agent, kind)

    @property
    def diagnostics(self) -> str:
        return self.root + DIAGNOSTICS_TOPIC

    @property
    def control(self) -> str:
        """Orchestrator → agents: run control (end of run, abort)."""
        return f"{self.root}/control"

    def config(self, agent: int) -> str:
        """Queryable served by the orchestrator: agent `agent`'s configuration."""
        return f"{self.root}/config/{agent}"

    def alive(self, who: str) -> str:
        """Liveliness token of `who` ("orchestrator" or "agent/<i>")."""
        return f"{self.root}/alive/{who}"

    def topic(self, key: str) -> str:
        """MCAP topic of a bus key: the key without the formation/<run> prefix."""
        if not key.startswith(self.root + "/"):
            raise ValueError(f"key {key!r} is not under {self.root}")
        return key[len(self.root) :]
