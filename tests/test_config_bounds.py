"""Every number of the config and of an arena is finite and inside a documented range, checked
where it is loaded, with the field named (issue 10, item 5; issue 12's ``[sim] arena`` comment).

Before the fix ``runtime.tick_period = 1e23`` passed ``config --check`` and made ``serve
--fast`` spin (1e25 simulator sub-steps for one tick) deaf to SIGTERM; ``inf`` and ``1e308``
ended in tracebacks; ``learner.w0 = nan`` stopped the learner at step 0 ("max() arg is an empty
sequence"); ``reward.*`` accepted NaN; an arena lamp of intensity 1e308 or a boundary at 1e300
passed ``sim --check`` and failed in serve.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import pytest
from test_sim_arena import GOOD as ARENA_GOOD

from khepera_rt import checkpoint as ck
from khepera_rt import config as cfg
from khepera_rt.sim import ArenaError, load_arena, shipped_arenas
from khepera_rt.sim import arena as arena_mod

KHEPERA_RT = [sys.executable, "-m", "khepera_rt.cli"]
REPO = Path(__file__).resolve().parent.parent


def _run(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(
            [*KHEPERA_RT, *argv], capture_output=True, text=True, timeout=timeout, cwd=REPO
        )
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(f"khepera-rt {argv} did not end within {timeout} s") from exc


def _numeric_fields() -> list[tuple[str, str]]:
    """(dotted name, 'int' | 'float') of every scalar number of the config, found by msgspec."""
    out = []
    for section in msgspec.structs.fields(cfg.Config):
        info = msgspec.inspect.type_info(section.type)
        assert isinstance(info, msgspec.inspect.StructType)
        for f in info.fields:
            t = f.type.type if isinstance(f.type, msgspec.inspect.Metadata) else f.type
            if isinstance(t, msgspec.inspect.IntType):
                out.append((f"{section.name}.{f.name}", "int"))
            elif isinstance(t, msgspec.inspect.FloatType):
                out.append((f"{section.name}.{f.name}", "float"))
    return out


NUMERIC = _numeric_fields()

# Fields whose range depends on another field: set the partner so that both bounds are legal.
PARTNERS: dict[str, dict[str, Any]] = {
    "serial.reopen_backoff_min": {"serial.reopen_backoff_max": 3600.0},
    "serial.reopen_backoff_max": {"serial.reopen_backoff_min": 0.001},
    "reward.obstacle_clear_below": {"reward.obstacle_proximity_min": 1023},
    "reward.obstacle_proximity_min": {"reward.obstacle_clear_below": 0},
}


def _set(dotted: str, value: Any) -> cfg.Config:
    return cfg.with_overrides(cfg.Config(), {**PARTNERS.get(dotted, {}), dotted: value}, "test")


def _outside(kind: str, bound: float, is_open: bool, away: float) -> float:
    if is_open:
        return bound
    return bound + away if kind == "int" else math.nextafter(bound, away * math.inf)


def _inside(kind: str, bound: float, is_open: bool, inward: float) -> float:
    if not is_open:
        return int(bound) if kind == "int" else bound
    return bound + inward if kind == "int" else math.nextafter(bound, inward * math.inf)


# --------------------------------------------------------------------------- the issue's values


ISSUE_CONFIGS = {
    "tick_period 1e23": ("[runtime]\ntick_period = 1e23\n", "runtime.tick_period"),
    "tick_period inf": ("[runtime]\ntick_period = inf\n", "runtime.tick_period"),
    "tick_period 1e308": ("[runtime]\ntick_period = 1e308\n", "runtime.tick_period"),
    "w0 nan": ("[learner]\nw0 = nan\n", "learner.w0"),
    "goal_reward nan": ("[reward]\ngoal_reward = nan\n", "reward.goal_reward"),
    "obstacle_penalty nan": ("[reward]\nobstacle_penalty = nan\n", "reward.obstacle_penalty"),
    "turn_penalty nan": ("[reward]\nturn_penalty = nan\n", "reward.turn_penalty"),
}


@pytest.mark.parametrize("case", list(ISSUE_CONFIGS))
def test_config_check_refuses_the_issues_values(tmp_path: Path, case: str) -> None:
    text, field = ISSUE_CONFIGS[case]
    path = tmp_path / "robot.toml"
    path.write_text(text, encoding="utf-8")
    out = _run("config", "--check", str(path))
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"{path}: {field}: " in out.stderr, out.stderr
    assert "Traceback" not in out.stderr, out.stderr


@pytest.mark.parametrize(
    ("dotted", "value", "shown"),
    [
        ("runtime.tick_period", 1e23, "got 1e+23"),
        ("runtime.tick_period", math.inf, "got inf"),
        ("learner.w0", math.nan, "got nan"),
        ("reward.goal_reward", 1e7, "got 1e+07"),
        ("runtime.tick_period", math.nextafter(10.0, math.inf), "got 10.000000000000002"),
    ],
)
def test_the_error_names_the_field_and_the_value(dotted: str, value: float, shown: str) -> None:
    with pytest.raises(cfg.ConfigError) as err:
        cfg.with_overrides(cfg.Config(), {dotted: value}, "--set")
    assert str(err.value).startswith(f"--set: {dotted}: "), err.value
    assert shown in str(err.value), err.value


# --------------------------------------------------------------------------- every field


def test_every_number_of_the_config_has_a_finite_documented_range() -> None:
    ranges = cfg.numeric_ranges()
    assert {name for name, _ in NUMERIC} == set(ranges)
    text = cfg.default_toml()
    for name, _ in NUMERIC:
        r = ranges[name]
        assert math.isfinite(r.lo) and math.isfinite(r.hi) and r.lo < r.hi, (name, r)
        # the printed file states the range just after the field's documentation
        assert f"# range: {r.text(name.split('.')[1])}\n" in text, name


@pytest.mark.parametrize(("dotted", "kind"), NUMERIC)
def test_each_number_outside_its_range_is_refused_naming_it(dotted: str, kind: str) -> None:
    r = cfg.numeric_ranges()[dotted]
    bad: list[float] = [_outside(kind, r.lo, r.lo_open, -1), _outside(kind, r.hi, r.hi_open, 1)]
    if kind == "float":
        bad += [math.nan, math.inf, -math.inf]
    for value in bad:
        with pytest.raises(cfg.ConfigError) as err:
            _set(dotted, value)
        assert str(err.value).startswith(f"test: {dotted}: "), (value, str(err.value))


@pytest.mark.parametrize(("dotted", "kind"), NUMERIC)
def test_each_number_at_its_bounds_is_accepted(dotted: str, kind: str) -> None:
    r = cfg.numeric_ranges()[dotted]
    section, name = dotted.split(".")
    for value in (_inside(kind, r.lo, r.lo_open, 1), _inside(kind, r.hi, r.hi_open, -1)):
        assert getattr(getattr(_set(dotted, value), section), name) == value


def test_every_default_is_inside_its_range() -> None:
    defaults = msgspec.to_builtins(cfg.Config())
    for dotted, r in cfg.numeric_ranges().items():
        section, name = dotted.split(".")
        assert r.contains(defaults[section][name]), dotted


def test_reward_and_w0_bounds_are_the_checkpoints() -> None:
    # a legal config can never make weights that every checkpoint refuses as absurd
    for name in ("learner.w0", "reward.goal_reward", "reward.obstacle_penalty",
                 "reward.turn_penalty"):  # fmt: skip
        r = cfg.numeric_ranges()[name]
        assert (r.lo, r.hi) == (-ck.MAX_ABS_REWARD, ck.MAX_ABS_REWARD), name


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"reward.goal_light_sensors": [8]}, "reward.goal_light_sensors"),
        ({"reward.goal_light_sensors": [2, -1]}, "reward.goal_light_sensors"),
        ({"reward.goal_light_sensors": []}, "reward.goal_light_sensors"),
        ({"serial.reopen_backoff_min": 10.0}, "serial.reopen_backoff_max"),
        ({"reward.obstacle_clear_below": 1010}, "reward.obstacle_clear_below"),
    ],
)
def test_numbers_serve_would_refuse_later_are_refused_at_load(
    overrides: dict[str, Any], field: str
) -> None:
    with pytest.raises(cfg.ConfigError) as err:
        cfg.with_overrides(cfg.Config(), overrides, "test")
    assert str(err.value).startswith(f"test: {field}"), err.value


def test_serve_runs_at_the_largest_legal_tick_period_and_refuses_beyond(tmp_path: Path) -> None:
    hi = cfg.numeric_ranges()["runtime.tick_period"].hi
    assert hi <= 10.0  # a tick simulates at most 1000 sub-steps of 10 ms
    summary = tmp_path / "summary.json"
    ok = _run("serve", "--fast", "--no-bus", "--steps", "5", "--status", "off",
              "--set", f"runtime.tick_period={hi!r}", "--summary", str(summary))  # fmt: skip
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert json.loads(summary.read_text())["steps"] == 5
    beyond = _run("serve", "--fast", "--no-bus", "--steps", "5", "--status", "off",
                  "--set", "runtime.tick_period=1e23", timeout=30)  # fmt: skip
    assert beyond.returncode == 2, beyond.stdout + beyond.stderr
    assert "runtime.tick_period" in beyond.stderr and "Traceback" not in beyond.stderr


def test_the_sim_arena_comment_names_every_shipped_arena() -> None:
    info = msgspec.inspect.type_info(cfg.SimConfig)
    assert isinstance(info, msgspec.inspect.StructType)
    (arena,) = [f for f in info.fields if f.name == "arena"]
    doc = cfg._field_doc(arena.type)
    assert {"default", "aliased", "open"} <= set(shipped_arenas())
    for name in shipped_arenas():
        assert f"'{name}'" in doc, name


# --------------------------------------------------------------------------- arenas

GOOD = ARENA_GOOD + """
[[landmark]]
name = "corner"
pose = [60, 240, 90]
"""
"""test_sim_arena's good arena, with a landmark (its pose has bounds of its own)."""

HUGE_BOX = "[[-1e300, -1e300], [1e300, -1e300], [1e300, 1e300], [-1e300, 1e300], [-1e300, -1e300]]"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "arena.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("[lamp]\n", "[lamp]\nintensity = 1e308\n", "lamp.intensity"),
        ("[[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]]", HUGE_BOX, "boundary.points[0][0]"),
    ],
)
def test_sim_check_refuses_the_issues_arenas(
    tmp_path: Path, old: str, new: str, field: str
) -> None:
    path = _write(tmp_path, GOOD.replace(old, new))
    out = _run("sim", "--check", "--arena", str(path))
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"{path}: {field}: " in out.stderr, out.stderr
    assert "Traceback" not in out.stderr, out.stderr


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("[lamp]\n", "[lamp]\nintensity = 100.0001\n", "lamp.intensity"),
        ("[400, 0], [400, 300]", "[400, 0], [100001, 300]", "boundary.points[2][0]"),
        ("[210, 140], [210, 160]", "[210, 140], [210, -100001]", "obstacle[0].points[2][1]"),
        ("position = [350, 250]", "position = [350, 1e6]", "lamp.position[1]"),
        ("center = [350, 250]", "center = [-1e6, 250]", "goal.center[0]"),
        ("radius = 100", "radius = 100001", "goal.radius"),
        ("pose = [60, 60, 0]", "pose = [1e6, 60, 0]", "start.pose[0]"),
        ("pose = [60, 60, 0]", "pose = [60, 60, 1e300]", "start.pose[2]"),
        ("pose = [60, 60, 0]", "pose = [60, 60, -361]", "start.pose[2]"),
        ("pose = [60, 60, 0]", "region = { x = [50, 1e6], y = [60, 70] }", "start.region.x[1]"),
        (
            "pose = [60, 60, 0]",
            "region = { x = [50, 60], y = [60, 70], heading_deg = 1e9 }",
            "start.region.heading_deg",
        ),
        ("pose = [60, 240, 90]", "pose = [60, 240, 720]", "landmark[0].pose[2]"),
        ("pose = [60, 240, 90]", "pose = [60, 1e200, 90]", "landmark[0].pose[1]"),
    ],
)
def test_arena_numbers_outside_their_range_are_refused_naming_file_and_field(
    tmp_path: Path, old: str, new: str, field: str
) -> None:
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ArenaError) as err:
        load_arena(path)
    assert str(err.value).startswith(f"{path}: {field}: "), err.value
    assert "must be" in str(err.value), err.value


def test_arena_numbers_at_their_documented_bounds_are_accepted(tmp_path: Path) -> None:
    c, h = arena_mod.COORD_MAX_MM, arena_mod.HEADING_MAX_DEG
    assert (c, h) == (1e5, 360.0)
    edge = f"[[-{c}, -{c}], [{c}, -{c}], [{c}, {c}], [-{c}, {c}], [-{c}, -{c}]]"
    text = (
        GOOD.replace("[[0, 0], [400, 0], [400, 300], [0, 300], [0, 0]]", edge)
        .replace("[lamp]\n", f"[lamp]\nintensity = {arena_mod.LAMP_INTENSITY_MAX}\n")
        .replace("radius = 100", f"radius = {arena_mod.GOAL_RADIUS_MAX_MM}")
        .replace("pose = [60, 60, 0]", f"pose = [60, 60, -{h}]")
        .replace("pose = [60, 240, 90]", f"pose = [60, 240, {h}]")
    )
    arena = load_arena(_write(tmp_path, text))
    assert arena.lamp_intensity == arena_mod.LAMP_INTENSITY_MAX == 100.0
    assert arena.goal_radius == arena_mod.GOAL_RADIUS_MAX_MM
    assert arena.start_pose == (60.0, 60.0, -h) and arena.boundary.points[2] == (c, c)
    for name in shipped_arenas():
        load_arena(name)


@pytest.mark.parametrize(
    ("field", "value", "listed"),
    [
        ("serial.baud", 12345, "9600, 19200, 38400, 57600, 115200"),
        ("reward.obstacle_rule", "sometimes", "onset, tick, access_or_crush"),
    ],
)
def test_a_value_outside_a_choice_lists_the_choices(field: str, value: object, listed: str) -> None:
    # wherever the value comes from (file, --set, a flag), the error says what is allowed
    section, name = field.split(".")
    with pytest.raises(cfg.ConfigError) as err:
        cfg.from_mapping({section: {name: value}}, "f.toml")
    assert f"{field}: Invalid enum value" in str(err.value)
    assert f"(expected one of {listed})" in str(err.value)
