"""The compiled noise (khepera_rt/sim/noise.py) draws numpy's numbers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from khepera_rt.sim import load_arena
from khepera_rt.sim.engine import NOISE_BLOCK, WHEEL_NOISE_SD, Engine, noise_block
from khepera_rt.sim.noise import entropy_words, fill_blocks
from khepera_rt.sim.noise import ziggurat_nor_r as TAIL_START

# seeds of one to five 32-bit words (SeedSequence pads fewer than four, so 1..4 words and
# beyond are different paths through its hash); 0 is the one-word [0]
SEEDS = [0, 1, 7, 2**32 - 1, 2**32, 123_456_789, 2**64 + 3, 2**100 + 17, 2**140 + 5]
BLOCKS = [0, 1, 2, 255, 70_000, 2**32 - 1, 2**32 + 3]


def _entropy(seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    words = [entropy_words(s) for s in seeds]
    out = np.zeros((len(seeds), max(len(w) for w in words)), dtype=np.uint64)
    for i, w in enumerate(words):
        out[i, : len(w)] = w
    return out, np.array([len(w) for w in words], dtype=np.int64)


@pytest.mark.parametrize("stream", [1, 2])
def test_blocks_equal_numpys_generator(stream: int) -> None:
    entropy, n_entropy = _entropy(SEEDS)
    robots = np.arange(len(SEEDS))
    tail = 0
    for block in BLOCKS:
        out = np.full((len(SEEDS), NOISE_BLOCK, 16), np.nan)
        fill_blocks(robots, entropy, n_entropy, stream, block, out, 1.0, 0.0, 0.0, 0.0, False)
        for i, seed in enumerate(SEEDS):
            want = noise_block(seed, stream, block, np.empty((NOISE_BLOCK, 16)))
            assert np.array_equal(out[i], want), (seed, stream, block)
            tail += int(np.count_nonzero(np.abs(want) > TAIL_START))
    # values beyond the ziggurat's base come only from its tail branch (log1p): compared too
    assert tail > 0


def test_only_the_listed_robots_are_written_and_the_transform_is_numpys() -> None:
    seeds = [5, 6, 7]
    entropy, n_entropy = _entropy(seeds)
    out = np.full((3, NOISE_BLOCK, 2), -7.0)
    fill_blocks(np.array([2, 0]), entropy, n_entropy, 1, 9, out, WHEEL_NOISE_SD, 1.0, 0.5, 1.5,
                True)  # fmt: skip
    assert (out[1] == -7.0).all()
    for i in (0, 2):
        want = noise_block(seeds[i], 1, 9, np.empty((NOISE_BLOCK, 2)))
        want *= WHEEL_NOISE_SD
        want += 1.0
        np.clip(want, 0.5, 1.5, out=want)
        assert np.array_equal(out[i], want)


def test_the_engine_holds_numpys_blocks() -> None:
    # the engine's caches after 3 blocks of motion and readings are the numpy definitions
    seeds = [3, 2**40 + 1]
    engine = Engine(load_arena("default"), seeds)
    for i in range(2):
        engine.place(i, 300.0 + 100 * i, 300.0, 0.0)
    engine.set_speeds([4, 3], [3, 4])
    for tick in range(1, 3 * NOISE_BLOCK // 10 + 2):
        engine.advance_to_step(10 * tick)
        engine.read_sensors()
    wheel_block = (engine.step - 1) // NOISE_BLOCK
    sensor_block = (engine.step // 2) // NOISE_BLOCK
    assert wheel_block == 3 and sensor_block == 1
    for i, seed in enumerate(seeds):
        f = noise_block(seed, 1, wheel_block, np.empty((NOISE_BLOCK, 2)))
        f *= WHEEL_NOISE_SD
        f += 1.0
        np.clip(f, 0.5, 1.5, out=f)
        assert np.array_equal(engine._wheel[i], f)
        z = noise_block(seed, 2, sensor_block, np.empty((NOISE_BLOCK, 16)))
        assert np.array_equal(engine._sensor_z[i], z)


def test_negative_seeds_are_refused_as_numpy_refuses_them() -> None:
    with pytest.raises(ValueError):
        np.random.SeedSequence(-1)
    with pytest.raises(ValueError):
        entropy_words(-1)
