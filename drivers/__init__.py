"""Drones: an async drone interface, the Tello driver (djitellopy over UDP) and a Tello SDK
emulator speaking the same UDP protocol. Nothing here knows of EPOS or missions."""
