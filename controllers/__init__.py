"""Robot controllers: the control math (`control`), the communication layer (`comm`), one
robot's controller step (`agent`), its typed configuration (`config`), the lockstep/real-time
runtime on the bus (`runtime`) and the agent process (`agent_process`).  Never imports
`orchestrator`."""
