"""Probe: decay the PS trace only when the state changes (diagnostic monkeypatch)."""
import asyncio, sys, statistics, argparse
from concurrent.futures import ProcessPoolExecutor
import msgspec, numpy as np
from khepera_rt import experiment
from khepera_rt.config import Config
from khepera_rt.runtime import build_fast_loop
from khepera_rt.learn import profit_sharing as psm

_RB = 1e-100
def mark_state(self, state, action):
    last_state = self._last_rule // self.n_actions if self._last_rule >= 0 else -1
    self._last_rule = state * self.n_actions + action
    if state != last_state:
        scale = self._scale * self.decay
        if scale < _RB:
            self._e[: self._n] *= scale; scale = 1.0
        self._scale = scale
    if self.replacing:
        self._e[state, action] = 1.0 / self._scale
    else:
        self._e[state, action] += 1.0 / self._scale

async def go(spec, mode):
    if mode == "state":
        psm.OnlineProfitSharing.mark = mark_state
    config = msgspec.convert(spec.config, Config)
    loop, fw = await build_fast_loop(config)
    agent = loop.agent
    blocks = []
    last = [0]
    def on_step(step):
        if step % 1000 == 0:
            blocks.append(loop.goals - last[0]); last[0] = loop.goals
    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("done")
    return loop.goals, loop.total_reward, blocks, agent.n_parted

def run(args):
    return asyncio.run(go(*args))

if __name__ == "__main__":
    ap = argparse.ArgumentParser(); ap.add_argument("--arena"); ap.add_argument("--mode", default="state"); ap.add_argument("--runs", type=int, default=20); ap.add_argument("--set", action="append", default=[]); ap.add_argument("--method", default="profit_sharing"); ap.add_argument("--steps", type=int, default=5000)
    a = ap.parse_args()
    p = argparse.ArgumentParser(); experiment.add_arguments(p)
    argv = ["--runs", str(a.runs), "--steps", str(a.steps), "--methods", a.method] + (["--arena", a.arena] if a.arena else [])
    for s in a.set: argv += ["--set", s]
    specs = experiment.make_specs(experiment.build_spec(p.parse_args(argv)))
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(run, [(s, a.mode) for s in specs]))
    g = [r[0] for r in rows]; t = [r[1] for r in rows]
    bl = np.mean([r[2] for r in rows], axis=0)
    print(a.arena, a.mode, a.method, a.set, "goals", g, "mean", statistics.mean(g), "total", round(statistics.mean(t),1), "blocks", np.round(bl,2), "parted", statistics.mean(r[3] for r in rows))
