"""The Zenoh mesh: configuration, the asyncio bridge, key-space, envelope and membership.

Knows nothing of EPOS or drones. Filled in by the distributed-runtime issue.
"""
