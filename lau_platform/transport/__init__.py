"""Zenoh transport: key expressions, binary frames, sessions, and the distributed runtime.

See ``docs/protocol.md`` for the wire protocol. Only :mod:`.keys` builds key expressions,
only :mod:`.codec` packs and unpacks frames, only :mod:`.session` builds Zenoh configs.
"""
