"""The learning stages from Python: typed results, progress, Ctrl-C, and a robot written in
Python running the same loop as the built-in simulator."""

import os
import signal
import threading

import numpy as np
import pytest

import dreamitate
from dreamitate import DreamitateError, Robot, SimEnv, SimEnvRobot


@pytest.fixture(scope="session")
def scene(tmp_path_factory):
    """A background episode and its bank (Block-on-Block, seed 0)."""
    root = tmp_path_factory.mktemp("scene")
    bg = dreamitate.record_background("block-on-block", root / "background", seed=0)
    bank = dreamitate.ObjectBank.build(bg.episode, root / "bank", clicks=bg.clicks)
    return bg, bank


def listing(d):
    return sorted(os.listdir(d))


def test_train_detector_runs_the_pipelines_rounds(scene, demo_dir, tmp_path):
    """The command line's detector stages at a tiny budget: too few steps for a confident
    detector (so no clutter is cut and re-dreaming finds nothing to crop), but every round
    runs, in order, and each figure has the value the budget and the inputs give."""
    bg, bank = scene
    calls = []
    out = tmp_path / "det"
    t = dreamitate.train_detector(
        demo_dir, bg.episode, bank, out, steps=6, seed=1, redream_rounds=1,
        redream_steps=2, progress=lambda *c: calls.append(c),
    )
    # 6 steps split as `quickstart --detector-steps` splits them: a third on the bank alone.
    assert [(r.name, r.steps, r.planned_steps, r.cut_short) for r in t.rounds] == [
        ("detector-bank", 2, 2, False),
        ("detector", 4, 4, False),
    ]
    for r in t.rounds:
        assert np.isfinite(r.first_loss) and np.isfinite(r.last_loss) and r.seconds > 0
        assert dreamitate.Detector.load(r.path, finished_only=True).labels == t.labels
    assert t.labels == ["blue_cube", "red_cube"]
    # Progress per step of each round, the stages in the pipeline's order.
    order = ["detector-bank", "clutter", "detector", "redream"]
    stages = [c[0] for c in calls]
    assert stages == sorted(stages, key=order.index)
    assert set(stages) >= {"detector-bank", "detector"}
    assert [c[1:] for c in calls if c[0] == "detector-bank"] == [(1, 2), (2, 2)]
    assert [c[1:] for c in calls if c[0] == "detector"] == [(k, 4) for k in range(1, 5)]
    # The clutter stage reads every other demonstration frame of view 0; the second round
    # dreams over the empty scene and each painted-out frame.
    demo = dreamitate.Episode.open(demo_dir)
    assert t.clutter_frames + t.skipped_frames == (demo.num_frames + 1) // 2
    assert t.clutter_crops >= t.holder_crops >= 0
    assert t.rounds[1].backgrounds == 1 + t.scenes
    # Re-dreaming ran on the second round's detector, over every frame of view 0.
    assert t.redream is not None and t.redream.rounds == 1
    assert t.redream.frames == demo.num_frames
    assert sorted(t.redream.confident_frames_after) == t.labels
    assert t.path == t.redream.path == out / "redream" / "model"
    # One folder per stage, each complete.
    assert listing(out) == ["clutter", "detector", "detector-bank", "redream"]
    assert all(os.path.exists(out / d / "stage.json") for d in listing(out))
    # The model folder is the detector the figures were measured on: it finds each object
    # confidently (score >= 0.5, the loop's threshold) in as many frames as re-dreaming counted.
    det = dreamitate.Detector.load(t.path, finished_only=True)
    confident = dict.fromkeys(t.labels, 0)
    for i in range(demo.num_frames):
        found = det(demo.frame(i)["rgb"])
        assert sorted(d.label for d in found) == t.labels
        assert all(d.mask.shape == (120, 160) for d in found)
        for d in found:
            confident[d.label] += d.score >= 0.5
    assert confident == t.redream.confident_frames_after


def test_a_callback_raising_keyboard_interrupt_stops_training_without_output(
    scene, demo_dir, tmp_path
):
    bg, bank = scene
    seen = []

    def stop_at_3(stage, done, total):
        seen.append(done)
        if done == 3:
            raise KeyboardInterrupt

    before = listing(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        dreamitate.train_detector(
            demo_dir, bg.episode, bank, tmp_path / "det", steps=1_500, progress=stop_at_3
        )
    # Stopped at the next step: the callback is not called after it raised.
    assert seen == [1, 2, 3]
    # No model folder, staging folder or lock file is left.
    assert listing(tmp_path) == before


def test_ctrl_c_stops_a_training_cleanly(scene, demo_dir, tmp_path):
    """A real SIGINT (what Ctrl-C sends) while the work runs on Rust threads."""
    bg, bank = scene
    steps = []
    at_signal = []
    timers = []

    def interrupt():
        at_signal.append(len(steps))
        os.kill(os.getpid(), signal.SIGINT)

    def report(stage, done, total):
        steps.append(done)
        if done == 1:
            # From another thread while the training runs, as a terminal's Ctrl-C arrives.
            timers.append(threading.Timer(0.2, interrupt))
            timers[0].start()

    # Python's Ctrl-C handler, as an interactive session has it: a process started in the
    # background by a non-interactive shell (as CI runners do) inherits SIGINT ignored, and
    # Python then installs no handler, so the signal would never reach the work.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            # Far more steps than the signal needs, but bounded: a stop that is missed fails
            # the test in minutes instead of hanging it.
            dreamitate.train_detector(
                demo_dir, bg.episode, bank, tmp_path / "det", steps=3_000, progress=report
            )
    finally:
        signal.signal(signal.SIGINT, previous)
        for t in timers:
            t.cancel()
    # It ran, then stopped within two steps of the signal (the step under way, and the
    # report of it sent before the stop flag was seen).
    assert at_signal and at_signal[0] > 0
    assert len(steps) - at_signal[0] <= 2, (at_signal, len(steps))
    assert listing(tmp_path) == []


def test_train_detector_errors(scene, demo_dir, tmp_path):
    bg, bank = scene
    with pytest.raises(FileNotFoundError, match="object bank .*no-bank does not exist"):
        dreamitate.train_detector(demo_dir, bg.episode, tmp_path / "no-bank", tmp_path / "d")
    with pytest.raises(FileNotFoundError, match="demonstration"):
        dreamitate.train_detector(tmp_path / "no-demo", bg.episode, bank, tmp_path / "d")
    with pytest.raises(ValueError, match="steps"):
        dreamitate.train_detector(demo_dir, bg.episode, bank, tmp_path / "d", steps=1)
    with pytest.raises(ValueError, match="max_minutes"):
        dreamitate.train_detector(demo_dir, bg.episode, bank, tmp_path / "d", max_minutes=0)
    with pytest.raises(ValueError):
        dreamitate.train_detector(demo_dir, bg.episode, bank, tmp_path / "d", task="no-such")
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError):
        dreamitate.train_detector(demo_dir, bg.episode, bank, tmp_path / "taken", steps=2)
    # A folder that is no bank fails in the work, by name, and leaves nothing.
    with pytest.raises(DreamitateError, match="bank"):
        dreamitate.train_detector(demo_dir, bg.episode, tmp_path / "taken", tmp_path / "d")
    assert listing(tmp_path) == ["taken"]


def test_train_embedding_stops_on_keyboard_interrupt(demo_dir, tmp_path):
    """On tubes from an untrained network (seed 0 finds boxes along the demonstration): what
    matters here is the stop, not the tubes' quality."""
    det = dreamitate.Detector.untrained(["blue_cube", "red_cube"], 160, 120, seed=0)

    def stop_at_2(stage, done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        dreamitate.train_embedding(
            demo_dir, det, tmp_path / "emb", steps=50, progress=stop_at_2
        )
    assert listing(tmp_path) == []


def test_simenv_robot_satisfies_the_protocol(demo_dir):
    env = SimEnv.like_demonstration(demo_dir)
    robot = SimEnvRobot(env)
    assert isinstance(robot, Robot)
    robot.reset(7)
    cam = robot.read_camera()
    assert cam["rgb"].shape == (120, 160, 3) and cam["intrinsics"].shape == (3, 3)
    state = robot.read_state()
    assert state["holding"] and len(state["ee_position"]) == 3
    assert robot.verdict() is None


def test_a_python_robot_runs_the_same_loop_as_the_simulator(demo_dir, tmp_path):
    """learn and evaluate on SimEnvRobot (the simulator driven from Python, one rollout after
    another) against the built-in simulated robot (rollouts on Rust threads), same seed: the
    same costs bit for bit and the same successes. (The camera pose crosses over as a 4x4
    matrix and is turned back into a quaternion, exact only to rounding in general; for this
    camera it comes back exactly, so no tolerance is needed.)"""
    kw = dict(perception="blob", iterations=2, samples=3, seed=0)
    calls = []
    built_in = dreamitate.learn(
        "block-on-block", demo_dir, tmp_path / "sim", progress=lambda *c: calls.append(c), **kw
    )
    assert calls == [("learn", 1, 2), ("learn", 2, 2)]
    env = SimEnv.like_demonstration(demo_dir)
    arm = SimEnvRobot(env)
    mine = dreamitate.learn("block-on-block", demo_dir, tmp_path / "py", robot=arm, **kw)
    # The Python robot really ran every step of every rollout (+ the setup's probe).
    horizon_steps = built_in.horizon - 1
    assert arm.actions_applied == 2 * 3 * horizon_steps
    assert mine.state_dim == built_in.state_dim and mine.horizon == built_in.horizon
    np.testing.assert_array_equal(mine.mean_cost, built_in.mean_cost)
    assert [i.successes for i in mine.iterations] == [i.successes for i in built_in.iterations]
    assert os.path.exists(os.path.join(mine.path, "controller.json"))

    a = dreamitate.evaluate(built_in, starts=3)
    b = dreamitate.evaluate(mine.path, starts=3, robot=lambda: SimEnvRobot(
        SimEnv.like_demonstration(demo_dir)))
    assert a.starts == b.starts == 3
    assert [r.start for r in a.rollouts] == [r.start for r in b.rollouts]
    assert [r.success for r in a.rollouts] == [r.success for r in b.rollouts]
    assert a.success_rate == a.successes / 3
    assert os.path.exists(os.path.join(built_in.path, "evaluation.json"))


def test_a_robot_that_raises_stops_learning_with_its_exception(demo_dir, tmp_path):
    class Broken(SimEnvRobot):
        def apply_action(self, action):
            if self.actions_applied == 5:
                raise RuntimeError("arm fault")
            return super().apply_action(action)

    arm = Broken(SimEnv.like_demonstration(demo_dir))
    with pytest.raises(RuntimeError, match="arm fault"):
        dreamitate.learn(
            "block-on-block", demo_dir, tmp_path / "run", perception="blob",
            iterations=2, samples=3, robot=arm,
        )
    assert arm.actions_applied == 5
    assert listing(tmp_path) == []


def test_keyboard_interrupt_stops_learning_before_the_next_rollout(demo_dir, tmp_path):
    def stop(stage, done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        dreamitate.learn(
            "block-on-block", demo_dir, tmp_path / "run", perception="blob",
            iterations=50, samples=3, progress=stop,
        )
    assert listing(tmp_path) == []


def test_learn_errors(demo_dir, tmp_path):
    with pytest.raises(FileNotFoundError):
        dreamitate.learn("block-on-block", tmp_path / "none", tmp_path / "r")
    with pytest.raises(ValueError, match="detector"):
        dreamitate.learn("block-on-block", demo_dir, tmp_path / "r")
    with pytest.raises(ValueError, match="perception"):
        dreamitate.learn("block-on-block", demo_dir, tmp_path / "r", perception="magic")
    with pytest.raises(ValueError):
        dreamitate.learn("no-such-task", demo_dir, tmp_path / "r")
    with pytest.raises(TypeError, match="Robot"):
        dreamitate.learn("block-on-block", demo_dir, tmp_path / "r", perception="blob", robot=3)
    with pytest.raises(FileNotFoundError):
        dreamitate.evaluate(tmp_path / "no-run")
    with pytest.raises(DreamitateError, match="not a learning run"):
        dreamitate.evaluate(demo_dir)
