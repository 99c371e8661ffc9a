"""Reference for `dreamitate bench render`: PyBullet's TinyRenderer on the same standard scene.

Builds the scene of `crates/sim/src/bench.rs` (table, five 5 cm cubes, a bowl of 13 boxes, a
7-link arm of a box and capsules with a box gripper), renders RGB, depth and segmentation from
the same default view (eye (0.8, 0, 0.6), looking at the table centre, 30 degree vertical field
of view, as `views::default_view` has for 4:3 images) with the software TinyRenderer, and
prints frames per second as median, min and max of several runs after a warm-up, like the Rust
benchmark. TinyRenderer is single-threaded, so this is a one-core figure.

Optional and never needed by tests or CI: `pip install pybullet`, then
`python3 bench/reference/pybullet_render.py [--frames N] [--runs R]`.

With `--serve` it measures on request instead, which is how `dreamitate bench render` runs it
in the same run as its own figures, alternating with them: it reads lines `WIDTH HEIGHT FRAMES`
on standard input and answers each with one line, the frames per second of one run of FRAMES
frames at that size (after one warm-up frame when the size is new).
"""

import argparse
import math
import statistics
import sys
import time

import pybullet as p


def box(half, pos, colour, yaw=0.0):
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=colour + [1.0])
    orn = p.getQuaternionFromEuler([0.0, 0.0, yaw])
    return p.createMultiBody(0, shape, visual, pos, orn)


def capsule(a, b, radius, colour):
    d = [b[i] - a[i] for i in range(3)]
    length = math.sqrt(sum(v * v for v in d))
    mid = [(a[i] + b[i]) / 2 for i in range(3)]
    # PyBullet capsules lie along local z: turn z onto the segment direction.
    axis = [-d[1], d[0], 0.0]
    n = math.sqrt(axis[0] ** 2 + axis[1] ** 2)
    angle = math.acos(max(-1.0, min(1.0, d[2] / length)))
    orn = [0.0, 0.0, 0.0, 1.0] if n < 1e-9 else p.getQuaternionFromAxisAngle(
        [axis[0] / n, axis[1] / n, 0.0], angle)
    shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=radius, height=length)
    visual = p.createVisualShape(p.GEOM_CAPSULE, radius=radius, length=length,
                                 rgbaColor=colour + [1.0])
    return p.createMultiBody(0, shape, visual, mid, orn)


def build_scene():
    box([0.6, 0.45, 0.025], [0.0, 0.0, -0.025], [0.45, 0.32, 0.2])
    cubes = [([0.1, -0.15, 0.025], 0.3, [0.8, 0.1, 0.1]),
             ([0.2, 0.1, 0.025], -0.5, [0.1, 0.2, 0.8]),
             ([-0.1, 0.2, 0.025], 0.9, [0.1, 0.7, 0.2]),
             ([0.0, -0.3, 0.025], 0.0, [0.9, 0.8, 0.1]),
             ([0.1, -0.15, 0.075], 0.7, [0.7, 0.2, 0.7])]
    for pos, yaw, colour in cubes:
        box([0.025] * 3, pos, colour, yaw)
    bowl = [0.15, 0.25]
    orange = [0.9, 0.5, 0.1]
    box([0.05, 0.05, 0.005], [bowl[0], bowl[1], 0.005], orange)
    for k in range(12):
        a = k * 2 * math.pi / 12
        box([0.005, 0.018, 0.03],
            [bowl[0] + 0.065 * math.cos(a), bowl[1] + 0.065 * math.sin(a), 0.03], orange, a)
    box([0.08, 0.08, 0.08], [-0.5, 0.0, 0.08], [0.3, 0.3, 0.32])
    joints = [[-0.5, 0.0, 0.16], [-0.5, 0.0, 0.36], [-0.42, 0.02, 0.55], [-0.28, 0.04, 0.63],
              [-0.12, 0.05, 0.58], [0.0, 0.05, 0.45], [0.03, 0.05, 0.3]]
    for a, b in zip(joints, joints[1:]):
        capsule(a, b, 0.05, [0.7, 0.7, 0.72])
    box([0.02, 0.06, 0.015], [0.03, 0.05, 0.24], [0.2, 0.2, 0.2])
    for side in (-1.0, 1.0):
        box([0.01, 0.006, 0.03], [0.03, 0.05 + side * 0.045, 0.195], [0.2, 0.2, 0.2])


VIEW_EYE = [0.8, 0.0, 0.6]


def serve(view):
    """Answers `WIDTH HEIGHT FRAMES` lines with the frames per second of one run."""
    warm = set()
    for line in sys.stdin:
        fields = line.split()
        if not fields:
            continue
        w, h, frames = (int(v) for v in fields)
        proj = p.computeProjectionMatrixFOV(30.0, w / h, 0.01, 10.0)
        if (w, h) not in warm:
            p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER)
            warm.add((w, h))
        t = time.perf_counter()
        for _ in range(frames):
            p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER)
        print(f"{frames / (time.perf_counter() - t):.6f}", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="frames per run")
    parser.add_argument("--runs", type=int, default=7, help="measured runs")
    parser.add_argument("--serve", action="store_true",
                        help="measure runs requested on standard input (see above)")
    args = parser.parse_args()

    p.connect(p.DIRECT)
    build_scene()
    view = p.computeViewMatrix(VIEW_EYE, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    if args.serve:
        serve(view)
        p.disconnect()
        return
    for w, h in [(160, 120), (320, 240), (640, 480)]:
        # 640x480 takes a quarter of the frames per run, as `bench render` does.
        frames = max(2, args.frames // 4) if w * h > 320 * 240 else args.frames
        proj = p.computeProjectionMatrixFOV(30.0, w / h, 0.01, 10.0)

        def render():
            return p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER)

        render()
        rates = []
        for _ in range(args.runs):
            t = time.perf_counter()
            for _ in range(frames):
                render()
            rates.append(frames / (time.perf_counter() - t))
        print(f"pybullet TinyRenderer {w}x{h}, 1 core: median {statistics.median(rates):.1f} "
              f"min {min(rates):.1f} max {max(rates):.1f} fps over {args.runs} runs "
              f"of {frames} frames")
    p.disconnect()


if __name__ == "__main__":
    main()
