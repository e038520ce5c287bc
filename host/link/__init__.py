"""The host's side of the wire: the serial link and its framing, the session with a board,
the CONFIG it sends."""
