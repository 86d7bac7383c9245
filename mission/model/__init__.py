"""What a mission is, and nothing else: the mission file, the map's geometry, the power model,
tours, candidate plans, the metrics, and the swarm's choice computed in one process.

Pure: no processes, no sockets, no clocks. Everything above builds on it; it imports only the
EPOS core's pure parts (``agents``) and the drone's documented facts (``drivers.base``).
"""
