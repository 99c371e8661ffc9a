//! A robot written in Python (the `dreamitate.Robot` protocol) as the imitation loop's
//! [`Robot`]: `learn` and `evaluate` drive it exactly as they drive the simulator.
//!
//! The protocol's methods: `reset(start)`, `apply_action(action)` (returns the action as
//! applied, or `None` for as given), `read_state()` (a dict: `ee_position`, `ee_yaw`,
//! `gripper`, `holding`, `joints`), `read_camera()` (a dict, or a list of dicts, one per camera:
//! `rgb`, `depth`, `intrinsics`, `camera_pose`, and `instance` with `instance_labels` where the
//! sensor has segmentation); optionally `grasp()`, `release()` and `verdict()` (`None`, or a
//! dict of `success` and `detail`). Each call attaches to the interpreter from the rollout's
//! thread; an exception it raises is kept by the [`Hook`] (and raised to the caller of `learn`
//! or `evaluate`) and stops the work.

use crate::arrays;
use crate::work::Hook;
use dreamitate_core::{Camera, InstanceImage};
use dreamitate_imitate::agent::RobotFactory;
use dreamitate_imitate::robot::{ArmState, Observation, Robot, Segmentation, Verdict, View};
use dreamitate_imitate::{ImitateError, Result};
use numpy::{IntoPyArray, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyList;
use std::collections::BTreeMap;

/// The methods an object must have to be a robot.
const REQUIRED: [&str; 4] = ["reset", "apply_action", "read_state", "read_camera"];

/// Where the rollouts' robots come from.
pub(crate) enum PyRobotSource {
    /// One robot: every rollout drives it, one after another.
    Instance(Py<PyAny>),
    /// A callable that returns a new robot for each rollout.
    Factory(Py<PyAny>),
}

impl PyRobotSource {
    /// A robot (an object with the protocol's methods) or a callable making robots.
    pub fn of(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if is_robot(obj)? {
            Ok(Self::Instance(obj.clone().unbind()))
        } else if obj.is_callable() {
            Ok(Self::Factory(obj.clone().unbind()))
        } else {
            Err(PyTypeError::new_err(format!(
                "robot must have the methods {} (dreamitate.Robot), or be a callable that \
                 returns such an object",
                REQUIRED.join(", ")
            )))
        }
    }

    pub fn is_instance(&self) -> bool {
        matches!(self, Self::Instance(_))
    }
}

fn is_robot(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    for m in REQUIRED {
        if !obj.hasattr(m)? {
            return Ok(false);
        }
    }
    Ok(true)
}

/// The factory the agent calls before each rollout.
pub(crate) fn python_factory(source: PyRobotSource, hook: Hook) -> Box<RobotFactory> {
    Box::new(move || -> Result<Box<dyn Robot>> {
        if hook.stopped() {
            return Err(ImitateError::Robot(crate::work::Stopped.to_string()));
        }
        let obj = Python::attach(|py| -> PyResult<Py<PyAny>> {
            match &source {
                PyRobotSource::Instance(o) => Ok(o.clone_ref(py)),
                PyRobotSource::Factory(f) => {
                    let made = f.bind(py).call0()?;
                    if !is_robot(&made)? {
                        return Err(PyTypeError::new_err(
                            "the robot factory returned an object without the dreamitate.Robot \
                             methods",
                        ));
                    }
                    Ok(made.unbind())
                }
            }
        })
        .map_err(|e| failed(&hook, e))?;
        Ok(Box::new(PyRobot {
            obj,
            hook: hook.clone(),
        }))
    })
}

/// Keeps a Python exception for the caller and says what happened in the loop's terms.
fn failed(hook: &Hook, e: PyErr) -> ImitateError {
    let text = e.to_string();
    hook.fail(e);
    ImitateError::Robot(format!("the Python robot raised {text}"))
}

struct PyRobot {
    obj: Py<PyAny>,
    hook: Hook,
}

impl PyRobot {
    /// Calls `f` on the robot object with the interpreter attached; an exception stops the
    /// work.
    fn with<T>(&self, f: impl FnOnce(&Bound<'_, PyAny>) -> PyResult<T>) -> Result<T> {
        Python::attach(|py| f(self.obj.bind(py))).map_err(|e| failed(&self.hook, e))
    }
}

/// `d[key]`, naming the key when it is missing.
fn item<'py>(d: &Bound<'py, PyAny>, key: &str, what: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)
        .map_err(|_| PyValueError::new_err(format!("{what} has no '{key}'")))
}

fn view_of(d: &Bound<'_, PyAny>) -> PyResult<View> {
    let what = "read_camera()'s dict";
    let rgb: PyReadonlyArray3<'_, u8> = item(d, "rgb", what)?.extract()?;
    let depth: PyReadonlyArray2<'_, f32> = item(d, "depth", what)?.extract()?;
    let frame = arrays::frame_from(rgb.as_array(), depth.as_array())?;
    let k: PyReadonlyArray2<'_, f64> = item(d, "intrinsics", what)?.extract()?;
    let pose: PyReadonlyArray2<'_, f64> = item(d, "camera_pose", what)?.extract()?;
    let camera = Camera {
        intrinsics: arrays::intrinsics_from_k(k.as_array(), frame.width(), frame.height())?,
        pose: arrays::pose_from_matrix(pose.as_array(), "camera_pose")?,
        // How a depth PNG would store it; frames from Python arrive in metres already.
        depth_scale: 0.001,
    };
    let segmentation = match d.get_item("instance").ok().filter(|v| !v.is_none()) {
        None => None,
        Some(inst) => {
            let inst: PyReadonlyArray2<'_, u16> = inst.extract()?;
            let image: InstanceImage = arrays::instance_from(inst.as_array())?;
            if (image.width(), image.height()) != (frame.width(), frame.height()) {
                return Err(PyValueError::new_err(
                    "instance must be the size of rgb (H x W uint16)",
                ));
            }
            let labels: BTreeMap<u16, String> =
                item(d, "instance_labels", "a camera dict with 'instance'")?.extract()?;
            Some(Segmentation { image, labels })
        }
    };
    Ok(View {
        camera,
        frame,
        segmentation,
    })
}

fn arm_of(d: &Bound<'_, PyAny>) -> PyResult<ArmState> {
    let what = "read_state()'s dict";
    let p: Vec<f64> = item(d, "ee_position", what)?.extract()?;
    let ee_position = <[f64; 3]>::try_from(p.as_slice()).map_err(|_| {
        PyValueError::new_err(format!("ee_position must be 3 numbers, not {}", p.len()))
    })?;
    let arm = ArmState {
        joints: match d.get_item("joints").ok().filter(|v| !v.is_none()) {
            Some(j) => j.extract()?,
            None => Vec::new(),
        },
        ee_position,
        ee_yaw: item(d, "ee_yaw", what)?.extract()?,
        gripper: item(d, "gripper", what)?.extract()?,
        holding: item(d, "holding", what)?.extract()?,
    };
    let finite = arm
        .joints
        .iter()
        .chain(&arm.ee_position)
        .all(|v| v.is_finite())
        && arm.ee_yaw.is_finite()
        && arm.gripper.is_finite();
    if !finite {
        return Err(PyValueError::new_err(
            "read_state() returned non-finite values",
        ));
    }
    Ok(arm)
}

impl Robot for PyRobot {
    fn reset(&mut self, start: u64) -> Result<()> {
        self.with(|r| r.call_method1("reset", (start,)).map(|_| ()))
    }

    fn observe(&mut self) -> Result<Observation> {
        self.with(|r| {
            let cams = r.call_method0("read_camera")?;
            let views = if let Ok(list) = cams.cast::<PyList>() {
                list.iter()
                    .map(|c| view_of(&c))
                    .collect::<PyResult<Vec<_>>>()?
            } else {
                vec![view_of(&cams)?]
            };
            if views.is_empty() {
                return Err(PyValueError::new_err("read_camera() returned no camera"));
            }
            let arm = arm_of(&r.call_method0("read_state")?)?;
            Ok(Observation { views, arm })
        })
    }

    fn apply(&mut self, action: [f64; 4]) -> Result<[f64; 4]> {
        self.with(|r| {
            let py = r.py();
            let applied = r.call_method1("apply_action", (action.to_vec().into_pyarray(py),))?;
            if applied.is_none() {
                return Ok(action);
            }
            let a: Vec<f64> = applied.extract()?;
            <[f64; 4]>::try_from(a.as_slice()).map_err(|_| {
                PyValueError::new_err(format!(
                    "apply_action must return the 4 applied numbers or None, not {}",
                    a.len()
                ))
            })
        })
    }

    fn grasp(&mut self) -> Result<()> {
        self.with(|r| {
            if r.hasattr("grasp")? {
                r.call_method0("grasp")?;
            }
            Ok(())
        })
    }

    fn release(&mut self) -> Result<()> {
        self.with(|r| {
            if r.hasattr("release")? {
                r.call_method0("release")?;
            }
            Ok(())
        })
    }

    fn verdict(&self) -> Option<Verdict> {
        self.with(|r| {
            if !r.hasattr("verdict")? {
                return Ok(None);
            }
            let v = r.call_method0("verdict")?;
            if v.is_none() {
                return Ok(None);
            }
            Ok(Some(Verdict {
                success: item(&v, "success", "verdict()'s dict")?.extract()?,
                detail: match v.get_item("detail") {
                    Ok(d) => d.extract()?,
                    Err(_) => String::new(),
                },
                placement_offset_m: None,
            }))
        })
        .ok()
        .flatten()
    }
}
