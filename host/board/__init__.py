"""The host's side of the wire: the serial link, the session with a board, the CONFIG it sends."""
