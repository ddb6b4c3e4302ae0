"""serve's endpoint still taken (right after a kill -9 of a previous serve): a short, bounded
retry, then a clear refusal naming the endpoint."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from khepera_rt import bus
from khepera_rt.config import BusConfig


def _taken_port() -> tuple[socket.socket, int]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, s.getsockname()[1]


def test_serve_waits_for_an_endpoint_that_is_freed_soon(caplog: pytest.LogCaptureFixture) -> None:
    holder, port = _taken_port()
    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{port}")
    release = threading.Timer(0.8, holder.close)
    release.start()
    t0 = time.monotonic()
    try:
        with caplog.at_level("WARNING", logger="khepera_rt.bus"):
            session = bus.open_session(cfg, "serve", retry_in_use_s=5.0)
        session.close()
    finally:
        release.cancel()
        holder.close()
    assert 0.7 <= time.monotonic() - t0 < 5.0
    said = [r.getMessage() for r in caplog.records if "in use" in r.getMessage()]
    assert len(said) == 1 and f"127.0.0.1:{port}" in said[0]


def test_serve_gives_up_after_the_bound_with_the_endpoint_and_what_to_do() -> None:
    holder, port = _taken_port()
    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{port}")
    t0 = time.monotonic()
    try:
        with pytest.raises(bus.BusError) as err:
            bus.open_session(cfg, "serve", retry_in_use_s=0.6)
    finally:
        holder.close()
    elapsed = time.monotonic() - t0
    assert 0.5 <= elapsed < 3.0
    text = str(err.value)
    assert f"tcp/127.0.0.1:{port}" in text and "--set bus.endpoint" in text
