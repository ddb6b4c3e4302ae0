"""Shared fixtures: free loopback ports and zenoh configurations that never leave this host.

Every zenoh session a test opens is a peer with multicast scouting off, listening and
connecting on 127.0.0.1 only, on a port the kernel just handed out (never the fixed 7447,
so parallel test runs and a serve running on the machine do not collide).
"""

from __future__ import annotations

import signal
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from khepera_rt.config import BusConfig

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable

# A suite started with SIGINT ignored (under nohup, or as a background job of a
# non-interactive shell) passes that on to every process it starts, and then the Ctrl-C tests'
# children ignore the SIGINT they are sent: 5 such tests failed that way.  A handler, unlike
# SIG_IGN, is not inherited across exec, so with one here (in every xdist worker too, which
# loads this file) the children start with the default disposition, as from a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def peer() -> Iterator[tuple[object, str]]:
    """A zenoh peer session listening on a free loopback port, and that endpoint."""
    import zenoh
    from test_checkpoint_helpers import zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(endpoint, listen=True))  # type: ignore[arg-type]
    yield session, endpoint
    session.close()


@pytest.fixture
def loopback_port() -> int:
    return free_port()


@pytest.fixture
def loopback_endpoint(loopback_port: int) -> str:
    """``tcp/127.0.0.1:<free port>``."""
    return f"tcp/127.0.0.1:{loopback_port}"


@pytest.fixture
def bus_config(loopback_endpoint: str) -> BusConfig:
    """The default bus config moved to a free loopback port, with a test robot id."""
    return BusConfig(robot_id="testbot", endpoint=loopback_endpoint)


@pytest.fixture
def zenoh_config_file(tmp_path: Path, loopback_endpoint: str) -> Iterator[Path]:
    """A full zenoh JSON5 config (what ``--zenoh-config`` takes) listening on loopback."""
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{\n"
        '  mode: "peer",\n'
        f'  listen: {{ endpoints: ["{loopback_endpoint}"] }},\n'
        "  scouting: { multicast: { enabled: false } },\n"
        "}\n",
        encoding="utf-8",
    )
    yield path


SUBSCRIBER = r'''
"""A subscriber in another process: decodes with schemas/ alone (msgpack + JSON Schema)."""
import json, sys, time, pathlib
import jsonschema, msgspec, zenoh

endpoint, robot, schema_dir, seconds, want = sys.argv[1:6]
seconds, want = float(seconds), int(want)
schemas = {p.stem: json.loads(p.read_text()) for p in pathlib.Path(schema_dir).glob("*.json")}
validators = {tag: jsonschema.Draft202012Validator(s) for tag, s in schemas.items()}
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
session = zenoh.open(conf)
seen = {"sensors": 0, "state": 0, "weights": 0, "event": 0, "sim_pose": 0, "sim_arena": 0}
errors = []
events = []
details = []
last_state = None
def on_sample(sample):
    global last_state
    data = msgspec.msgpack.decode(sample.payload.to_bytes())
    tag = data.get("type")
    if tag not in validators:
        errors.append(f"unknown type {tag!r} on {sample.key_expr}")
        return
    try:
        validators[tag].validate(data)
    except jsonschema.ValidationError as exc:
        errors.append(f"{tag}: {exc.message}")
        return
    seen[tag] += 1
    if tag == "event":
        events.append(data["kind"])
        details.append(data["detail"])
    if tag == "state":
        last_state = {k: data[k] for k in
                      ("step", "total_reward", "goals", "n_states", "lateness", "missed_ticks")}
sub = session.declare_subscriber(f"khepera/{robot}/**", on_sample)
print("READY", flush=True)
end = time.monotonic() + seconds
while time.monotonic() < end and seen["state"] < want and "stop" not in events:
    time.sleep(0.05)
weights_on_demand = None
for reply in session.get(f"khepera/{robot}/weights", timeout=5):
    if reply.ok:
        data = msgspec.msgpack.decode(reply.ok.payload.to_bytes())
        try:
            validators["weights"].validate(data)
            weights_on_demand = data["step"]
        except jsonschema.ValidationError as exc:
            errors.append(f"weights on demand: {exc.message}")
alive = [str(r.ok.key_expr)
         for r in session.liveliness().get(f"khepera/{robot}/alive", timeout=2) if r.ok]
print(json.dumps({"seen": seen, "errors": errors[:20], "events": events, "alive": alive,
                  "last_state": last_state, "weights_on_demand": weights_on_demand}), flush=True)
# keep the session until stdin closes, so events after the last state (stop) arrive too
if "--linger" in sys.argv:
    sys.stdin.readline()
    print(json.dumps({"seen": seen, "errors": errors[:20], "events": events,
                      "details": details}), flush=True)
session.close()
'''


@pytest.fixture
def subscriber_script(tmp_path: Path) -> Path:
    """A zenoh subscriber program (run with ``PYTHON script ENDPOINT ROBOT SCHEMA_DIR SECONDS
    WANT``) that validates every message against ``schemas/`` and prints counts as JSON."""
    path = tmp_path / "subscriber.py"
    path.write_text(SUBSCRIBER, encoding="utf-8")
    return path


# The open arena with a fixed start 180 mm left of the lamp, facing it: forward reaches the
# goal (the brightest light sensor at or below reward.goal_light_max, 150: within about 134 mm)
# within a few ticks, so episodes end by a goal or by a short time limit (the Gymnasium envs'
# tests).
NEAR_LAMP = """\
name = "near_lamp"
[boundary]
points = [[0, 0], [480, 0], [480, 360], [0, 360], [0, 0]]
[[obstacle]]
name = "lamp stand"
points = [[393, 273], [423, 273], [423, 303], [393, 303], [393, 273]]
[lamp]
position = [408, 288]
[start]
pose = [228, 288, 0]
[goal]
center = [408, 288]
radius = 110
"""


@pytest.fixture
def near_lamp(tmp_path: Path) -> str:
    """The NEAR_LAMP arena as a file; its path."""
    path = tmp_path / "near_lamp.toml"
    path.write_text(NEAR_LAMP, encoding="utf-8")
    return str(path)
