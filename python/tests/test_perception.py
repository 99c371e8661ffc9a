"""The object bank, dreamed datasets, the state φ and the reward of Eq. 1 from Python."""

import json
import os

import numpy as np
import pytest

import dreamitate
from dreamitate import DreamitateError, Episode, ObjectBank


@pytest.fixture(scope="session")
def background(tmp_path_factory):
    """Block-on-Block's background episode (camera-only), seed 0: empty scene + 4 placements."""
    out = tmp_path_factory.mktemp("bg") / "background"
    return dreamitate.record_background("block-on-block", out, seed=0)


@pytest.fixture(scope="session")
def bank(background, tmp_path_factory):
    out = tmp_path_factory.mktemp("bank") / "bank"
    return ObjectBank.build(background.episode, out, clicks=background.clicks)


def test_background_and_clicks(background):
    ep = background.episode
    assert ep.num_frames == 5 and ep.labels == ["blue_cube", "red_cube"]
    # Camera-only: no instance images a stage could reach for.
    assert ep.frame(1)["instance"] is None
    assert sorted(background.clicks) == ep.labels
    w, h = ep.image_size()
    for x, y in background.clicks.values():
        assert 0 <= x < w and 0 <= y < h


def test_bank_build_names_each_object_once_per_placement(bank, background):
    assert bank.labels == ["blue_cube", "red_cube"]
    assert bank.crops == {"blue_cube": 4, "red_cube": 4} and bank.distractors == 0
    assert bank.naming_overlay is not None and os.path.exists(bank.naming_overlay)
    back = ObjectBank.load(bank.path)
    assert back.labels == bank.labels and back.crops == bank.crops


def test_bank_errors(background, tmp_path):
    with pytest.raises(FileNotFoundError) as e:
        ObjectBank.build(tmp_path / "nowhere", tmp_path / "b", labels=["a"])
    assert e.value.filename == str(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError):
        ObjectBank.load(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="clicks"):
        ObjectBank.build(background.episode, tmp_path / "b")
    with pytest.raises(ValueError, match="not both"):
        ObjectBank.build(background.episode, tmp_path / "b", labels=["a"], clicks={"a": (1, 1)})
    # A click on the empty table names nothing: the Rust side refuses, with its reason.
    with pytest.raises(DreamitateError):
        ObjectBank.build(background.episode, tmp_path / "b", clicks={"blue_cube": (0, 0)})
    assert not (tmp_path / "b").exists()
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError):
        ObjectBank.build(background.episode, tmp_path / "taken", clicks=background.clicks)


def test_dream_writes_a_coco_dataset_deterministically(bank, background, tmp_path):
    calls = []
    a = dreamitate.dream(
        bank, background.episode, tmp_path / "a", count=6, seed=3,
        progress=lambda *c: calls.append(c),
    )
    assert (a.images, a.width, a.height) == (6, 160, 120)
    assert a.labels == ["blue_cube", "red_cube"]
    coco = json.loads(open(a.annotations_file).read())
    assert len(coco["images"]) == 6
    assert len(coco["annotations"]) == a.annotations > 0
    assert [c["name"] for c in coco["categories"]] == a.labels
    assert calls and calls[-1] == ("dream", 6, 6)
    b = dreamitate.dream(bank.path, [background.episode.path], tmp_path / "b", count=6, seed=3)
    assert open(b.annotations_file).read() == open(a.annotations_file).read()
    with pytest.raises(FileNotFoundError):
        dreamitate.dream(bank, tmp_path / "no-bg", tmp_path / "c", count=1)
    with pytest.raises(DreamitateError, match="at least one image"):
        dreamitate.dream(bank, background.episode, tmp_path / "c", count=0)


def test_states_are_the_centroid_offsets(demo_dir):
    s = dreamitate.states(demo_dir, "ground-truth")
    ep = Episode.open(demo_dir)
    assert len(s) == ep.num_frames and s.labels == ep.labels
    # Two cubes, spatial only: the red cube's centroid offset from the blue one (metres).
    assert s.phi.shape == (ep.num_frames, 3) and s.phi.dtype == np.float64
    assert len(s.blocks) == 1 and s.blocks[0][1:] == ("spatial", 0, 3)
    assert s.offsets.shape == (ep.num_frames, 1, 3)
    np.testing.assert_array_equal(s.offsets[:, 0, :], s.phi)
    assert s.missing.shape == (ep.num_frames, 2) and not s.missing.any()
    # Block-on-Block ends with the red cube stacked on the blue one: a few cm above it,
    # nearly no horizontal offset; it starts apart on the table.
    end, start = s.phi[-1], s.phi[0]
    assert np.hypot(end[0], end[1]) < 0.02, end
    assert 0.02 < end[2] < 0.08, end
    assert np.hypot(start[0], start[1]) > 0.05, start
    assert list(s.steps) == sorted(s.steps)


def test_states_from_a_users_own_frames_match_the_recording(demo_dir, tmp_path):
    """Frames written with Episode.write (a user's recorder) give the same φ through a
    detector as the recording they came from."""
    ep = Episode.open(demo_dir)
    f = ep.frames()
    mine = Episode.write(
        tmp_path / "mine", f["rgb"], f["depth"], ep.intrinsics(),
        camera_pose=ep.camera_pose(), task=ep.task, labels=ep.labels,
    )
    det = dreamitate.Detector.untrained(ep.labels, 160, 120, seed=4)
    try:
        a = dreamitate.states(demo_dir, det, min_score=0.0)
        b = dreamitate.states(mine, det, min_score=0.0)
    except DreamitateError as e:
        # An untrained network may find an object nowhere: then both refuse alike.
        with pytest.raises(DreamitateError):
            dreamitate.states(mine, det, min_score=0.0)
        assert "not observed" in str(e)
        return
    np.testing.assert_array_equal(a.phi, b.phi)


def test_states_errors(demo_dir, tmp_path):
    with pytest.raises(FileNotFoundError):
        dreamitate.states(tmp_path / "nowhere", "ground-truth")
    with pytest.raises(TypeError, match="Detector"):
        dreamitate.states(demo_dir, "a detector")
    with pytest.raises(ValueError, match="min_score"):
        dreamitate.states(demo_dir, "ground-truth", min_score=2.0)
    with pytest.raises(DreamitateError, match="view"):
        dreamitate.states(demo_dir, "ground-truth", view=5)


def test_reward_is_best_for_the_demonstration_itself(demo_dir, tmp_path):
    demo = dreamitate.states(demo_dir, "ground-truth")
    same = dreamitate.reward(demo, demo)
    # Δ = 0 at every step: R = −β√γ exactly.
    assert len(same) == len(set(demo.steps))
    np.testing.assert_allclose(same.per_step, -0.001 * np.sqrt(1e-5), rtol=1e-12)
    # Another start of the task is a wrong trial: the cubes are elsewhere at each step.
    other = dreamitate.record_demo("block-on-block", tmp_path / "other", seed=5)
    wrong = dreamitate.reward(demo, dreamitate.states(other, "ground-truth"))
    assert wrong.mean < same.mean - 1e-3
    assert (wrong.per_step <= same.per_step).all()
    assert set(wrong.block_sq_dist) == {b[0] for b in demo.blocks}
    # Eq. 1 by hand at one step: −α·½d² − β√(d² + γ).
    d2 = wrong.block_sq_dist[demo.blocks[0][0]][0]
    assert wrong.per_step[0] == pytest.approx(-10 * 0.5 * d2 - 0.001 * np.sqrt(d2 + 1e-5))
    with pytest.raises(ValueError, match="alpha"):
        dreamitate.reward(demo, demo, alpha=-1)
