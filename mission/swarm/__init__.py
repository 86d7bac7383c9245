"""The processes that make up a swarm: the agent process (plan, coordinate, fly, re-plan), the
mission monitor every agent keeps, its flying phase, the launcher of a whole swarm on one
machine, and emulated fleets. The only layer that combines the mesh, EPOS and drones."""
