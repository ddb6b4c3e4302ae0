"""A host that stalls past the reply timeout still takes the replies that have come.

On a loaded machine the client's own process can be descheduled, or its event loop held by
another task, for longer than ``reply_timeout`` between computing an exchange's deadline and
looking for the replies.  The replies are then already there: in the in-process transport's
buffer, in the serial transport's, or still in the pty's.  The client used to see the
deadline gone and report a timeout without looking, so the fast loop's and the experiment's
results depended on how loaded the machine was (measured: 15 such "timeouts" in one
20,000-step probe at a load average of 150), and a real-time tick could lose its readings to
a stall of its own host rather than of the robot.

The tests make every deadline pass before the first look: a reply timeout of 1 ns, with the
replies in place by then.  A reply that has not come is still a timeout.
"""

from __future__ import annotations

import asyncio
import signal
import time

import pytest

from khepera_rt.client import LinkError, RobotClient
from khepera_rt.sim.firmware import make_firmware
from khepera_rt.sim.pty import spawn_sim_process, stop_sim_process
from khepera_rt.transport import InProcessTransport, SerialTransport

EXPIRED = 1e-9
"""A reply timeout that has always passed by the time the client looks (s)."""


async def test_in_process_replies_are_taken_when_the_deadline_has_passed() -> None:
    reference = RobotClient(InProcessTransport(make_firmware("default", seed=3), lambda: 0.0))
    client = RobotClient(
        InProcessTransport(make_firmware("default", seed=3), lambda: 0.0), reply_timeout=EXPIRED
    )
    await reference.open()
    await client.open()
    for _ in range(3):
        assert await client.read_sensors() == await reference.read_sensors()
        await client.set_speed(8, 8)
        await reference.set_speed(8, 8)
    assert client.health.faults == 0, client.health.last_error


MIN_REPLY = 3
"""Fewest characters of a reply line: ``d`` and CR LF.  The bytes must also stop growing for
20 ms, so a reply is not taken half-written."""
WAIT_LIMIT = 5.0
"""Longest wait for the simulator's replies to arrive, seconds (it answers in about 1 ms)."""


class _PauseAfterWrite:
    """After each write the host does something else until the replies are in: it awaits
    (another task holds the loop, and the serial transport's reader takes the bytes in), or it
    blocks (the process is descheduled, and the bytes wait in the pty, unseen by the loop).
    Either way the client's deadline has passed when it looks."""

    def __init__(self, client: RobotClient, *, blocking: bool) -> None:
        self.transport = client.transport
        assert isinstance(self.transport, SerialTransport)
        self.write = self.transport.write
        self.blocking = blocking
        self.transport.write = self  # type: ignore[method-assign]

    async def __call__(self, data: bytes) -> None:
        await self.write(data)
        lines = data.count(b"\n")
        end = time.monotonic() + WAIT_LIMIT
        if self.blocking:
            aio = self.transport._transport
            assert aio is not None
            aio.pause_reading()  # the loop sends the request but does not read the reply
            while time.monotonic() < end and aio.get_write_buffer_size():
                await asyncio.sleep(0.001)
            port = aio.serial
            held, steady_since = -1, time.monotonic()
            while time.monotonic() < end:  # the replies in the OS buffer, the loop stalled
                n = port.in_waiting
                if n != held:
                    held, steady_since = n, time.monotonic()
                elif n >= lines * MIN_REPLY and time.monotonic() - steady_since > 0.02:
                    break
                time.sleep(0.001)  # blocking: the stall itself
            aio.resume_reading()
            assert port.in_waiting >= lines * MIN_REPLY, "the simulator did not answer"
        else:
            sink = self.transport._sink
            while time.monotonic() < end and sink is not None and sink.buffer.count(b"\n") < lines:
                await asyncio.sleep(0.001)


@pytest.mark.parametrize("blocking", [False, True], ids=["loop-busy", "descheduled"])
async def test_pty_replies_are_taken_when_the_deadline_has_passed(blocking: bool) -> None:
    proc, path = await asyncio.to_thread(spawn_sim_process, "--seed", "5")
    try:
        client = RobotClient(SerialTransport(path, 38400), reply_timeout=EXPIRED)
        await client.open()
        try:
            _PauseAfterWrite(client, blocking=blocking)
            for _ in range(3):
                readings = await client.read_sensors()
                assert len(readings.proximity) == 8
                await client.set_speed(8, 8)
            assert client.health.faults == 0, client.health.last_error
            assert await client.stop_motors()
        finally:
            await client.close()
    finally:
        await asyncio.to_thread(stop_sim_process, proc)


async def test_a_reply_that_has_not_come_is_still_a_timeout() -> None:
    proc, path = await asyncio.to_thread(spawn_sim_process, "--seed", "6")
    try:
        client = RobotClient(SerialTransport(path, 38400), reply_timeout=EXPIRED)
        await client.open()
        proc.send_signal(signal.SIGSTOP)  # a robot that cannot answer at all
        try:
            with pytest.raises(LinkError) as failed:
                await client.read_sensors()
            assert failed.value.kind == "timeout"
            assert client.health.faults == 1
        finally:
            proc.send_signal(signal.SIGCONT)
            await client.close()
    finally:
        await asyncio.to_thread(stop_sim_process, proc)
