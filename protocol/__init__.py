"""The wire between host and board: message table, COBS framing and codec.

See ``protocol/README.md`` for the specification, ``protocol.table`` for the
machine-readable message table, and ``python -m protocol dump`` for a
decoder of captured byte streams.
"""
