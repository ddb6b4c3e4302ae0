"""The Gymnasium env (khepera_rt.gym): API conformance, seeding, the vector env, and that it is
the runtime's model - the same readings and rewards as build_fast_loop, tick for tick."""

from __future__ import annotations

import asyncio
import warnings

import gymnasium as gym
import msgspec
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import khepera_rt.gym
from khepera_rt import messages
from khepera_rt.config import ActionConfig, Config, RewardConfig, RuntimeConfig, SimConfig
from khepera_rt.gym import ENV_ID, KheperaEnv
from khepera_rt.learn.encoding import TABLE1
from khepera_rt.runtime import ListPublisher, build_fast_loop
from khepera_rt.sim.arena import ArenaError

GOAL_LIGHT_MAX = RewardConfig().goal_light_max


def _config(arena: str = "default", seed: int = 0) -> Config:
    return Config(
        sim=SimConfig(arena=arena), runtime=RuntimeConfig(seed=seed, weights_every=1_000_000)
    )


# --- the API --------------------------------------------------------------------------------


@pytest.mark.parametrize("obs", ["readings", "state"])
def test_check_env_passes_without_warnings(obs: str) -> None:
    env = gym.make(ENV_ID, obs=obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's checker warns rather than fails
        check_env(env.unwrapped)
    env.close()


def test_spaces() -> None:
    env = KheperaEnv()
    assert env.action_space == gym.spaces.Discrete(4)
    box = env.observation_space
    assert isinstance(box, gym.spaces.Box) and box.shape == (16,) and box.dtype == np.float32
    assert box.high.tolist() == [1023.0] * 8 + [512.0] * 8 and not box.low.any()
    ints = KheperaEnv(dtype=np.int32)
    obs, _ = ints.reset(seed=0)
    assert obs.dtype == np.int32 and obs in ints.observation_space
    assert KheperaEnv(obs="state").observation_space == gym.spaces.Discrete(162)


def test_make_kwargs_reach_the_env_and_module_syntax_works(near_lamp: str) -> None:
    env = gym.make("khepera_rt.gym:khepera_rt/Khepera-v0", arena=str(near_lamp), obs="state")
    inner = env.unwrapped
    assert isinstance(inner, KheperaEnv)
    assert inner.arena.name == "near_lamp" and inner.obs_kind == "state"
    assert env.spec is not None and env.spec.max_episode_steps == khepera_rt.gym.MAX_EPISODE_STEPS
    state, info = env.reset(seed=1)
    assert state == TABLE1.encode(info["readings"][:8], info["readings"][8:])[0]
    # config's arena when none is given; the action table from the config
    cfg = msgspec.structs.replace(_config("open"), actions=ActionConfig(forward_speed=20))
    env2 = KheperaEnv(config=cfg)
    assert env2.arena.name == "open" and env2.speeds[0] == (20, 20)


def test_bad_arguments_give_clear_errors() -> None:
    with pytest.raises(ValueError, match="obs: 'pixels' is not one of 'readings', 'state'"):
        KheperaEnv(obs="pixels")
    with pytest.raises(ArenaError, match="no_such_arena: no such shipped arena"):
        KheperaEnv(arena="no_such_arena")
    with pytest.raises(TypeError, match=r"config: expected a khepera_rt\.config\.Config"):
        KheperaEnv(config={"sim": {}})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dtype: int8 cannot hold readings"):
        KheperaEnv(dtype=np.int8)
    with pytest.raises(ValueError, match="render_mode: 'human' is not supported"):
        KheperaEnv(render_mode="human")
    position = msgspec.structs.replace(Config(), actions=ActionConfig(mode="position"))
    with pytest.raises(ValueError, match="speed mode only"):
        KheperaEnv(config=position)
    env = KheperaEnv()
    with pytest.raises(ResetNeeded, match="before reset"):
        env.step(0)
    env.reset(seed=0)
    for bad in (4, -1, 1.5, "forward"):
        with pytest.raises(ValueError, match=r"action: .* is not an action index 0\.\.3"):
            env.step(bad)  # type: ignore[arg-type]
    assert env.step(np.int64(2))[0] in env.observation_space
    with pytest.raises(ValueError, match="options are not supported"):
        env.reset(options={"pose": (0, 0, 0)})


# --- seeding --------------------------------------------------------------------------------


def _rollout(env: gym.Env, seed: int, actions: list[int]) -> list[tuple]:
    obs, _ = env.reset(seed=seed)
    out: list[tuple] = [(np.asarray(obs).tolist(), None)]
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        out.append((np.asarray(obs).tolist(), reward, terminated, truncated))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append((np.asarray(obs).tolist(), None))
    return out


def test_same_seed_same_episode_other_seed_other() -> None:
    actions = np.random.default_rng(7).integers(0, 4, size=150).tolist()
    env = gym.make(ENV_ID, arena="open")
    first = _rollout(env, 11, actions)
    again = _rollout(env, 11, actions)  # the same env, reseeded
    other_env = _rollout(gym.make(ENV_ID, arena="open"), 11, actions)  # another env
    assert first == again == other_env
    assert _rollout(env, 12, actions) != first
    # the start pose is seeded too: the open arena draws it from a region
    poses = set()
    for seed in (1, 2, 3):
        env.reset(seed=seed)
        poses.add(env.unwrapped.firmware.robot.pose)  # type: ignore[attr-defined]
    assert len(poses) == 3


def test_unseeded_reset_draws_the_run_seed_from_np_random() -> None:
    env = KheperaEnv()
    env.reset()
    assert env.run_seed is not None and 0 <= env.run_seed < 2**32
    first = env.run_seed
    env.reset()  # continues the same robot
    assert env.run_seed == first


# --- episodes -------------------------------------------------------------------------------


def test_goal_terminates_and_reset_puts_the_robot_back(near_lamp: str) -> None:
    env = gym.make(ENV_ID, arena=str(near_lamp))
    obs, info = env.reset(seed=0)
    start = env.unwrapped.firmware.robot.pose  # type: ignore[attr-defined]
    assert start[:2] == (228.0, 288.0) and not info["goal"]
    steps = 0
    while steps < 40:
        obs, reward, terminated, truncated, info = env.step(0)
        steps += 1
        if terminated:
            break
    assert terminated and not truncated and reward == 200.0
    assert info["kind"] == "goal" and steps > 1
    assert min(obs[8:]) <= GOAL_LIGHT_MAX  # the brightest light sensor reads the goal
    with pytest.raises(ResetNeeded, match="ended at a goal"):
        env.unwrapped.step(0)
    obs, info = env.reset()  # no seed: the next start of the same robot
    robot = env.unwrapped.firmware.robot  # type: ignore[attr-defined]
    assert robot.pose[:2] == (228.0, 288.0) and robot.speed_l == robot.speed_r == 0
    assert min(obs[8:]) > GOAL_LIGHT_MAX and not info["goal"]
    assert env.step(0)[2] is False


def test_random_rollout_is_truncated_by_the_time_limit() -> None:
    env = gym.make(ENV_ID, max_episode_steps=50)
    env.reset(seed=3)
    env.action_space.seed(3)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated) and steps < 1000:
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        assert obs in env.observation_space and reward in (0.0, -4.0, -5.0, 200.0)
    assert steps <= 50 and (terminated or (truncated and steps == 50))


def test_rgb_array_render() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 100
    assert frame.std() > 0  # something is drawn
    assert KheperaEnv().render() is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped)


# --- the vector env -------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_matches_single_envs(mode: str) -> None:
    actions = np.random.default_rng(5).integers(0, 4, size=(40, 2))
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode=mode, arena="open")
    try:
        assert envs.single_action_space == gym.spaces.Discrete(4)
        assert envs.observation_space.shape == (2, 16)
        obs, _ = envs.reset(seed=21)  # sub-env i is seeded 21 + i
        rows, rewards = [obs], []
        for a in actions:
            obs, reward, _, _, _ = envs.step(a)
            rows.append(obs)
            rewards.append(reward)
    finally:
        envs.close()
    for i in range(2):
        single = KheperaEnv(arena="open")
        obs, _ = single.reset(seed=21 + i)
        assert np.array_equal(obs, rows[0][i])
        for k, a in enumerate(actions[:, i]):
            obs, reward, terminated, _, _ = single.step(int(a))
            assert np.array_equal(obs, rows[k + 1][i]) and reward == rewards[k][i]
            assert not terminated  # (a goal would autoreset the vector's sub-env)


# --- one model: the env is build_fast_loop's robot, detector and clock ----------------------


async def _fast_loop_ticks(config: Config, steps: int) -> tuple[list[tuple], dict]:
    """Per tick of build_fast_loop: (readings, reward, action, base state); action and base
    state are -1 on a goal tick."""
    pub = ListPublisher()
    loop, firmware = await build_fast_loop(config, publisher=pub)
    await loop.run(steps=steps)
    sensors = [m for m in pub.messages if isinstance(m, messages.SensorSnapshot)]
    states = [m for m in pub.messages if isinstance(m, messages.StateSnapshot)]
    assert len(sensors) == len(states) == steps and loop.link_faults == 0
    ticks = [
        (list(s.proximity) + list(s.light), t.reward, t.action, t.base_state)
        for s, t in zip(sensors, states, strict=True)
    ]
    return ticks, firmware.robot.get_state()


# open seed 3: a run with goals (four in 800 ticks under today's defaults), so the replay
# crosses episodes
@pytest.mark.parametrize(("arena", "seed", "steps"), [("open", 3, 800), ("default", 0, 300)])
def test_env_equals_the_fast_loop(arena: str, seed: int, steps: int) -> None:
    """The actions the learner chose in a --fast run, replayed in the env seeded with the
    run's seed, give that run's readings and rewards at every tick, across goals; the
    ``obs="state"`` env gives the learner's Table 1 state."""
    config = _config(arena, seed)
    ticks, final = asyncio.run(_fast_loop_ticks(config, steps))
    env = KheperaEnv(config=config)
    states = KheperaEnv(config=config, obs="state")
    obs, info = env.reset(seed=seed)
    assert obs.tolist() == ticks[0][0] and info["kind"] == ""
    assert states.reset(seed=seed)[0] == ticks[0][3]
    goals = 0
    for k in range(1, steps):
        readings, reward, action, base_state = ticks[k]
        previous = ticks[k - 1][2]
        if previous == -1:  # the previous tick was a goal: the runtime reset the robot
            obs, info = env.reset()
            state, _ = states.reset()
            assert reward == 0.0  # the first tick of an episode earns nothing here
        else:
            obs, r, terminated, _, info = env.step(previous)
            state = states.step(previous)[0]
            assert r == reward, f"tick {k}"
            assert terminated == (action == -1), f"tick {k}"
            goals += terminated
        assert obs.tolist() == readings, f"tick {k}"
        assert base_state in (-1, state), f"tick {k}"
    if arena == "open":
        assert goals >= 2, goals  # the replay crossed episodes
    mine = env.firmware.robot.get_state()  # type: ignore[union-attr]
    for key in ("x", "y", "theta", "step", "counter"):
        assert mine[key] == final[key], key
