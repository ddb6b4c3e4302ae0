"""deploy/: zenoh configs load, systemd units verify, the example config and udev rule are sane,
and the secured zenoh set-up really enforces who may put (TLS + user-password + ACL, loopback)."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import free_port

from khepera_rt import cli, config

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))
ZENOH_FILES = sorted((DEPLOY / "zenoh").rglob("*.json5"))
INSTALLED = "/opt/khepera-rt/.venv/bin/khepera-rt"
KHEPERA_RT = Path(sys.executable).parent / "khepera-rt"


def test_every_zenoh_file_loads() -> None:
    names = {str(p.relative_to(DEPLOY / "zenoh")) for p in ZENOH_FILES}
    assert {
        "loopback-peer.json5",
        "router.json5",
        "router-client.json5",
        "secure/router.json5",
        "secure/runtime.json5",
        "secure/checkpoint.json5",
        "secure/monitor.json5",
    } <= names
    for path in ZENOH_FILES:
        conf = zenoh.Config.from_file(str(path))
        assert conf.get_json("scouting/multicast/enabled") == "false", path
    peer = zenoh.Config.from_file(str(DEPLOY / "zenoh/loopback-peer.json5"))
    assert peer.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    secure = zenoh.Config.from_file(str(DEPLOY / "zenoh/secure/router.json5"))
    assert secure.get_json("access_control/enabled") == "true"
    assert secure.get_json("access_control/default_permission") == '"deny"'
    assert secure.get_json("transport/link/tls/enable_mtls") == "true"
    for role in ("runtime", "checkpoint", "monitor"):
        client = zenoh.Config.from_file(str(DEPLOY / f"zenoh/secure/{role}.json5"))
        assert client.get_json("connect/endpoints").startswith('["tls/')


def _parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        m = re.fullmatch(r"\[(\w+)\]", line)
        if m:
            current = sections.setdefault(m[1], {})
            continue
        assert current is not None, f"{path}: {line!r} before any section"
        key, sep, value = line.partition("=")
        assert sep, f"{path}: not key=value: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def _environment(unit: dict[str, dict[str, list[str]]]) -> dict[str, str]:
    return dict(v.split("=", 1) for v in unit["Service"].get("Environment", []))


def test_units_structure_and_their_commands_parse() -> None:
    assert [p.name for p in UNITS] == [
        "khepera-rt-checkpoint.service",
        "khepera-rt-dashboard.service",
        "khepera-rt-monitor.service",
        "khepera-rt-router.service",
        "khepera-rt-serve.service",
    ]
    for path in UNITS:
        unit = _parse_unit(path)
        assert set(unit) == {"Unit", "Service", "Install"}, path
        service = unit["Service"]
        assert unit["Install"]["WantedBy"] == ["multi-user.target"]
        (exec_start,) = service["ExecStart"]
        command = path.stem.removeprefix("khepera-rt-")
        env = _environment(unit)
        argv = shlex.split(exec_start)
        if argv[0] == "/bin/sh":  # serve: a small script that adds --resume when there is one
            script = argv[-1]
            argv = shlex.split(script.split("exec ", 1)[1].replace('"$@"', ""))
        argv = [re.sub(r"\$\{?(\w+)\}?", lambda m, env=env: env[m[1]], a) for a in argv]
        assert argv[0] == INSTALLED, path
        assert argv[1] == command
        args = cli.build_parser([command]).parse_args(argv[1:])  # the real CLI accepts them
        assert args.command == command
        assert service["User"] == ["khepera"]
    serve = _parse_unit(DEPLOY / "systemd/khepera-rt-serve.service")["Service"]
    assert serve["Restart"] == ["on-failure"]  # restarted on a crash, not after a clean stop
    assert serve["KillMode"] == ["mixed"] and serve["KillSignal"] == ["SIGTERM"]
    assert float(serve["TimeoutStopSec"][0]) >= 5  # time for serve to stop the motors
    assert serve["SupplementaryGroups"] == ["dialout"]
    # the tick asks for real-time scheduling (serve reports what it got)
    assert serve["CPUSchedulingPolicy"] == ["fifo"]
    assert 1 <= int(serve["CPUSchedulingPriority"][0]) <= 99
    for name in ("checkpoint", "monitor", "router"):
        unit = _parse_unit(DEPLOY / f"systemd/khepera-rt-{name}.service")
        assert unit["Service"]["Restart"] == ["always"]


@pytest.mark.parametrize("has_checkpoint", [False, True])
def test_serve_unit_resumes_only_when_a_checkpoint_exists(
    tmp_path: Path, has_checkpoint: bool
) -> None:
    unit = _parse_unit(DEPLOY / "systemd/khepera-rt-serve.service")
    argv = shlex.split(unit["Service"]["ExecStart"][0])
    stub = tmp_path / "khepera-rt"
    stub.write_text('#!/bin/sh\nfor a in "$@"; do echo "$a"; done\n')
    stub.chmod(0o755)
    store = tmp_path / "ckpt"
    store.mkdir()
    if has_checkpoint:
        (store / "khepera1-000000000100-20260101T000000000000Z.ckpt").write_bytes(b"x")
    env = {**_environment(unit), "KHEPERA_CHECKPOINTS": str(store), "PATH": "/usr/bin:/bin"}
    script = argv[-1].replace(INSTALLED, str(stub))
    out = subprocess.run(
        [argv[0], *argv[1:-1], script], env=env, capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    args = out.stdout.splitlines()
    assert args[:3] == ["serve", "--config", "/etc/khepera-rt/config.toml"]
    assert ("--resume" in args) is has_checkpoint
    if has_checkpoint:
        assert args[args.index("--resume") + 1] == str(store)


def test_units_pass_systemd_analyze_verify(tmp_path: Path) -> None:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        # Not on this machine: the structural test above is what checks the units then.
        pytest.skip("systemd-analyze not installed; units checked structurally only")
    for path in UNITS:
        # The venv's khepera-rt stands in for the installed one, so the check of the
        # ExecStart executable is real.
        text = path.read_text().replace(INSTALLED, str(KHEPERA_RT))
        (tmp_path / path.name).write_text(text)
    out = subprocess.run(
        [tool, "verify", *(str(tmp_path / p.name) for p in UNITS)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    ours = [line for line in out.stderr.splitlines() if "khepera-rt" in line]
    assert out.returncode == 0 and not ours, out.stderr


def test_example_config_and_udev_rule_agree() -> None:
    conf = config.load(DEPLOY / "config.example.toml")
    assert conf.serial.port == "/dev/khepera"
    assert conf.bus.zenoh_config is None
    rules = [
        line
        for line in (DEPLOY / "udev/99-khepera-serial.rules").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert len(rules) >= 1
    for rule in rules:
        pairs = dict(re.findall(r'([A-Z]+(?:\{\w+\})?)[=+]=?"([^"]*)"', rule))
        assert pairs["SUBSYSTEM"] == "tty"
        assert re.fullmatch(r"[0-9a-f]{4}", pairs["ATTRS{idVendor}"])
        assert re.fullmatch(r"[0-9a-f]{4}", pairs["ATTRS{idProduct}"])
        assert pairs["SYMLINK"] == Path(conf.serial.port).name
        assert pairs["GROUP"] == "dialout" and pairs["MODE"] == "0660"
    udevadm = shutil.which("udevadm")
    if (
        udevadm
        and "verify"
        in subprocess.run([udevadm, "--help"], capture_output=True, text=True, timeout=30).stdout
    ):
        out = subprocess.run(
            [udevadm, "verify", str(DEPLOY / "udev/99-khepera-serial.rules")],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert out.returncode == 0, out.stdout + out.stderr


# --------------------------------------------------------------------------- secured set-up


def _secure(
    name: str, certs: Path, port: int, password: str | None = None, user: str | None = None
) -> zenoh.Config:
    """A shipped secure config with its paths and address pointed at this test."""
    conf = zenoh.Config.from_file(str(DEPLOY / "zenoh/secure" / name))
    conf.insert_json5("transport/link/tls/root_ca_certificate", f'"{certs}/ca.pem"')
    if name == "router.json5":
        conf.insert_json5("listen/endpoints", f'["tls/127.0.0.1:{port}"]')
        conf.insert_json5("transport/link/tls/listen_private_key", f'"{certs}/router-key.pem"')
        conf.insert_json5("transport/link/tls/listen_certificate", f'"{certs}/router.pem"')
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", f'"{certs}/users.txt"')
    else:
        user = user or name.removesuffix(".json5").replace("runtime", "khepera1")
        conf.insert_json5("connect/endpoints", f'["tls/127.0.0.1:{port}"]')
        conf.insert_json5("connect/timeout_ms", "4000")
        conf.insert_json5("connect/exit_on_failure", "true")
        conf.insert_json5("transport/link/tls/connect_private_key", f'"{certs}/{user}-key.pem"')
        conf.insert_json5("transport/link/tls/connect_certificate", f'"{certs}/{user}.pem"')
        if password is not None:
            conf.insert_json5("transport/auth/usrpwd/password", f'"{password}"')
    return conf


def _collect(received: list[bytes]) -> object:
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            received.append(sample.payload.to_bytes())

    return on_sample


def _wait(cond: object, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


def test_secured_router_lets_only_the_runtime_put(tmp_path: Path) -> None:
    openssl = shutil.which("openssl")
    assert openssl, "openssl is needed to make the test certificates"
    certs = tmp_path / "certs"
    out = subprocess.run(
        ["sh", str(DEPLOY / "zenoh/secure/make-certs.sh"), str(certs), "127.0.0.1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    users = (DEPLOY / "zenoh/secure/users.example.txt").read_text()
    (certs / "users.txt").write_text(users)
    port = free_port()
    router = zenoh.open(_secure("router.json5", certs, port))
    sessions = [router]
    try:
        runtime = zenoh.open(_secure("runtime.json5", certs, port))
        monitor = zenoh.open(_secure("monitor.json5", certs, port))
        sessions += [runtime, monitor]
        at_monitor: list[bytes] = []
        at_runtime: list[bytes] = []
        sub_m = monitor.declare_subscriber("khepera/**", _collect(at_monitor))
        sub_r = runtime.declare_subscriber("khepera/khepera1/**", _collect(at_runtime))
        time.sleep(0.5)  # let the declarations reach the router

        # The runtime's puts reach the monitor...
        assert _wait(
            lambda: runtime.put("khepera/khepera1/state", b"from-runtime") or at_monitor, 10
        ), "the monitor never received the runtime's put"
        # ...the monitor's puts are denied (the runtime's own subscriber never sees them).
        for _ in range(10):
            monitor.put("khepera/khepera1/state", b"from-monitor")
            time.sleep(0.05)
        runtime.put("khepera/khepera1/state", b"marker")
        assert _wait(lambda: b"marker" in at_monitor, 10)
        # (The monitor's own subscriber does see them: zenoh delivers within a session.)
        assert b"from-monitor" not in at_runtime
        # The runtime of khepera1 may not publish as another robot.
        runtime.put("khepera/other/state", b"impostor")
        runtime.put("khepera/khepera1/state", b"marker2")
        assert _wait(lambda: b"marker2" in at_monitor, 10)
        assert b"impostor" not in at_monitor
        sub_m.undeclare()
        sub_r.undeclare()

        # A wrong password is refused outright.
        with pytest.raises(Exception):  # noqa: B017 - zenoh raises its own ZError
            sessions.append(zenoh.open(_secure("monitor.json5", certs, port, password="wrong")))
    finally:
        for s in reversed(sessions):
            s.close()
    # the keys are private, and the CA's key is not among the files copied to the hosts
    assert not (certs / "ca-key.pem").exists()
    assert os.stat(tmp_path / "certs.ca-private" / "ca-key.pem").st_mode & 0o077 == 0
    assert all(os.stat(k).st_mode & 0o077 == 0 for k in certs.glob("*-key.pem"))
