"""Trust on the bus (issue 10, items 1, 2 and 6): what a checkpoint may say, who may store it
under which robot, and which of several replies ``serve --resume zenoh`` takes.

Forged checkpoints are built with msgspec and a hand-made envelope (as a buggy or hostile
writer would), never through ``encode_checkpoint``, which refuses them.  The zenoh tests use
real sessions on a free loopback port with multicast scouting off; the checkpoint service is
a real process; the "rogue" is a queryable in another session of the test process that answers
with whatever it is given.
"""

from __future__ import annotations

import hashlib
import logging
import struct
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).parent))

from test_checkpoint_helpers import make_snapshot, zenoh_config
from test_checkpoint_service import Proc, _matching, wait_for

from khepera_rt import checkpoint as ck
from khepera_rt import messages
from khepera_rt.messages import WeightsSnapshot

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
REPO = Path(__file__).resolve().parent.parent


def _envelope(body: bytes) -> bytes:
    """A well-formed checkpoint envelope around any body (no validation)."""
    header = struct.pack(
        ">8sHHQ32s", ck.MAGIC, ck.FORMAT_VERSION, 0, len(body), hashlib.sha256(body).digest()
    )
    return header + body


def _forge(snapshot: WeightsSnapshot) -> bytes:
    return _envelope(messages.encode(snapshot))


def _replace(snap: WeightsSnapshot, **changes: object) -> WeightsSnapshot:
    return msgspec.structs.replace(snap, **changes)


def _learner(snap: WeightsSnapshot, **changes: object) -> WeightsSnapshot:
    return msgspec.structs.replace(snap, learner=msgspec.structs.replace(snap.learner, **changes))


def _weights_at(snap: WeightsSnapshot, *cells: tuple[int, int, float]) -> WeightsSnapshot:
    weights = [list(row) for row in snap.learner.weights]
    for i, j, value in cells:
        weights[i][j] = value
    return _learner(snap, weights=weights)


# --------------------------------------------------------------------------- item 6: bounds


def _absurd() -> dict[str, WeightsSnapshot]:
    """Finite but impossible values, each keyed by the error it must raise (a regex naming the
    field and the value)."""
    s = make_snapshot("r1", 100)
    visits = list(s.learner.visits)
    visits[3] = 2**63 - 1
    trace = [list(row) for row in s.learner.trace]
    trace[2][1] = 1e300
    return {
        r"learner: weights\[0\]\[0\] = 1e\+308": _weights_at(s, (0, 0, 1e308)),
        r"learner: weights\[5\]\[2\] = -1e\+308": _weights_at(s, (5, 2, -1e308)),
        r"step 9223372036854775807 exceeds": _replace(s, step=2**63 - 1),
        r"learner: step 9223372036854775807 exceeds": _learner(s, step=2**63 - 1),
        r"learner: visits\[3\] = 9223372036854775807": _learner(s, visits=visits),
        r"collisions 18446744073709551615 exceeds": _replace(s, collisions=2**64 - 1),
        r"goals 1000 exceeds": _replace(s, goals=1000),
        r"link_faults 101 exceeds": _replace(s, link_faults=101),
        r"missed_ticks 9223372036854775807 exceeds": _replace(s, missed_ticks=2**63 - 1),
        r"total_reward 1e\+300": _replace(s, total_reward=1e300),
        r"learner: trace\[2\]\[1\]": _learner(s, trace=trace),
        r"learner: params.w0 1e\+300": _weights_at(
            _learner(s, params={**s.learner.params, "w0": 1e300}), (0, 0, 1e300)
        ),
    }


@pytest.mark.parametrize("reason", list(_absurd()))
def test_absurd_but_finite_values_are_refused_naming_field_and_value(reason: str) -> None:
    snap = _absurd()[reason]
    with pytest.raises(ck.CheckpointError, match=reason):
        ck.decode_checkpoint(_forge(snap), "x.ckpt")
    with pytest.raises(ck.CheckpointError, match=reason):
        ck.encode_checkpoint(snap)  # nor is it ever written


def test_bounds_admit_what_a_long_run_produces() -> None:
    # At the bound: MAX_STEP ticks, every tick a collision, a fault and a goal-sized reward.
    s = make_snapshot("r1", 100)
    at_bound = _replace(
        s,
        step=ck.MAX_STEP,
        goals=ck.MAX_STEP,
        collisions=ck.MAX_STEP,
        link_faults=ck.MAX_STEP,
        missed_ticks=ck.MAX_STEP,
        total_reward=-200.0 * ck.MAX_STEP,
    )
    at_bound = _weights_at(_learner(at_bound, step=ck.MAX_STEP), (0, 0, 200.0 * 1e6))
    assert ck.decode_checkpoint(_forge(at_bound)) == at_bound
    with pytest.raises(ck.CheckpointError, match=f"step {ck.MAX_STEP + 1} exceeds"):
        ck.decode_checkpoint(_forge(_replace(at_bound, step=ck.MAX_STEP + 1)))


def test_resume_from_disk_skips_an_absurd_newest_checkpoint(tmp_path: Path) -> None:
    good = make_snapshot("r1", 100)
    ck.write_checkpoint(tmp_path, good)
    forged = _weights_at(make_snapshot("r1", 200), (0, 0, 1e300))
    path = tmp_path / ck.checkpoint_name(forged)
    path.write_bytes(_forge(forged))
    snap, used, rejected = ck.resolve(tmp_path, "r1")
    assert snap == good and used != path
    assert [e.path for e in rejected] == [str(path)]
    assert "weights[0][0] = 1e+300" in rejected[0].reason
    with pytest.raises(ck.CheckpointError, match=r"weights\[0\]\[0\] = 1e\+300"):
        ck.resolve(path, "r1")


def test_serve_resume_refuses_an_absurd_checkpoint_file(tmp_path: Path) -> None:
    forged = _learner(make_snapshot("khepera", 100), visits=[2**63 - 1] * 164)
    path = tmp_path / ck.checkpoint_name(forged)
    path.write_bytes(_forge(forged))
    out = subprocess.run(
        [*KHEPERA_RT, "serve", "--fast", "--no-bus", "--steps", "5", "--resume", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert out.returncode == 2, out.stdout + out.stderr
    assert "--resume" in out.stderr and "visits[0] = 9223372036854775807" in out.stderr


def test_serve_refuses_rewards_its_checkpoints_could_not_hold() -> None:
    out = subprocess.run(
        [*KHEPERA_RT, "serve", "--fast", "--no-bus", "--steps", "5",
         "--set", "reward.goal_reward=1e7"],
        capture_output=True, text=True, timeout=120, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    assert "reward.goal_reward" in out.stderr and "1e+07" in out.stderr


# --------------------------------------------------------------------------- zenoh helpers


class Rogue:
    """A queryable on ``khepera/<robot>/checkpoint/latest`` in its own session, answering every
    query with the given payloads in order (and claiming to be complete, to be preferred)."""

    def __init__(self, endpoint: str, robot: str, payloads: list[bytes]) -> None:
        self.session = zenoh.open(zenoh_config(endpoint, listen=False))
        self.zid = str(self.session.info.zid())
        self.key = ck.latest_key(robot)
        self.payloads = payloads
        self.queryable = self.session.declare_queryable(self.key, self._answer, complete=True)

    def _answer(self, query: zenoh.Query) -> None:
        with query:
            for payload in self.payloads:
                query.reply(self.key, payload)

    def close(self) -> None:
        self.queryable.undeclare()
        self.session.close()


def _repliers(session: zenoh.Session, key: str) -> set[str]:
    """The zenoh ids of every queryable that answers ``key`` now."""
    got = session.get(
        key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=2
    )
    return {str(r.replier_id.zid) for r in got if r.replier_id is not None}


def _wait_repliers(session: zenoh.Session, key: str, n: int) -> None:
    wait_for(lambda: len(_repliers(session, key)) >= n, 20, f"{n} queryable(s) on {key}")


def _bad_replies() -> dict[str, bytes]:
    """Rogue replies for robot r1, each keyed by what the refusal must say."""
    return {
        "checkpoint of robot 'r2', not 'r1'": ck.encode_checkpoint(make_snapshot("r2", 900)),
        "wrong magic": b"\x93garbage, not a checkpoint",
        "step 1000000000 exceeds": _forge(
            _learner(_replace(make_snapshot("r1", 800), step=10**9, total_reward=1e9), step=800)
        ),
        "weights[0][0] = 1e+300": _forge(
            _weights_at(make_snapshot("r1", 800), (0, 0, 1e300), (1, 0, -1e300))
        ),
    }


def _refusals(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]


# --------------------------------------------------------------------------- item 1: replies


def test_resume_over_zenoh_takes_the_newest_valid_reply_and_names_each_refused(
    peer: tuple[zenoh.Session, str], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    session, endpoint = peer
    store = tmp_path / "ckpt"
    real = make_snapshot("r1", 500, seed=5)
    ck.write_checkpoint(store, real)
    bad = _bad_replies()
    older = make_snapshot("r1", 300, seed=3)  # valid, but older than the service's
    rogue = Rogue(endpoint, "r1", [*bad.values(), ck.encode_checkpoint(older)])
    service = Proc([*KHEPERA_RT, "checkpoint", "--dir", str(store), "--endpoint", endpoint])
    try:
        service.wait_line("ready")
        _wait_repliers(session, ck.latest_key("r1"), 2)  # the rogue and the service
        caplog.set_level(logging.WARNING, logger="khepera_rt.checkpoint")
        caplog.clear()
        assert ck.query_latest(session, "r1", timeout=5) == real
        refused = _refusals(caplog)
        assert len(refused) == len(bad), refused
        for reason in bad:
            assert sum(reason in line for line in refused) == 1, (reason, refused)
        assert all(rogue.zid in line for line in refused), refused  # who sent it
        assert service.stop() == 0
    finally:
        service.kill()
        rogue.close()


def test_a_garbage_reply_does_not_abort_the_resume(
    peer: tuple[zenoh.Session, str], caplog: pytest.LogCaptureFixture
) -> None:
    session, endpoint = peer
    older = make_snapshot("r1", 300, seed=3)
    rogue = Rogue(endpoint, "r1", [*_bad_replies().values(), ck.encode_checkpoint(older)])
    try:
        _wait_repliers(session, ck.latest_key("r1"), 1)
        caplog.set_level(logging.WARNING, logger="khepera_rt.checkpoint")
        caplog.clear()
        assert ck.query_latest(session, "r1", timeout=5) == older
        assert len(_refusals(caplog)) == len(_bad_replies())
    finally:
        rogue.close()


def test_only_bad_replies_are_refused_with_every_reason(peer: tuple[zenoh.Session, str]) -> None:
    session, endpoint = peer
    bad = _bad_replies()
    rogue = Rogue(endpoint, "r1", list(bad.values()))
    try:
        _wait_repliers(session, ck.latest_key("r1"), 1)
        with pytest.raises(ck.CheckpointError) as info:
            ck.query_latest(session, "r1", timeout=5)
        message = str(info.value)
        assert f"all {len(bad)} checkpoint replies refused" in message
        for reason in bad:
            assert reason in message, (reason, message)
    finally:
        rogue.close()


# --------------------------------------------------------------------------- item 2: service


def test_service_stores_only_snapshots_of_the_key_s_robot_within_bounds(
    peer: tuple[zenoh.Session, str], tmp_path: Path
) -> None:
    session, endpoint = peer
    store = tmp_path / "ckpt"
    service = Proc([*KHEPERA_RT, "checkpoint", "--dir", str(store), "--endpoint", endpoint])
    block = zenoh.CongestionControl.BLOCK  # as in test_checkpoint_service: no drops of our own
    pubs = {
        robot: session.declare_publisher(messages.key(robot, "weights"), congestion_control=block)
        for robot in ("khepera", "r1")
    }
    try:
        service.wait_line("ready")
        wait_for(
            lambda: all(_matching(p) for p in pubs.values()),
            15,
            "the service's subscriber",
        )
        # Each key's forgeries come before a good snapshot on the same key: once the good one
        # is stored, the service (one subscriber, one writer, in order) has judged them.
        pubs["khepera"].put(messages.encode(make_snapshot("victim", 700)))
        pubs["khepera"].put(messages.encode(make_snapshot("khepera", 50)))
        pubs["r1"].put(messages.encode(_learner(make_snapshot("r1", 10**12), step=100)))
        pubs["r1"].put(messages.encode(_weights_at(make_snapshot("r1", 200), (0, 0, 1e300))))
        pubs["r1"].put(messages.encode(make_snapshot("r1", 100)))

        def names() -> set[str]:
            return {p.name.rsplit("-", 1)[0] for p in store.glob("*.ckpt")}

        want = {"khepera-000000000050", "r1-000000000100"}
        try:
            wait_for(lambda: want <= names(), 15, "the good snapshots stored")
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {sorted(names())} {service.errors}") from None
        assert names() == {"khepera-000000000050", "r1-000000000100"}

        def logged(text: str) -> bool:
            return any(text in line for line in service.errors)

        wait_for(
            lambda: (
                logged("khepera/khepera/weights")
                and logged("'victim'")
                and logged("step 1000000000000 exceeds")
                and logged("weights[0][0] = 1e+300")
            ),
            10,
            f"the refusals in the service's log: {service.errors}",
        )
        assert service.stop() == 0
    finally:
        for pub in pubs.values():
            pub.undeclare()
        service.kill()
