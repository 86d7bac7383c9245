"""The Zenoh mesh: configuration, the asyncio bridge, key-space, envelope codec, membership.

This package knows nothing of EPOS or of missions: it moves validated envelopes between
processes and tells who is present.
"""
