"""Flying one drone's trips: the executor (a plan -> moves, hovers, events), the safety rules
(geofence, preflight, stops) and the take-off order. Knows drones only through the async
``Drone`` interface and missions through ``model``; no mesh, no processes."""
