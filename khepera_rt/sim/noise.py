"""The engine's counter-based noise, compiled: numpy's own draws, bit for bit, without numpy's
per-block overhead.

A noise block is defined (:func:`khepera_rt.sim.engine.noise_block`) as the standard normals
of ``Generator(PCG64(SeedSequence(seed, spawn_key=(stream, block))))``.  Drawing a block that
way costs, per block and robot, about 9 us to build the SeedSequence and the PCG64 (Python
objects, a hash of the entropy, a 128-bit seeding) and 10 ns a normal; at R = 60 that was 41 %
of the engine's time.  This module computes the same numbers in numba, for all the stale
robots of a call at once:

* :func:`_pool` and :func:`_pcg_seed`: ``SeedSequence``'s entropy hash (``mix_entropy``) and
  ``generate_state(4, uint64)``, then ``PCG64``'s seeding (``pcg_setseq_128_srandom_r``), in
  uint32 words held in uint64 and 128-bit numbers as (high, low) uint64 pairs;
* :func:`_next64`: PCG64's step and XSL-RR output (numpy's ``pcg64_next64``);
* :func:`_standard_normal`: numpy's ziggurat (``random_standard_normal`` in numpy's
  ``distributions.c``), with numpy's tables as numba ships them for its own ``Generator``;
  :func:`fill_blocks` runs its common case inline with the state in registers.

Measured on the 2-core Xeon: 3 ns a normal against numpy's 10, and no per-block objects;
at R = 60 the engine now spends about 12 % of its time drawing noise.

Every operation is integer arithmetic, or the IEEE operation numpy's C code does in the same
order (the ziggurat's rare rejection branches call ``log1p`` and ``exp`` from the same libm),
so the draws are equal to numpy's: ``tests/test_sim_noise.py`` compares whole blocks, over
seeds of one to five 32-bit words, both streams and large block numbers.  Should a numpy
release change its ziggurat or its seeding, that test fails; the engine's results are defined
by numpy's draws, not by this copy.
"""

from __future__ import annotations

from typing import Any, Final

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# numpy's ziggurat tables (numpy/random/src/distributions/ziggurat_constants.h), as numba
# copies them for its own np.random.Generator support; not re-typed here.
from numba.np.random._constants import (
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

_KI = np.ascontiguousarray(ki_double, dtype=np.uint64)
_WI = np.ascontiguousarray(wi_double, dtype=np.float64)
_FI = np.ascontiguousarray(fi_double, dtype=np.float64)
_NOR_R: Final = float(ziggurat_nor_r)
_NOR_INV_R: Final = float(ziggurat_nor_inv_r)

# SeedSequence's hash constants (numpy/random/bit_generator.pyx).  Typed as uint64 so that
# numba keeps every product an unsigned integer (a uint64 times a Python int would be a float).
_M32 = np.uint64(0xFFFFFFFF)
_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)
_INIT_A = np.uint64(0x43B0D7E5)
_MULT_A = np.uint64(0x931E8875)
_INIT_B = np.uint64(0x8B51F9DD)
_MULT_B = np.uint64(0x58F38DED)
_MIX_MULT_L = np.uint64(0xCA01F9DD)
_MIX_MULT_R = np.uint64(0x4973F715)
_XSHIFT = np.uint64(16)
_POOL_SIZE: Final = 4
# PCG's default 128-bit multiplier, high and low words.
_PCG_MUL_HI = np.uint64(2549297995355413924)
_PCG_MUL_LO = np.uint64(4865540595714422341)
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U8 = np.uint64(8)
_U11 = np.uint64(11)
_U32 = np.uint64(32)
_U58 = np.uint64(58)
_U63 = np.uint64(63)
_U64 = np.uint64(64)
_BYTE = np.uint64(0xFF)
_MANTISSA = np.uint64(0x000FFFFFFFFFFFFF)
_TO_DOUBLE: Final = 1.0 / 9007199254740992.0


def entropy_words(seed: int) -> list[int]:
    """A seed as SeedSequence takes it: 32-bit words, least significant first (0 is ``[0]``),
    padded with zeros to the pool size (as SeedSequence pads the run entropy when there is a
    spawn key, so that a key cannot pass for entropy)."""
    if seed < 0:
        raise ValueError("a noise seed is a non-negative integer (as numpy's SeedSequence)")
    words = []
    v = int(seed)
    while True:
        words.append(v & 0xFFFFFFFF)
        v >>= 32
        if v == 0:
            break
    return words + [0] * (_POOL_SIZE - len(words))


@numba.njit(cache=True, inline="always")
def _hashmix(value: np.uint64, h: np.uint64) -> tuple[np.uint64, np.uint64]:
    """SeedSequence's ``hashmix`` on 32-bit words: (the mixed value, the next hash constant)."""
    value = (value ^ h) & _M32
    h = (h * _MULT_A) & _M32
    value = (value * h) & _M32
    value ^= value >> _XSHIFT
    return value, h


@numba.njit(cache=True, inline="always")
def _mix(x: np.uint64, y: np.uint64) -> np.uint64:
    """SeedSequence's ``mix``: ``L * x - R * y`` modulo 2^32, then the xor-shift."""
    r = ((_MIX_MULT_L * x) - (_MIX_MULT_R * y)) & _M32
    return r ^ (r >> _XSHIFT)


@numba.njit(cache=True)
def _pool(entropy: np.ndarray, n_entropy: int, stream: int, block: int) -> np.ndarray:
    """SeedSequence's pool of four words for ``entropy[:n_entropy]`` (padded to >= 4 words)
    and the spawn key (``stream``, ``block``)."""
    # the assembled entropy: run entropy, then each key element's 32-bit words
    words = np.empty(n_entropy + 4, dtype=np.uint64)
    n = 0
    for k in range(n_entropy):
        words[n] = np.uint64(entropy[k])
        n += 1
    for key in (stream, block):
        v = np.uint64(key)
        while True:
            words[n] = v & _M32
            n += 1
            v >>= _U32
            if v == _U0:
                break
    pool = np.zeros(_POOL_SIZE, dtype=np.uint64)
    h = _INIT_A
    for i in range(_POOL_SIZE):
        pool[i], h = _hashmix(words[i] if i < n else _U0, h)
    for i_src in range(_POOL_SIZE):
        for i_dst in range(_POOL_SIZE):
            if i_src != i_dst:
                v, h = _hashmix(pool[i_src], h)
                pool[i_dst] = _mix(pool[i_dst], v)
    for i_src in range(_POOL_SIZE, n):
        for i_dst in range(_POOL_SIZE):
            v, h = _hashmix(words[i_src], h)
            pool[i_dst] = _mix(pool[i_dst], v)
    return pool


def _mulhi_typing(typingctx: object, a: object, b: object) -> object:
    """The high 64 bits of the 128-bit product of two uint64, by LLVM's i128 multiply (one
    ``mul`` on x86-64; a schoolbook product on 32-bit halves gives the same integer but cost
    2.8 ns a draw against 1.8 here)."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list) -> object:
        i128 = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        return builder.trunc(builder.lshr(product, ir.Constant(i128, 64)), ir.IntType(64))

    return sig, codegen


_mulhi: Any = intrinsic(_mulhi_typing)
"""``_mulhi(a, b)`` in compiled code (an intrinsic: typed by :func:`_mulhi_typing`)."""


@numba.njit(cache=True, inline="always")
def _step(
    hi: np.uint64, lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64
) -> tuple[np.uint64, np.uint64]:
    """One step of PCG's 128-bit LCG: ``state * multiplier + inc`` modulo 2^128."""
    new_hi = _mulhi(lo, _PCG_MUL_LO) + lo * _PCG_MUL_HI + hi * _PCG_MUL_LO
    new_lo = lo * _PCG_MUL_LO
    out_lo = new_lo + inc_lo
    carry = _U1 if out_lo < new_lo else _U0
    return new_hi + inc_hi + carry, out_lo


@numba.njit(cache=True)
def _pcg_seed(pool: np.ndarray, state: np.ndarray) -> None:
    """``PCG64(seed_sequence)``: ``generate_state(4, uint64)`` from the pool, then
    ``pcg_setseq_128_srandom_r``; ``state`` gets (hi, lo, inc hi, inc lo)."""
    h = _INIT_B
    w = np.empty(8, dtype=np.uint64)
    for i in range(8):
        v = (pool[i % _POOL_SIZE] ^ h) & _M32
        h = (h * _MULT_B) & _M32
        v = (v * h) & _M32
        v ^= v >> _XSHIFT
        w[i] = v
    # generate_state views the 32-bit words little-endian as 64-bit ones
    s_hi = w[0] | (w[1] << _U32)
    s_lo = w[2] | (w[3] << _U32)
    i_hi = w[4] | (w[5] << _U32)
    i_lo = w[6] | (w[7] << _U32)
    # inc = (initseq << 1) | 1
    inc_hi = (i_hi << _U1) | (i_lo >> _U63)
    inc_lo = (i_lo << _U1) | _U1
    hi, lo = _step(_U0, _U0, inc_hi, inc_lo)
    lo2 = lo + s_lo
    carry = _U1 if lo2 < lo else _U0
    hi, lo = _step(hi + s_hi + carry, lo2, inc_hi, inc_lo)
    state[0] = hi
    state[1] = lo
    state[2] = inc_hi
    state[3] = inc_lo


@numba.njit(cache=True, inline="always")
def _output(hi: np.uint64, lo: np.uint64) -> np.uint64:
    """PCG64's XSL-RR output of a (stepped) state: the halves' xor, rotated by the top 6 bits."""
    v = hi ^ lo
    rot = hi >> _U58
    return (v >> rot) | (v << ((_U64 - rot) & _U63))


@numba.njit(cache=True, inline="always")
def _next64(state: np.ndarray) -> np.uint64:
    """PCG64's next 64 bits (numpy's ``pcg64_next64``): step, then the output of the new
    state."""
    hi, lo = _step(state[0], state[1], state[2], state[3])
    state[0] = hi
    state[1] = lo
    return _output(hi, lo)


@numba.njit(cache=True, inline="always")
def _next_double(state: np.ndarray) -> float:
    """PCG64's next double in [0, 1): the top 53 bits of the next 64."""
    return float(_next64(state) >> _U11) * _TO_DOUBLE


@numba.njit(cache=True, inline="always")
def _layer(r: np.uint64) -> tuple[np.uint64, np.uint64, float]:
    """The ziggurat's reading of one 64-bit draw: its layer, its 52-bit magnitude and the
    candidate value (sign applied)."""
    idx = r & _BYTE
    r >>= _U8
    rabs = (r >> _U1) & _MANTISSA
    x = float(rabs) * _WI[idx]
    if r & _U1:
        x = -x
    return idx, rabs, x


@numba.njit(cache=True)
def _standard_normal(state: np.ndarray) -> float:
    """numpy's ``random_standard_normal``: the 256-layer ziggurat on 64-bit draws."""
    while True:
        idx, rabs, x = _layer(_next64(state))
        if rabs < _KI[idx]:
            return x  # 99.3 % of the draws
        done, x = _rejected(idx, rabs, x, state)
        if done:
            return x


@numba.njit(cache=True)
def _rejected(
    idx: np.uint64, rabs: np.uint64, x: float, state: np.ndarray
) -> tuple[bool, float]:
    """The rest of one round of the ziggurat when the draw fell outside its layer's box:
    the tail (layer 0) or the wedge test; (whether a value came out, the value)."""
    if idx == 0:
        while True:
            # the tail beyond r, by 1 - U as numpy does (no log(0))
            xx = -_NOR_INV_R * np.log1p(-_next_double(state))
            yy = -np.log1p(-_next_double(state))
            if yy + yy > xx * xx:
                if (rabs >> _U8) & _U1:
                    return True, -(_NOR_R + xx)
                return True, _NOR_R + xx
    if (_FI[idx - 1] - _FI[idx]) * _next_double(state) + _FI[idx] < np.exp(-0.5 * x * x):
        return True, x
    return False, x


@numba.njit(cache=True)
def fill_blocks(
    robots: np.ndarray, entropy: np.ndarray, n_entropy: np.ndarray, stream: int, block: int,
    out: np.ndarray, scale: float, offset: float, lo: float, hi: float, transform: bool,
) -> None:  # fmt: skip
    """For each robot ``i`` of ``robots``: ``out[i]`` (C order) gets its block of standard
    normals (``entropy[i, :n_entropy[i]]`` its seed's words, :func:`entropy_words`); with
    ``transform``, each ``z`` becomes ``clip(z * scale + offset, lo, hi)`` in that order of
    operations (as numpy's in-place ``*=``, ``+=`` and ``clip``)."""
    state = np.empty(4, dtype=np.uint64)
    for i in robots:
        _pcg_seed(_pool(entropy[i], n_entropy[i], stream, block), state)
        flat = out[i].reshape(-1)
        # :func:`_standard_normal` with its common case inline and the state in registers
        # (through the array, the stores to ``flat`` would force a reload every draw)
        s_hi, s_lo, inc_hi, inc_lo = state[0], state[1], state[2], state[3]
        for k in range(flat.size):
            s_hi, s_lo = _step(s_hi, s_lo, inc_hi, inc_lo)
            idx, rabs, z = _layer(_output(s_hi, s_lo))
            if not rabs < _KI[idx]:
                state[0] = s_hi
                state[1] = s_lo
                done, z = _rejected(idx, rabs, z, state)
                if not done:
                    z = _standard_normal(state)
                s_hi, s_lo = state[0], state[1]
            if transform:
                z = z * scale
                z = z + offset
                z = min(max(z, lo), hi)
            flat[k] = z
