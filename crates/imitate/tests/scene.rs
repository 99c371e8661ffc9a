//! A demonstration recorded in a textured scene hands its room to the rollouts: the simulated
//! robot's camera sees the demonstration's table photograph under the demonstration's light,
//! so the learner's rollouts are perceived in the scene its detector was trained for.

use dreamitate_core::Episode;
use dreamitate_embed::blob::colours_from_meta;
use dreamitate_embed::state::StateConfig;
use dreamitate_embed::track::Tracking;
use dreamitate_imitate::agent::Starts;
use dreamitate_imitate::learn::LearnConfig;
use dreamitate_imitate::robot::{Robot, SimRobot};
use dreamitate_imitate::run::{PerceptionKind, Room, RunSpec, scene_of, setup_with_robots};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{RecordConfig, record_demo};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::TaskKind;
use dreamitate_sim::world::TABLE_ID;

/// Of the pixels where both frames show the table, the fraction with the same colour.
fn same_table_colour(robot: &mut dyn Robot, episode: &Episode) -> f64 {
    robot.reset(11).unwrap();
    let view = robot.observe().unwrap().views.remove(0);
    let seg = view.segmentation.expect("the simulator segments its views");
    let demo = episode.frame(0, 0).unwrap();
    let demo_inst = episode.instance(0, 0).unwrap().unwrap();
    let (mut both, mut same) = (0usize, 0usize);
    for y in 0..demo.height() {
        for x in 0..demo.width() {
            if seg.image.get(x, y) == TABLE_ID && demo_inst.get(x, y) == TABLE_ID {
                both += 1;
                same += usize::from(view.frame.rgb().get_pixel(x, y) == demo.rgb().get_pixel(x, y));
            }
        }
    }
    assert!(both > 1000, "{both} table pixels in both frames");
    same as f64 / both as f64
}

#[test]
fn rollouts_see_the_table_and_light_of_a_textured_demonstration() {
    let dir = tempfile::tempdir().unwrap();
    let rec = RecordConfig {
        scene: SceneStyle::Textured,
        ..RecordConfig::default()
    };
    let out = dir.path().join("demo");
    record_demo(
        TaskKind::BlockOnBlock,
        &EnvConfig::default(),
        5,
        &rec,
        &out,
        &|_, _| {},
    )
    .unwrap();
    let episode = Episode::open(&out).unwrap();
    let (style, seed) = scene_of(&episode);
    assert_eq!((style, seed), (SceneStyle::Textured, 5));
    let robot = |scene: Option<(SceneStyle, u64)>| {
        let r = SimRobot::new(
            TaskKind::BlockOnBlock,
            EnvConfig::default(),
            vec![*episode.camera(0).unwrap()],
            None,
        )
        .unwrap();
        match scene {
            Some((style, seed)) => r.with_scene(style, seed),
            None => r,
        }
    };
    // Ideal camera: where a rollout's start leaves the table bare as in the demonstration's
    // first frame, the pixels are the same; a flat robot or another seed's room differs.
    let in_the_room = same_table_colour(&mut robot(Some((style, seed))), &episode);
    let flat = same_table_colour(&mut robot(None), &episode);
    let other_room = same_table_colour(&mut robot(Some((style, seed + 1))), &episode);
    assert!(in_the_room > 0.99, "{in_the_room}");
    assert!(
        flat < 0.2 && other_room < 0.5,
        "flat {flat}, other room {other_room}"
    );
}

/// The robot a run of `spec` rolls out on (what learning and the held-out evaluation use).
fn robot_of(spec: &RunSpec) -> Box<dyn Robot> {
    let mut made = None;
    setup_with_robots(spec, |sim| {
        made = Some(sim().unwrap());
        sim
    })
    .unwrap();
    made.expect("the setup asks for its robots")
}

#[test]
fn a_camera_only_textured_demonstration_hands_its_room_over_through_the_run_spec() {
    let dir = tempfile::tempdir().unwrap();
    let seed = 5;
    let rec = RecordConfig {
        scene: SceneStyle::Textured,
        ..RecordConfig::default()
    };
    let record = |name: &str, camera_only: bool| {
        let out = dir.path().join(name);
        let rec = RecordConfig {
            camera_only,
            ..rec.clone()
        };
        let env = EnvConfig::default();
        record_demo(TaskKind::BlockOnBlock, &env, seed, &rec, &out, &|_, _| {}).unwrap();
        Episode::open(&out).unwrap()
    };
    // What the pipeline records (no ground truth, so no record of the room) and, for the
    // table's mask alone, the same recording with its ground truth: the same pixels.
    let camera_only = record("camera-only", true);
    let truth = record("truth", false);
    assert_eq!(camera_only.frame(0, 0).unwrap(), truth.frame(0, 0).unwrap());
    assert_eq!(scene_of(&camera_only).0, SceneStyle::Flat);
    let labels = truth.meta().labels.clone();
    let spec = |scene: Option<Room>| RunSpec {
        task: TaskKind::BlockOnBlock,
        demo: dir.path().join("camera-only"),
        view: 0,
        fused_views: Vec::new(),
        perception: PerceptionKind::Blob,
        detector: None,
        embedding: None,
        state: StateConfig {
            tracking: Tracking::HoldLast,
            ..StateConfig::default()
        },
        start_radius: 0.1,
        starts: Starts::Random,
        learn: LearnConfig::default(),
        options: None,
        appearance_components: None,
        scene,
        start_xy: None,
        blob_colours: Some(colours_from_meta(truth.meta(), &labels).unwrap()),
    };
    let room = Room {
        style: SceneStyle::Textured,
        seed,
    };
    let in_the_room = same_table_colour(&mut *robot_of(&spec(Some(room))), &truth);
    // A spec without a room (every run.json before the field) reads the camera-only
    // demonstration's: none, the flat table.
    let flat = same_table_colour(&mut *robot_of(&spec(None)), &truth);
    assert!(in_the_room > 0.99, "{in_the_room}");
    assert!(flat < 0.2, "{flat}");
}
