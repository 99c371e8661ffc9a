"""Environment steps per second: dreamitate's Gymnasium environment against PyBullet's KUKA
environments, in one process on this machine.

Each configuration steps its environment with seeded random actions for --steps steps per run
(resetting where an episode ends, resets included in the time), after one warm-up run, and
prints steps per second as median, min and max over --runs runs, then the ratios. The runs
of the configurations are interleaved, so a changing machine load affects them alike.

What a step is differs, so both the environments' own step and a step of equal simulated
time are measured:
- dreamitate: one control step of the paper (0.5 s simulated, 120 physics steps at 240 Hz),
  then an RGB-D render of the default camera (rapier3d physics, software rasteriser).
- PyBullet `KukaGymEnv` (state observation, no camera) and `KukaCamGymEnv` (341x256 RGBA
  camera observation, TinyRenderer): by default one physics step of 1/240 s per step; with
  `actionRepeat=120` one step covers the same 0.5 s as dreamitate's.

Optional and never needed by tests or CI: a virtual environment with the dreamitate wheel
(python/test.sh builds it into target/python-wheels), gymnasium, `pybullet` and `gym==0.26.2`
(PyBullet's environments import the old gym), then
`python bench/reference/pybullet_kuka_env.py [--steps N] [--runs R]`.
"""

import argparse
import importlib.util
import os
import statistics
import sys
import time
import types

import numpy as np


def kuka_classes():
    """PyBullet's KUKA environments, imported without `pybullet_envs/__init__.py` (which
    registers every environment with an API that gym 0.26 no longer has)."""
    spec = importlib.util.find_spec("pybullet_envs")
    pkg = types.ModuleType("pybullet_envs")
    pkg.__path__ = list(spec.submodule_search_locations)
    sys.modules["pybullet_envs"] = pkg
    import pybullet
    from pybullet_envs.bullet.kukaCamGymEnv import KukaCamGymEnv
    from pybullet_envs.bullet.kukaGymEnv import KukaGymEnv

    # Every instance talks to PyBullet's default client, so the first one to be collected
    # disconnects it and the others' `__del__` would print "Not connected" tracebacks.
    def disconnect_once(_env):
        if pybullet.isConnected():
            pybullet.disconnect()

    KukaGymEnv.__del__ = disconnect_once
    KukaCamGymEnv.__del__ = disconnect_once
    return KukaGymEnv, KukaCamGymEnv


def timed_run(env, steps, rng):
    """Seconds that `steps` steps of the made environment `env` take (resets included)."""
    _, reset, step, sample = env
    reset()
    t = time.perf_counter()
    for _ in range(steps):
        if step(sample(rng)):
            reset()
    return time.perf_counter() - t


def rates(configs, steps_of, runs):
    """Steps per second of every configuration: {name: (median, min, max)}.

    The runs are interleaved (run r of every configuration before run r + 1 of any), so that
    a load that changes while the script runs affects every configuration alike; the first
    round warms up and is not counted."""
    envs = {name: make() for name, make in configs}
    rngs = {name: np.random.default_rng(0) for name, _ in configs}
    out = {name: [] for name, _ in configs}
    for r in range(runs + 1):
        for name, _ in configs:
            dt = timed_run(envs[name], steps_of(name), rngs[name])
            if r > 0:
                out[name].append(steps_of(name) / dt)
        if r > 0:
            print(f"round {r} of {runs} done", flush=True)
    return {name: (statistics.median(v), min(v), max(v)) for name, v in out.items()}


def dreamitate_env(width, height):
    from dreamitate.gym import DreamitateEnv

    def make():
        env = DreamitateEnv("block-on-block", width=width, height=height)
        lim = env.action_space.high

        def step(a):
            _, _, terminated, truncated, _ = env.step(a)
            return terminated or truncated

        return env, lambda: env.reset(seed=0), step, lambda g: g.uniform(-lim, lim)

    return make


def dreamitate_vec(n, width, height):
    from dreamitate.gym import DreamitateVectorEnv

    def make():
        env = DreamitateVectorEnv("block-on-block", n, width, height)
        lim = env.single_action_space.high

        def step(a):
            env.step(a)  # next-step autoreset: never reset by hand
            return False

        return env, lambda: env.reset(seed=0), step, lambda g: g.uniform(-lim, lim, (n, 4))

    return make


def kuka(cls, repeat):
    def make():
        kwargs = {"renders": False, "isDiscrete": False, "actionRepeat": repeat}
        if cls.__name__ == "KukaGymEnv":
            kwargs["maxSteps"] = 10**9
        env = cls(**kwargs)
        dim = env.action_space.shape[0]

        def step(a):
            return env.step(a)[2]

        return env, env.reset, step, lambda g: g.uniform(-1, 1, dim)

    return make


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="steps per run")
    parser.add_argument("--runs", type=int, default=5, help="measured runs")
    args = parser.parse_args()

    kuka_env, kuka_cam = kuka_classes()
    configs = [
        ("dreamitate BlockOnBlock 160x120 RGB-D, 0.5 s/step", dreamitate_env(160, 120)),
        ("dreamitate BlockOnBlock 341x256 RGB-D, 0.5 s/step", dreamitate_env(341, 256)),
        (f"dreamitate vector x{os.cpu_count()} 160x120, 0.5 s/step (env steps)",
         dreamitate_vec(os.cpu_count(), 160, 120)),
        ("pybullet KukaGymEnv state, 1/240 s/step", kuka(kuka_env, 1)),
        ("pybullet KukaGymEnv state, actionRepeat 120 = 0.5 s/step", kuka(kuka_env, 120)),
        ("pybullet KukaCamGymEnv 341x256 RGBA, 1/240 s/step", kuka(kuka_cam, 1)),
        ("pybullet KukaCamGymEnv 341x256 RGBA, actionRepeat 120 = 0.5 s/step",
         kuka(kuka_cam, 120)),
    ]
    cpus = os.cpu_count()

    def steps_of(name):
        # A vector step advances every sub-environment: as many vector steps as make the
        # same number of environment steps.
        return max(1, args.steps // cpus) if "vector" in name else args.steps

    results = {}
    for name, (med, lo, hi) in rates(configs, steps_of, args.runs).items():
        if "vector" in name:
            med, lo, hi = (v * cpus for v in (med, lo, hi))
        results[name] = med
        print(f"{name}: {med:.1f} steps/s (min {lo:.1f}, max {hi:.1f})", flush=True)
    names = list(results)
    print("ratios (dreamitate / pybullet, medians):")
    for ours, theirs in [(0, 4), (1, 6), (0, 3), (1, 5), (2, 4)]:
        print(f"  {names[ours]} / {names[theirs]}: {results[names[ours]] / results[names[theirs]]:.2f}")


if __name__ == "__main__":
    main()
