"""swarmsense: a testbed runtime for UAV swarm intelligence in distributed sensing.

Installed, the project is this one package; its parts are the checkout's top-level folders,
mapped in by ``pyproject.toml``: ``swarmsense.agents`` (EPOS), ``swarmsense.transport`` (the
Zenoh mesh), ``swarmsense.drivers`` (Tello driver and emulator), ``swarmsense.mission`` (the
application) and ``swarmsense.examples`` (example missions). ``ARCHITECTURE.md`` is the map.
"""

__version__ = "0.2.0"
