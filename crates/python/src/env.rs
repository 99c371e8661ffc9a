//! `SimEnv` and `SimVecEnv`: the simulated tasks as the imitation loop drives them
//! ([`dreamitate_imitate::robot::SimRobot`]), stepped from Python.
//!
//! They are what `dreamitate.gym`'s Gymnasium environments wrap: the same robot, cameras,
//! action clipping, black-out patches and success test as learning and evaluation use, so a
//! policy trained through Gymnasium meets the simulator exactly as the paper's learner does.
//! The instance images the simulator also renders are ground truth and are not handed out.

use crate::arrays;
use crate::err;
use dreamitate_core::{Camera, Episode, SensorInfo};
use dreamitate_imitate::robot::{ArmState, Observation, Robot, SimRobot, StartRegion, Verdict};
use dreamitate_imitate::run::{scene_of, task_options_of};
use dreamitate_sim::env::{EnvConfig, MAX_STEP_TRANSLATION, MAX_STEP_YAW};
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::{Task, TaskKind, TaskOptions};
use dreamitate_sim::views::default_view;
use numpy::ndarray::{Array1, Array2, Array3, Array4, Axis};
use numpy::{IntoPyArray, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

/// Entries of the robot state vector before the joints: tool x, y, z (metres), yaw (radians),
/// finger gap (metres), holding (0 or 1).
const TOOL_STATE: usize = 6;

/// How an environment is configured from Python: the task and its camera.
struct Setup {
    kind: TaskKind,
    config: EnvConfig,
    camera: Camera,
    steps: usize,
    /// Where starts are drawn (`SimEnv.like_demonstration`); `None`: the task's own
    /// distribution.
    region: Option<StartRegion>,
    /// The sensor model images pass through (the demonstration's); `None`: ideal.
    sensor: Option<SensorInfo>,
    /// The room the demonstration was recorded in (its scene and that scene's seed).
    scene: (SceneStyle, u64),
}

impl Setup {
    fn new(task: &str, width: u32, height: u32, distractors: Option<usize>) -> PyResult<Self> {
        let kind: TaskKind = task.parse().map_err(PyValueError::new_err)?;
        if width == 0 || height == 0 || width > 4096 || height > 4096 {
            return Err(PyValueError::new_err(format!(
                "image size {width}x{height}: each side must be 1 to 4096"
            )));
        }
        let mut options = TaskOptions::default();
        if let Some(d) = distractors {
            options.distractors = d;
        }
        let steps = Task::new(kind, &options)
            .map_err(PyValueError::new_err)?
            .steps;
        Ok(Self {
            kind,
            config: EnvConfig {
                options,
                ..EnvConfig::default()
            },
            camera: default_view(width, height),
            steps,
            region: None,
            sensor: None,
            scene: (SceneStyle::Flat, 0),
        })
    }

    /// The simulated robot `learn` rolls out for the demonstration in `dir`: its task, scene
    /// options, camera (view 0) and sensor, and starts within `radius` of its objects' starting
    /// places (what `dreamitate_imitate::run::setup` builds).
    fn like_demonstration(dir: &std::path::Path, radius: f64) -> PyResult<Self> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(PyValueError::new_err("start_radius must be > 0 metres"));
        }
        let episode = Episode::open(dir).map_err(err)?;
        let meta = episode.meta();
        let kind: TaskKind = meta.task.parse().map_err(PyValueError::new_err)?;
        let options = task_options_of(&episode);
        let steps = Task::new(kind, &options)
            .map_err(PyValueError::new_err)?
            .steps;
        let centres = dreamitate_imitate::demo::start_xy(meta, &meta.labels);
        Ok(Self {
            kind,
            config: EnvConfig {
                options,
                ..EnvConfig::default()
            },
            camera: *episode.camera(0).map_err(err)?,
            steps,
            region: centres.map(|centres| StartRegion { centres, radius }),
            sensor: meta.views.first().and_then(|v| v.sensor),
            scene: scene_of(&episode),
        })
    }

    fn robot(&self) -> PyResult<SimRobot> {
        let r = SimRobot::new(
            self.kind,
            self.config.clone(),
            vec![self.camera],
            self.region.clone(),
        )
        .map_err(err)?
        .with_scene(self.scene.0, self.scene.1);
        match self.sensor {
            Some(s) => r.with_sensor(s).map_err(err),
            None => Ok(r),
        }
    }
}

/// One observation in the arrays Python gets.
struct Obs {
    rgb: Array3<u8>,
    depth: Array2<f32>,
    state: Vec<f32>,
    /// The arm's state in full precision (`SimEnv.arm_state`).
    arm: ArmState,
}

fn obs_of(o: Observation) -> Obs {
    let v = &o.views[0];
    let a = &o.arm;
    let mut state = Vec::with_capacity(TOOL_STATE + a.joints.len());
    state.extend(a.ee_position.iter().map(|v| *v as f32));
    state.push(a.ee_yaw as f32);
    state.push(a.gripper as f32);
    state.push(if a.holding { 1.0 } else { 0.0 });
    state.extend(a.joints.iter().map(|v| *v as f32));
    Obs {
        rgb: arrays::rgb_array(v.frame.rgb()),
        depth: arrays::depth_array(v.frame.depth()),
        state,
        arm: o.arm.clone(),
    }
}

fn obs_dict<'py>(py: Python<'py>, o: Obs) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("rgb", o.rgb.into_pyarray(py))?;
    d.set_item("depth", o.depth.into_pyarray(py))?;
    d.set_item("robot_state", Array1::from(o.state).into_pyarray(py))?;
    Ok(d)
}

fn verdict_dict<'py>(py: Python<'py>, v: &Verdict) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("success", v.success)?;
    d.set_item("detail", &v.detail)?;
    Ok(d)
}

fn action_of(a: &[f64]) -> PyResult<[f64; 4]> {
    <[f64; 4]>::try_from(a).map_err(|_| {
        PyValueError::new_err(format!(
            "an action is [dx, dy, dz, dyaw], 4 numbers, not {}",
            a.len()
        ))
    })
}

/// What one environment did in one step.
struct Stepped {
    obs: Obs,
    applied: [f64; 4],
    verdict: Option<Verdict>,
}

fn step_one(robot: &mut SimRobot, action: [f64; 4]) -> PyResult<Stepped> {
    let applied = robot.apply(action).map_err(err)?;
    let obs = obs_of(robot.observe().map_err(err)?);
    Ok(Stepped {
        obs,
        applied,
        verdict: robot.verdict(),
    })
}

fn reset_one(robot: &mut SimRobot, start: u64) -> PyResult<Obs> {
    robot.reset(start).map_err(err)?;
    Ok(obs_of(robot.observe().map_err(err)?))
}

/// The common read-only facts of both environment classes.
macro_rules! facts {
    ($t:ty) => {
        #[pymethods]
        impl $t {
            /// The task's name, e.g. ``"block-on-block"``.
            #[getter]
            fn task(&self) -> &'static str {
                self.setup.kind.name()
            }

            /// Control steps in one episode; the success test runs after the last.
            #[getter]
            fn steps_per_episode(&self) -> usize {
                self.setup.steps
            }

            /// Length of ``robot_state``: tool x, y, z (m), yaw (rad), finger gap (m),
            /// holding (0/1), then the joint angles (rad).
            #[getter]
            fn state_dim(&self) -> usize {
                self.state_dim
            }

            /// ``(width, height)`` of the camera images.
            #[getter]
            fn image_size(&self) -> (u32, u32) {
                let i = self.setup.camera.intrinsics;
                (i.width, i.height)
            }

            /// The 3×3 camera matrix K.
            fn intrinsics<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
                arrays::k_matrix(&self.setup.camera.intrinsics)
                    .into_pyarray(py)
                    .into_any()
            }

            /// The camera's 4×4 ``world_from_camera`` pose.
            fn camera_pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
                arrays::pose_matrix(&self.setup.camera.pose)
                    .into_pyarray(py)
                    .into_any()
            }

            /// Largest ``|dx|, |dy|, |dz|`` (m) and ``|dyaw|`` (rad) of one step; larger
            /// actions are clipped to it.
            #[staticmethod]
            fn action_limits() -> [f64; 4] {
                [
                    MAX_STEP_TRANSLATION,
                    MAX_STEP_TRANSLATION,
                    MAX_STEP_TRANSLATION,
                    MAX_STEP_YAW,
                ]
            }
        }
    };
}

/// What [`SimEnv::step`] returns to Python: observation, applied action, verdict.
type StepResult<'py> = (Bound<'py, PyDict>, [f64; 4], Option<Bound<'py, PyDict>>);

/// One simulated task seen by one camera (the default view), stepped with the paper's 4-d
/// action ``[dx, dy, dz, dyaw]``.
#[pyclass(module = "dreamitate")]
pub struct SimEnv {
    setup: Setup,
    robot: SimRobot,
    state_dim: usize,
    /// The arm in the last observation returned.
    arm: ArmState,
}

facts!(SimEnv);

impl SimEnv {
    fn with_setup(py: Python<'_>, setup: Setup) -> PyResult<Self> {
        let mut robot = setup.robot()?;
        // The state's length is the arm's: read it from the robot before any episode.
        let arm = py.detach(|| robot.observe().map(|o| o.arm)).map_err(err)?;
        Ok(Self {
            setup,
            state_dim: TOOL_STATE + arm.joints.len(),
            robot,
            arm,
        })
    }
}

#[pymethods]
impl SimEnv {
    /// An environment of ``task`` (one of ``dreamitate.TASKS``) rendering ``width × height``
    /// images; ``distractors`` overrides the task's number of distractor objects.
    #[new]
    #[pyo3(signature = (task, width = 160, height = 120, distractors = None))]
    fn new(
        py: Python<'_>,
        task: &str,
        width: u32,
        height: u32,
        distractors: Option<usize>,
    ) -> PyResult<Self> {
        Self::with_setup(py, Setup::new(task, width, height, distractors)?)
    }

    /// The environment ``learn`` rolls out for the demonstration ``episode`` (an
    /// :class:`Episode` or its folder): its task, scene, camera and sensor, with start numbers
    /// mapped to starts within ``start_radius`` metres of where its objects began, so start
    /// ``n`` here is start ``n`` of the built-in simulator (a Python robot wrapping it runs the
    /// same episodes).
    #[staticmethod]
    #[pyo3(signature = (episode, start_radius = 0.1))]
    fn like_demonstration(
        py: Python<'_>,
        episode: &Bound<'_, PyAny>,
        start_radius: f64,
    ) -> PyResult<Self> {
        let dir = crate::existing_path(episode, "demonstration")?;
        Self::with_setup(py, Setup::like_demonstration(&dir, start_radius)?)
    }

    /// The arm's state now, in float64 as the imitation loop reads it: a dict of
    /// ``ee_position`` (3 m), ``ee_yaw`` (rad), ``gripper`` (m), ``holding`` (bool) and
    /// ``joints`` (rad) — what a :class:`dreamitate.Robot`'s ``read_state`` returns.
    fn arm_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = &self.arm;
        let d = PyDict::new(py);
        d.set_item("ee_position", a.ee_position.to_vec())?;
        d.set_item("ee_yaw", a.ee_yaw)?;
        d.set_item("gripper", a.gripper)?;
        d.set_item("holding", a.holding)?;
        d.set_item("joints", a.joints.clone())?;
        Ok(d)
    }

    /// Starts the episode of start number ``start`` (objects placed from it, the held object
    /// grasped and lifted) and returns the first observation: a dict of ``rgb`` (H×W×3 uint8),
    /// ``depth`` (H×W float32 metres) and ``robot_state`` (float32, see ``state_dim``).
    fn reset<'py>(&mut self, py: Python<'py>, start: u64) -> PyResult<Bound<'py, PyDict>> {
        let robot = &mut self.robot;
        let o = py.detach(|| reset_one(robot, start))?;
        self.arm = o.arm.clone();
        obs_dict(py, o)
    }

    /// Applies one action (clipped to ``action_limits()``) over one control period and returns
    /// ``(observation, applied_action, verdict)``; ``verdict`` is ``None`` until the episode's
    /// last step, then a dict of ``success`` (the task's physical test) and ``detail``.
    fn step<'py>(&mut self, py: Python<'py>, action: Vec<f64>) -> PyResult<StepResult<'py>> {
        let action = action_of(&action)?;
        let robot = &mut self.robot;
        let s = py.detach(|| step_one(robot, action))?;
        self.arm = s.obs.arm.clone();
        let verdict = s
            .verdict
            .as_ref()
            .map(|v| verdict_dict(py, v))
            .transpose()?;
        Ok((obs_dict(py, s.obs)?, s.applied, verdict))
    }
}

/// ``n`` copies of one simulated task stepped together on Rust threads.
#[pyclass(module = "dreamitate")]
pub struct SimVecEnv {
    setup: Setup,
    robots: Vec<SimRobot>,
    state_dim: usize,
}

facts!(SimVecEnv);

/// Observations of every environment stacked into one dict of arrays.
fn stack<'py>(py: Python<'py>, obs: Vec<Obs>, state_dim: usize) -> PyResult<Bound<'py, PyDict>> {
    let n = obs.len();
    let (h, w) = obs.first().map_or((0, 0), |o| o.depth.dim());
    let mut rgb = Array4::<u8>::zeros((n, h, w, 3));
    let mut depth = Array3::<f32>::zeros((n, h, w));
    let mut state = Array2::<f32>::zeros((n, state_dim));
    for (k, o) in obs.into_iter().enumerate() {
        rgb.index_axis_mut(Axis(0), k).assign(&o.rgb);
        depth.index_axis_mut(Axis(0), k).assign(&o.depth);
        state
            .index_axis_mut(Axis(0), k)
            .assign(&Array1::from(o.state));
    }
    let d = PyDict::new(py);
    d.set_item("rgb", rgb.into_pyarray(py))?;
    d.set_item("depth", depth.into_pyarray(py))?;
    d.set_item("robot_state", state.into_pyarray(py))?;
    Ok(d)
}

#[pymethods]
impl SimVecEnv {
    /// ``num_envs`` environments of ``task``, as :class:`SimEnv` takes its arguments.
    #[new]
    #[pyo3(signature = (task, num_envs, width = 160, height = 120, distractors = None))]
    fn new(
        py: Python<'_>,
        task: &str,
        num_envs: usize,
        width: u32,
        height: u32,
        distractors: Option<usize>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let setup = Setup::new(task, width, height, distractors)?;
        let mut robots = (0..num_envs)
            .map(|_| setup.robot())
            .collect::<PyResult<Vec<_>>>()?;
        let state_dim = py.detach(|| robots[0].observe().map(|o| TOOL_STATE + o.arm.joints.len()));
        Ok(Self {
            setup,
            state_dim: state_dim.map_err(err)?,
            robots,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.robots.len()
    }

    /// Resets environment k to start number ``starts[k]`` (all in parallel) and returns the
    /// stacked observations (leading axis: environment).
    fn reset<'py>(&mut self, py: Python<'py>, starts: Vec<u64>) -> PyResult<Bound<'py, PyDict>> {
        if starts.len() != self.robots.len() {
            return Err(PyValueError::new_err(format!(
                "{} starts for {} environments",
                starts.len(),
                self.robots.len()
            )));
        }
        let robots = &mut self.robots;
        let obs = py.detach(|| {
            robots
                .par_iter_mut()
                .zip(starts)
                .map(|(r, s)| reset_one(r, s))
                .collect::<PyResult<Vec<_>>>()
        })?;
        stack(py, obs, self.state_dim)
    }

    /// One step of every environment in parallel: environment k applies ``actions[k]``, or,
    /// where ``resets[k]`` is a start number, begins that episode instead (how a vector
    /// environment restarts the ones that finished). Returns ``(observations, done, success)``:
    /// ``done[k]`` is whether environment k's episode just ended (its success test ran), and
    /// ``success[k]`` that test's result (False until then and after a reset).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f64>,
        resets: Vec<Option<u64>>,
    ) -> PyResult<(Bound<'py, PyDict>, Vec<bool>, Vec<bool>)> {
        let n = self.robots.len();
        let a = actions.as_array();
        if a.shape() != [n, 4] {
            return Err(PyValueError::new_err(format!(
                "actions must be num_envs x 4 = [{n}, 4], not {:?}",
                a.shape()
            )));
        }
        if resets.len() != n {
            return Err(PyValueError::new_err(format!(
                "{} resets for {n} environments",
                resets.len()
            )));
        }
        let acts: Vec<[f64; 4]> = a.outer_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
        let robots = &mut self.robots;
        let out = py.detach(|| {
            robots
                .par_iter_mut()
                .zip(acts)
                .zip(resets)
                .map(|((r, act), reset)| match reset {
                    Some(start) => reset_one(r, start).map(|o| (o, false, false)),
                    None => step_one(r, act).map(|s| {
                        let done = s.verdict.is_some();
                        let ok = s.verdict.is_some_and(|v| v.success);
                        (s.obs, done, ok)
                    }),
                })
                .collect::<PyResult<Vec<_>>>()
        })?;
        let mut obs = Vec::with_capacity(n);
        let (mut done, mut success) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for (o, d, s) in out {
            obs.push(o);
            done.push(d);
            success.push(s);
        }
        Ok((stack(py, obs, self.state_dim)?, done, success))
    }
}
