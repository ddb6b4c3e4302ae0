"""``khepera-rt router --print-config --robots ...``: the secured router for a fleet.

The shipped ``deploy/zenoh/secure/router.json5`` grants one robot, khepera1; a fleet needs
the same rules for each of its robots.  Written for khepera1 alone it is the shipped access
control again; written for two robots and opened on loopback with real certificates, each
robot's runtime may publish as itself and not as the other, and a monitor sees both.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from test_checkpoint_helpers import free_port
from test_deploy_files import DEPLOY, _collect, _secure, _wait

from khepera_rt import router

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
SHIPPED = DEPLOY / "zenoh/secure/router.json5"


def _key(item: dict) -> str:
    return json.dumps(item, sort_keys=True)


def test_written_for_khepera1_alone_it_is_the_shipped_access_control() -> None:
    conf = zenoh.Config.from_file(str(SHIPPED))
    # the one rule whose id does not name the robot gets its name appended, to stay unique
    text = conf.get_json("access_control").replace(
        '"runtime-never-answers-checkpoints"', '"runtime-never-answers-checkpoints-khepera1"'
    )
    shipped = json.loads(text)
    ours = router.fleet_access_control(conf, ["khepera1"])
    for part in ("rules", "subjects", "policies"):
        assert sorted(map(_key, ours[part])) == sorted(map(_key, shipped[part])), part
    assert ours["default_permission"] == "deny" and ours["enabled"] is True


def test_print_config_refuses_bad_robots_and_an_open_router(tmp_path: Path) -> None:
    for argv, said in [
        (["--zenoh-config", str(SHIPPED), "--robots", "a/b"], "--robots: a/b: give distinct"),
        (["--zenoh-config", str(SHIPPED), "--robots", "r1,r1"], "--robots: r1,r1: give distinct"),
        (["--zenoh-config", str(DEPLOY / "zenoh/router.json5"), "--robots", "r1"],
         "must be a secured router with access control"),
        (["--robots", "r1"], "--robots: only with --print-config and a secured --zenoh-config"),
    ]:  # fmt: skip
        extra = ["--print-config"] if "--zenoh-config" in argv else []
        out = subprocess.run([*KHEPERA_RT, "router", *argv, *extra], capture_output=True,
                             text=True, timeout=60)  # fmt: skip
        assert out.returncode == 2, argv
        assert said in out.stderr, (argv, out.stderr)


def test_a_fleet_router_lets_each_robot_publish_as_itself_only(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    robots = ["khepera-01", "khepera-02"]
    made = subprocess.run(
        ["sh", str(DEPLOY / "zenoh/secure/make-certs.sh"), str(certs), "127.0.0.1", *robots,
         "monitor"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    (certs / "users.txt").write_text("khepera-01:pw-01\nkhepera-02:pw-02\nmonitor:pw-m\n")
    written = subprocess.run(
        [*KHEPERA_RT, "router", "--zenoh-config", str(SHIPPED), "--robots", ",".join(robots),
         "--print-config"],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    conf_path = tmp_path / "router.json5"
    conf_path.write_text(written)
    # the shipped file's TLS and passwords, with the robots' access control
    assert "enable_mtls: true" in written and "dictionary_file" in written
    assert "access control for robots khepera-01, khepera-02" in written
    port = free_port()
    base = _secure("router.json5", certs, port)
    conf = zenoh.Config.from_file(str(conf_path))
    for field in ("listen/endpoints", "transport/link/tls/root_ca_certificate",
                  "transport/link/tls/listen_private_key", "transport/link/tls/listen_certificate",
                  "transport/auth/usrpwd/dictionary_file"):  # fmt: skip
        conf.insert_json5(field, base.get_json(field))
    sessions = [zenoh.open(conf)]
    try:

        def client(user: str, password: str) -> zenoh.Session:
            name = "monitor.json5" if user == "monitor" else "runtime.json5"
            c = _secure(name, certs, port, password=password, user=user)
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            session = zenoh.open(c)
            sessions.append(session)
            return session

        one, two = client("khepera-01", "pw-01"), client("khepera-02", "pw-02")
        monitor = client("monitor", "pw-m")
        seen: list[bytes] = []
        sub = monitor.declare_subscriber("khepera/**", _collect(seen))
        time.sleep(0.5)  # let the declaration reach the router
        for session, robot in ((one, robots[0]), (two, robots[1])):
            mark = f"{robot}-own".encode()
            assert _wait(lambda s=session, r=robot, m=mark: s.put(f"khepera/{r}/state", m)
                         or m in seen, 10), f"{robot} could not publish as itself"  # fmt: skip
        one.put(f"khepera/{robots[1]}/state", b"impostor")  # khepera-01 as khepera-02
        two.put(f"khepera/{robots[0]}/weights", b"impostor")  # and the reverse
        one.put(f"khepera/{robots[0]}/state", b"marker-1")  # after the impostors, each session
        two.put(f"khepera/{robots[1]}/state", b"marker-2")
        assert _wait(lambda: b"marker-1" in seen and b"marker-2" in seen, 10)
        assert b"impostor" not in seen
        sub.undeclare()
    finally:
        for s in reversed(sessions):
            s.close()
