"""The vector env over the batched engine (khepera_rt.gym.vector): Gymnasium's VectorEnv API,
and that robot i is the single env seeded s + i, step for step, across goals and time limits
(checked against the single env and against Gymnasium's SyncVectorEnv of single envs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode

from khepera_rt.config import RewardConfig
from khepera_rt.gym import ENV_ID, MAX_EPISODE_STEPS, KheperaEnv, KheperaVectorEnv
from khepera_rt.learn.encoding import TABLE1

GOAL_LIGHT_MAX = RewardConfig().goal_light_max


def _mostly_forward(seed: int, steps: int, n: int) -> np.ndarray:
    """Actions, forward 70 % of the time: some episodes reach the goal, some time out."""
    rng = np.random.default_rng(seed)
    return np.where(rng.random((steps, n)) < 0.7, 0, rng.integers(1, 4, (steps, n)))


def test_make_vec_builds_one_engine_of_n_robots(near_lamp: str) -> None:
    for mode in (None, "vector_entry_point"):
        envs = gym.make_vec(ENV_ID, num_envs=5, vectorization_mode=mode, arena=near_lamp)
        assert isinstance(envs, KheperaVectorEnv) and isinstance(envs, gym.vector.VectorEnv)
        assert envs.arena.name == "near_lamp"
        assert envs.max_episode_steps == MAX_EPISODE_STEPS  # the registration's
        assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        assert envs.single_action_space == gym.spaces.Discrete(4)
        assert envs.action_space == gym.spaces.MultiDiscrete([4] * 5)
        assert envs.single_observation_space == KheperaEnv().observation_space
        assert envs.observation_space.shape == (5, 16)
        obs, info = envs.reset(seed=0)
        assert obs.shape == (5, 16) and obs.dtype == np.float32 and obs in envs.observation_space
        assert envs.engine is not None and envs.engine.n == 5 and not envs.engine.shared
        assert info["readings"].shape == (5, 16) and info["_readings"].all()
        obs, rewards, terminated, truncated, info = envs.step(np.zeros(5, dtype=np.int64))
        assert obs in envs.observation_space
        assert rewards.shape == terminated.shape == truncated.shape == (5,)
        assert rewards.dtype == np.float64 and terminated.dtype == truncated.dtype == np.bool_
        envs.close()
        assert envs.closed and envs.engine is None
    states = gym.make_vec(ENV_ID, num_envs=3, obs="state", dtype=np.int32, max_episode_steps=7)
    assert states.observation_space == gym.spaces.MultiDiscrete([162] * 3)
    assert states.max_episode_steps == 7  # type: ignore[attr-defined]
    obs, info = states.reset(seed=4)
    r = info["readings"]
    assert obs.tolist() == [TABLE1.encode(r[i, :8], r[i, 8:])[0] for i in range(3)]


def test_robot_i_is_the_single_env_seeded_s_plus_i(near_lamp: str) -> None:
    """Replayed in ``gym.make`` single envs (TimeLimit included), each robot's observations,
    rewards and flags are the single env's; the step after an episode ends is the single
    env's unseeded ``reset()``."""
    n, steps, limit = 4, 120, 10
    actions = _mostly_forward(1, steps, n)
    envs = KheperaVectorEnv(n, arena=near_lamp, max_episode_steps=limit)
    obs, info = envs.reset(seed=30)
    vector = [(obs, None, None, None, info)]
    for a in actions:
        vector.append(envs.step(a))
    goals = truncations = ends = autoresets = 0
    for i in range(n):
        single = gym.make(ENV_ID, arena=near_lamp, max_episode_steps=limit)
        obs, info = single.reset(seed=30 + i)
        assert np.array_equal(obs, vector[0][0][i]) and info["time"] == vector[0][4]["time"][i]
        ended = False
        for k, a in enumerate(actions[:, i]):
            v_obs, v_reward, v_term, v_trunc, v_info = vector[k + 1]
            if ended:
                obs, info = single.reset()
                reward, terminated, truncated = 0.0, False, False
                autoresets += 1
            else:
                obs, reward, terminated, truncated, info = single.step(int(a))
            assert np.array_equal(obs, v_obs[i]), (i, k)
            assert (reward, terminated, truncated) == (v_reward[i], v_term[i], v_trunc[i]), (i, k)
            for key in ("readings", "kind", "goal", "collision", "turning", "time"):
                assert np.array_equal(info[key], v_info[key][i]), (i, k, key)
            ended = terminated or truncated
            ends += ended
            goals += terminated
            truncations += truncated
        # the same robot: its pose after the last tick
        robot = single.unwrapped.firmware.robot  # type: ignore[attr-defined]
        assert envs.engine is not None
        assert (robot.x, robot.y, robot.theta) == (
            envs.engine.x[i], envs.engine.y[i], envs.engine.theta[i])  # fmt: skip
    # the replay crossed both kinds of episode end, and their autoresets
    # (an episode that ends on the last step has no autoreset step in the replay)
    assert goals >= 3 and truncations >= 3 and autoresets == ends - sum(
        bool(vector[-1][2][i] or vector[-1][3][i]) for i in range(n)
    )


@pytest.mark.parametrize("obs", ["readings", "state"])
def test_equals_sync_vector_env_of_single_envs(near_lamp: str, obs: str) -> None:
    """The same batches, infos included, as ``vectorization_mode="sync"``."""
    n, steps = 3, 60
    actions = _mostly_forward(2, steps, n)
    kwargs = {"arena": near_lamp, "obs": obs, "max_episode_steps": 12}
    mine = gym.make_vec(ENV_ID, num_envs=n, **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **kwargs)
    a_obs, a_info = mine.reset(seed=[5, 9, 2])
    b_obs, b_info = sync.reset(seed=[5, 9, 2])
    assert np.array_equal(a_obs, b_obs) and a_obs.dtype == b_obs.dtype
    assert sorted(a_info) == sorted(b_info)
    ends = 0
    for a in actions:
        ours, theirs = mine.step(a), sync.step(a)
        for x, y in zip(ours[:4], theirs[:4], strict=True):
            assert np.array_equal(x, y) and x.dtype == y.dtype
        assert sorted(ours[4]) == sorted(theirs[4])
        for key, value in theirs[4].items():
            assert np.array_equal(ours[4][key], value), key
        ends += int(ours[2].sum() + ours[3].sum())
    assert ends >= 3
    mine.close()
    sync.close()


def test_autoreset_after_a_goal_and_after_the_time_limit(near_lamp: str) -> None:
    envs = KheperaVectorEnv(2, arena=near_lamp, max_episode_steps=6)
    envs.reset(seed=0)
    assert envs.engine is not None
    # robot 0 drives at the lamp; robot 1 backs away from it until the limit
    forward_back = np.array([0, 1])
    goal_step = 0
    while goal_step < 6:
        obs, rewards, terminated, truncated, info = envs.step(forward_back)
        goal_step += 1
        if terminated[0]:
            break
    assert terminated[0] and rewards[0] == 200.0 and info["kind"][0] == "goal"
    assert not truncated[0] and min(obs[0, 8:]) <= GOAL_LIGHT_MAX
    # the next step ignores robot 0's action: it is back at the start, wheels stopped
    obs, rewards, terminated, truncated, info = envs.step(forward_back)
    assert (envs.engine.x[0], envs.engine.y[0]) == (228.0, 288.0)
    assert tuple(envs.engine.speed[0]) == (0, 0)
    assert rewards[0] == 0.0 and not terminated[0] and not truncated[0]
    assert min(obs[0, 8:]) > GOAL_LIGHT_MAX and not info["goal"][0]
    for _ in range(goal_step + 1, 6):
        obs, rewards, terminated, truncated, info = envs.step(forward_back)
    assert truncated[1] and not terminated[1]  # 6 steps backwards: the limit
    assert envs.engine.x[1] < 228.0 - 4.0
    obs, rewards, terminated, truncated, info = envs.step(forward_back)
    assert rewards[1] == 0.0 and not truncated[1] and not terminated[1]
    assert (envs.engine.x[1], envs.engine.y[1]) == (228.0, 288.0)
    # each robot's episode counts its steps from its own reset
    assert envs._elapsed[1] == 0
    assert 0 < envs._elapsed[0] <= 6 - goal_step


def test_seeding(near_lamp: str) -> None:
    actions = np.random.default_rng(3).integers(0, 4, (30, 3))

    def rollout(envs: KheperaVectorEnv, seed: object) -> list[list[float]]:
        obs, _ = envs.reset(seed=seed)  # type: ignore[arg-type]
        out = [obs.ravel().tolist()]
        for a in actions:
            obs, rewards, *_ = envs.step(a)
            out.append(obs.ravel().tolist() + rewards.tolist())
        return out

    envs = KheperaVectorEnv(3, arena="open")
    first = rollout(envs, 40)
    assert rollout(envs, 40) == first  # the same env, reseeded
    assert rollout(KheperaVectorEnv(3, arena="open"), [40, 41, 42]) == first
    assert rollout(envs, 41)[0] != first[0]
    assert envs.run_seeds == [41, 42, 43]
    # robots differ from each other (own seeds, own start poses in the open arena's region)
    assert len({tuple(first[0][16 * i : 16 * i + 16]) for i in range(3)}) == 3
    # unseeded: the first reset draws the run seeds from np_random; later ones continue
    fresh = KheperaVectorEnv(2, arena="open")
    fresh.reset()
    seeds = fresh.run_seeds
    assert seeds is not None and all(0 <= s < 2**32 for s in seeds)
    t = fresh._time
    fresh.reset()
    assert fresh.run_seeds == seeds and fresh._time == t + fresh.period


def test_bad_calls_give_clear_errors() -> None:
    envs = KheperaVectorEnv(2)
    with pytest.raises(ResetNeeded, match="before reset"):
        envs.step(np.zeros(2, dtype=np.int64))
    envs.reset(seed=0)
    for bad in ([0], [0, 4], [-1, 0], [0.0, 1.0], [[0, 1]]):
        with pytest.raises(ValueError, match=r"actions: expected 2 action indices 0\.\.3"):
            envs.step(np.array(bad))
    assert envs.step([1, 2])[0] in envs.observation_space  # a list of ints is fine
    with pytest.raises(ValueError, match="options are not supported"):
        envs.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(ValueError, match="a list of 2 ints"):
        envs.reset(seed=[1, None])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="num_envs"):
        KheperaVectorEnv(0)
    with pytest.raises(ValueError, match="max_episode_steps"):
        KheperaVectorEnv(2, max_episode_steps=0)
    with pytest.raises(ValueError, match="render_mode"):
        KheperaVectorEnv(2, render_mode="rgb_array")
    with pytest.raises(ValueError, match="obs: 'pixels'"):  # the single env's own check
        KheperaVectorEnv(2, obs="pixels")


def test_gymnasiums_vector_wrappers_read_its_autoreset(near_lamp: str) -> None:
    """RecordEpisodeStatistics counts episodes by the autoreset mode in the metadata: every
    episode it reports is one that ended, with the return the single env's rewards sum to."""
    envs = gym.wrappers.vector.RecordEpisodeStatistics(
        gym.make_vec(ENV_ID, num_envs=2, arena=near_lamp, max_episode_steps=40)
    )
    envs.reset(seed=0)
    returns, lengths, ours, steps = [], [], [0.0, 0.0], [0, 0]
    done = np.zeros(2, dtype=bool)
    for _ in range(30):
        _, rewards, terminated, truncated, info = envs.step(np.zeros(2, dtype=np.int64))
        for i in range(2):
            if done[i]:  # the autoreset step: no part of an episode
                ours[i], steps[i] = 0.0, 0
            else:
                ours[i] += rewards[i]
                steps[i] += 1
        done = terminated | truncated
        if "episode" in info:
            ended = np.flatnonzero(info["_episode"])
            assert ended.tolist() == np.flatnonzero(done).tolist()
            returns += info["episode"]["r"][ended].tolist()
            lengths += info["episode"]["l"][ended].tolist()
            assert returns[-len(ended):] == [ours[i] for i in ended]
            assert lengths[-len(ended):] == [steps[i] for i in ended]
    assert len(returns) >= 4 and all(r >= 200.0 - 5.0 * 30 for r in returns)
    assert 200.0 in returns  # a clean drive to the lamp
