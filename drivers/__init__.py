"""Drones: the Tello driver (djitellopy over UDP) and a Tello SDK emulator.

Knows nothing of EPOS. Filled in by the flight issue.
"""
