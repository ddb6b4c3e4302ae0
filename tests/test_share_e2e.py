"""Learning together over a real bus (issue 13, item 4): two ``serve`` processes with
``share.enabled`` on a real zenoh router on loopback (no scouting), real subprocesses.

Robot B ticks in real time on its pty simulator with every reward 0 (a goal it cannot reach,
no penalties), so its base weights stay at w0 = 50 unless a share is merged.  The test sends
forged and malformed shares: each is refused with a log line, and B's weights do not move.
Then robot A learns with ``--fast`` and an easy goal, publishing a share at each goal; B's
base weights must end exactly at w0 plus the shares B says it merged, taken from the bus.
"""

from __future__ import annotations

import json
import math
import re
import threading
from pathlib import Path

import msgspec
import numpy as np
from test_checkpoint_helpers import free_port
from test_router import KHEPERA_RT, client_file, client_session, start_router, stop, wait_until

from khepera_rt import messages

FORGED = [
    ("khepera/kb/share/credit", "robot_id", "kb", "this robot's own id 'kb'"),
    ("khepera/ka/share/credit", "increments", [[math.nan, 0.0, 0.0, 0.0]], "not a finite"),
    ("khepera/ka/share/credit", "increments", [[5e8, 0.0, 0.0, 0.0]], "exceeds 200"),
    ("khepera/kx/share/credit", None, None, "message of robot 'ka' on robot 'kx'"),
    ("khepera/ka/share/credit", "states", [999], "outside the base states 0..161"),
]


def weights_of(session, robot_id: str) -> np.ndarray:  # type: ignore[no-untyped-def]
    replies = [r for r in session.get(f"khepera/{robot_id}/weights", timeout=5) if r.ok]
    assert replies, f"no weights from {robot_id}"
    snap = messages.decode_as(replies[0].ok.payload.to_bytes(), messages.WeightsSnapshot)
    return np.array(snap.learner.weights)[:162]


def test_two_serves_share_their_goals_and_refuse_forgeries(tmp_path: Path) -> None:
    import subprocess

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen[bytes]] = []
    session = None
    lock = threading.Lock()
    shares: dict[int, messages.ShareCredit] = {}
    events: list[messages.Event] = []

    def on_share(sample) -> None:  # type: ignore[no-untyped-def]
        msg = messages.decode_as(sample.payload.to_bytes(), messages.ShareCredit)
        with lock:
            shares[msg.goal] = msg

    def on_event(sample) -> None:  # type: ignore[no-untyped-def]
        with lock:
            events.append(messages.decode_as(sample.payload.to_bytes(), messages.Event))

    def merged() -> list[int]:
        with lock:
            return [int(re.match(r"from ka goal (\d+):", e.detail)[1])  # type: ignore[index]
                    for e in events if e.kind == "share_merged"]  # fmt: skip

    try:
        procs.append(start_router(endpoint, tmp_path / "router.log"))
        session = client_session(endpoint)
        import zenoh

        # REMOTE: the forgeries this session puts are not A's shares
        subs = [session.declare_subscriber("khepera/ka/share/credit", on_share,
                                           allowed_origin=zenoh.Locality.REMOTE),
                session.declare_subscriber("khepera/kb/events", on_event)]  # fmt: skip
        zconf = str(client_file(tmp_path, endpoint))
        b_log = tmp_path / "b.log"
        with b_log.open("wb") as out:
            b = subprocess.Popen(
                [*KHEPERA_RT, "serve", "--zenoh-config", zconf, "--robot-id", "kb",
                 "--status", "off", "--summary", str(tmp_path / "b.json"), "--seed", "1",
                 "--set", "share.enabled=true", "--set", "reward.goal_light_max=0",
                 "--set", "reward.obstacle_penalty=0", "--set", "reward.turn_penalty=0"],
                stdout=out, stderr=subprocess.STDOUT,
            )  # fmt: skip
        procs.append(b)
        wait_until(lambda: any(e.kind == "start" for e in list(events)), 60, "B's start", b)
        np.testing.assert_array_equal(weights_of(session, "kb"), 50.0)

        # forged and malformed shares, each refused with its reason in B's log
        honest = messages.ShareCredit(
            robot_id="ka", step=10, time=1.0, goal=1, encoding="x", n_base_states=162,
            n_actions=4, states=[87], increments=[[10.0, 0.0, 0.0, 0.0]],
        )  # fmt: skip
        from khepera_rt.learn import TABLE1
        from khepera_rt.learn.sharing import encoding_digest

        honest = msgspec.structs.replace(honest, encoding=encoding_digest(TABLE1))
        for n, (key, field, value, said) in enumerate(FORGED, 1):
            forged = honest if field is None else msgspec.structs.replace(honest, **{field: value})
            session.put(key, messages.encode(forged))
            wait_until(lambda n=n: len(re.findall("share refused on", b_log.read_text())) >= n,
                       10, f"B's refusal of forgery {n}", b)  # fmt: skip
            line = re.findall(r".*share refused on.*", b_log.read_text())[n - 1]
            assert "WARNING" in line and key in line and said in line, line
        session.put("khepera/ka/share/credit", b"\x00not msgpack")
        wait_until(lambda: "not a share message" in b_log.read_text(), 10, "the junk refused", b)
        np.testing.assert_array_equal(weights_of(session, "kb"), 50.0)  # nothing changed

        # A learns fast with an easy goal; every goal it reaches is shared with B
        a = subprocess.run(
            [*KHEPERA_RT, "serve", "--fast", "--steps", "1500", "--zenoh-config", zconf,
             "--robot-id", "ka", "--arena", "fleet", "--status", "off", "--seed", "2",
             "--summary", str(tmp_path / "a.json"), "--set", "share.enabled=true",
             "--set", "reward.goal_light_max=350",
             # pinned, so that a change of the reward defaults leaves A's goals as they are
             "--set", "reward.goal_reached_by=any_action",
             "--set", "reward.turn_rule=same_direction"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert a.returncode == 0, a.stderr
        a_summary = json.loads((tmp_path / "a.json").read_text())
        assert a_summary["goals"] >= 3 and a_summary["shares"]["sent"] == a_summary["goals"]
        wait_until(lambda: len(shares) == a_summary["goals"], 10, "A's shares on the bus")
        wait_until(lambda: len(merged()) == len(shares), 10, "B merging every share of A", b)
        expected = np.full((162, 4), 50.0)
        for goal in merged():  # B's order of merging
            msg = shares[goal]
            expected[msg.states] += np.asarray(msg.increments) * 1.0  # share.fraction 1
        np.testing.assert_array_equal(weights_of(session, "kb"), expected)
        assert (expected != 50.0).any()

        stop(b)
        assert b.returncode == 0, b_log.read_text()
        b_summary = json.loads((tmp_path / "b.json").read_text())
        assert b_summary["shares"] == {"sent": 0, "merged": len(shares), "refused": 6,
                                       "dropped": 0}  # fmt: skip
        for sub in subs:
            sub.undeclare()
    finally:
        if session is not None:
            session.close()
        for proc in reversed(procs):
            stop(proc)
