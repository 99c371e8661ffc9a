"""The quickstart from Python: one simulated demonstration to a learned, evaluated controller.

Every stage is the Rust library's (the same code as the `dreamitate` command line); this
script only strings them together, with small budgets so that it finishes in a few minutes on
a laptop (the command line's `dreamitate quickstart` uses larger ones). Run it from a
checkout after `python/test.sh` (or `pip install ./python`):

    target/python-venv/bin/python python/examples/quickstart.py --out runs/py-quickstart

With matplotlib installed it also writes `reward.png`: the reward of Eq. 1 along the
demonstration itself, along a trial from another start, and the learner's cost per iteration.
Ctrl-C stops any stage cleanly (nothing half-written is left).
"""

import argparse
import shutil
import sys
import time
from pathlib import Path

import dreamitate


def bar(stage, done, total):
    """A one-line progress report, the `progress` callback every stage takes."""
    total_text = f"/{total}" if total else ""
    print(f"\r  {stage}: {done}{total_text}", end="", file=sys.stderr, flush=True)
    if total and done >= total:
        print(file=sys.stderr)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("runs/py-quickstart"))
    p.add_argument("--task", default="block-on-block", choices=dreamitate.TASKS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector-steps", type=int, default=400)
    p.add_argument("--embedding-steps", type=int, default=100)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--samples", type=int, default=10)
    p.add_argument("--starts", type=int, default=10, help="held-out starts to evaluate")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    a = p.parse_args()
    if a.out.exists():
        if not a.overwrite:
            sys.exit(f"{a.out} exists: pass --overwrite to replace it")
        shutil.rmtree(a.out)
    a.out.mkdir(parents=True)
    t0 = time.time()

    print("1. record the demonstration (3 views, camera-only, as a real camera gives it)")
    demo = dreamitate.record_demo(
        a.task, a.out / "demo", seed=a.seed, views=3, camera_only=True
    )
    print(f"   {demo.num_frames} frames of {demo.labels}")

    print("2. record the background: the empty scene and the objects apart")
    bg = dreamitate.record_background(a.task, a.out / "background", seed=a.seed)
    print(f"   clicks naming the objects: {bg.clicks}")

    print("3. cut the objects out into a bank (background subtraction, named by the clicks)")
    bank = dreamitate.ObjectBank.build(bg.episode, a.out / "bank", clicks=bg.clicks)
    print(f"   {bank.crops}; naming picture: {bank.naming_overlay}")

    print("4. dream a small COCO dataset to look at (training dreams its own on the fly)")
    data = dreamitate.dream(bank, bg.episode, a.out / "dreamed", count=16, seed=a.seed)
    print(f"   {data.images} images, {data.annotations} annotations: {data.annotations_file}")

    print(f"5. train the detector ({a.detector_steps} steps on dreamed images, in the "
          "pipeline's two rounds: the bank alone, then with the demonstration's clutter)")
    det_run = dreamitate.train_detector(
        demo, bg.episode, bank, a.out / "detector", steps=a.detector_steps, seed=a.seed,
        progress=bar,
    )
    for r in det_run.rounds:
        print(f"   {r.name}: {r.steps} steps, loss {r.first_loss:.3f} -> {r.last_loss:.3f} "
              f"in {r.seconds:.0f} s")
    print(f"   {det_run.clutter_crops} distractor crops from {det_run.clutter_frames} "
          "demonstration frames")
    detector = dreamitate.Detector.load(det_run.path)

    print(f"6. train the object embedding ({a.embedding_steps} steps)")
    emb = dreamitate.train_embedding(
        demo, detector, a.out / "embedding", steps=a.embedding_steps, seed=a.seed,
        progress=bar,
    )
    print(f"   time-order accuracy {emb.train_order_accuracy:.2f} (train), "
          f"{emb.heldout_order_accuracy} (held-out view)")

    print("7. the state φ and the reward of Eq. 1: the demonstration against itself and "
          "against a trial from another start")
    demo_phi = dreamitate.states(demo, detector)
    trial = dreamitate.record_demo(a.task, a.out / "trial", seed=a.seed + 1, camera_only=True)
    same = dreamitate.reward(demo_phi, demo_phi)
    other = dreamitate.reward(demo_phi, dreamitate.states(trial, detector))
    print(f"   φ: {demo_phi.phi.shape[1]} entries {[b[0] for b in demo_phi.blocks]}; "
          f"mean reward {same.mean:.5f} (itself) vs {other.mean:.5f} (other start)")

    print(f"8. learn with PILQR ({a.iterations} iterations x {a.samples} rollouts)")
    run = dreamitate.learn(
        a.task, demo, a.out / "run", detector=det_run.path, iterations=a.iterations,
        samples=a.samples, seed=a.seed, progress=bar,
    )
    for it in run.iterations:
        print(f"   iteration {it.iteration}: cost {it.mean_cost:.3f} ± {it.std_cost:.3f}, "
              f"success {it.successes}/{it.rollouts}")

    print(f"9. evaluate from {a.starts} held-out starts")
    ev = dreamitate.evaluate(run, starts=a.starts, progress=bar)
    print(f"   {ev.successes}/{ev.starts} succeeded ({100 * ev.success_rate:.0f} %)")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib is not installed: no reward.png)")
    else:
        fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5))
        left.plot(same.per_step, label="the demonstration itself")
        left.plot(other.per_step, label="a trial from another start")
        left.set(xlabel="control step", ylabel="reward (Eq. 1)", title="reward")
        left.legend()
        right.plot(range(len(run.mean_cost)), run.mean_cost, marker="o")
        right.set(xlabel="PILQR iteration", ylabel="mean cost", title="learning")
        fig.tight_layout()
        fig.savefig(a.out / "reward.png", dpi=100)
        print(f"wrote {a.out / 'reward.png'}")
    print(f"done in {time.time() - t0:.0f} s: {a.out}")


if __name__ == "__main__":
    main()
