"""Live views of a mission on the mesh: the dashboard model and ``watch``/``replay``. Read-only
towards the swarm (they send nothing an agent acts on, except a replay's own samples)."""
