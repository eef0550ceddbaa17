"""A bound ZeroMQ socket for the runtime's servers (control REP, results PUB)."""
from __future__ import annotations

from typing import Optional

import zmq


def bind_socket(kind: int, endpoint: str, config_key: str, context: Optional[zmq.Context] = None,
                options: Optional[dict] = None) -> tuple[zmq.Socket, str]:
    """A ``kind`` socket (``zmq.REP``, ``zmq.PUB``, ...) bound to ``endpoint`` with LINGER 0
    and ``options`` (sockopt -> value); returns it and the endpoint it got (a ``*`` port
    resolved). A bind failure raises ValueError naming ``config_key``."""
    sock = (context or zmq.Context.instance()).socket(kind)
    for opt, value in (options or {}).items():
        sock.setsockopt(opt, value)
    sock.setsockopt(zmq.LINGER, 0)
    try:
        sock.bind(endpoint)
    except zmq.ZMQError as e:
        sock.close()
        raise ValueError(f"{config_key} {endpoint!r}: cannot bind ({e})") from None
    return sock, sock.getsockopt_string(zmq.LAST_ENDPOINT)
