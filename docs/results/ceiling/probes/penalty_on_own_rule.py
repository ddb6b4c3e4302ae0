"""Probe: penalties credited only to the rule that earned them (R(s_t,a_t) literally)."""
import asyncio, sys, statistics, argparse
from concurrent.futures import ProcessPoolExecutor
import msgspec, numpy as np
from khepera_rt import experiment
from khepera_rt.config import Config
from khepera_rt.runtime import build_fast_loop
from khepera_rt.learn import agent as am

async def go(spec, mode):
    config = msgspec.convert(spec.config, Config)
    loop, fw = await build_fast_loop(config)
    agent = loop.agent
    ps = agent._ps
    orig = ps.credit
    if mode == "immediate":
        def credit(r):
            if r < 0:
                if agent._prev_state >= 0:
                    ps._w[agent._prev_state, agent._prev_action] += r
            else:
                orig(r)
        ps.credit = credit
    blocks = []; last = [0]; cells=set(); cellc=[]
    robot = fw.robot
    def on_step(step):
        cells.add((int(robot.x//40), int(robot.y//40)))
        if step % 1000 == 0:
            blocks.append(loop.goals - last[0]); last[0] = loop.goals; cellc.append(len(cells)); cells.clear()
    loop.on_step = on_step
    await loop.run(steps=spec.steps)
    await loop.shutdown("done")
    return loop.goals, loop.total_reward, blocks, cellc, agent.probabilities(81), agent.probabilities(0)

def run(args):
    return asyncio.run(go(*args))

if __name__ == "__main__":
    ap = argparse.ArgumentParser(); ap.add_argument("--arena"); ap.add_argument("--mode", default="immediate"); ap.add_argument("--runs", type=int, default=20); ap.add_argument("--set", action="append", default=[]); ap.add_argument("--method", default="profit_sharing"); ap.add_argument("--steps", type=int, default=5000)
    a = ap.parse_args()
    p = argparse.ArgumentParser(); experiment.add_arguments(p)
    argv = ["--runs", str(a.runs), "--steps", str(a.steps), "--methods", a.method] + (["--arena", a.arena] if a.arena else [])
    for s in a.set: argv += ["--set", s]
    specs = experiment.make_specs(experiment.build_spec(p.parse_args(argv)))
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(run, [(s, a.mode) for s in specs]))
    g = [r[0] for r in rows]; t = [r[1] for r in rows]
    print(a.arena, a.mode, a.method, a.set, "goals", g, "mean", statistics.mean(g), "total", round(statistics.mean(t),1), "blocks", np.round(np.mean([r[2] for r in rows],0),2), "cells", np.round(np.mean([r[3] for r in rows],0),1), "P81", np.round(np.mean([r[4] for r in rows],0),2), "P0", np.round(np.mean([r[5] for r in rows],0),2))
