"""EPOS collective learning: the sans-IO agent (``agents.agent``) and the buses that carry it."""
