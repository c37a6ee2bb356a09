"""Control math (pure, no I/O) and the agent process that runs it on the bus."""
