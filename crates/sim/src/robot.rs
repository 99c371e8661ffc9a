//! Serial-chain robots loaded from URDF: kinematic chain, collision geometry, forward kinematics
//! and the geometric Jacobian.
//!
//! [`Robot::from_urdf_file`] accepts any URDF whose links form a tree with one root. The chain
//! runs from the root to the tip link (named, or else the leaf with the most movable joints on
//! its path). Fixed joints are folded into the body they hang from; movable branches off the
//! chain (fingers modelled in the URDF, say) are held at zero and folded in the same way, with a
//! warning. Collision geometry may be boxes, cylinders, capsules, spheres, or STL/OBJ meshes
//! (used through their convex hull). A URDF that ends at the flange, without a gripper, is
//! fitted with the built-in one by [`Robot::with_tool`] (a [`ToolSpec`] names the flange link
//! and the tool centre point's offset from it).

use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// What can go wrong when loading a robot; every message names the file and the element.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("cannot read URDF {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid URDF: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Structure { path: PathBuf, message: String },
    #[error("{path}: link '{link}': mesh '{mesh}': {message}")]
    Mesh {
        path: PathBuf,
        link: String,
        mesh: String,
        message: String,
    },
}

/// How a chain joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Prismatic,
}

/// One movable joint of the chain.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    pub name: String,
    pub kind: JointKind,
    /// Pose of the joint frame in the previous body's frame (fixed joints before it folded in).
    pub origin: Isometry3<f64>,
    /// Motion axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Position limits (radians or metres).
    pub lower: f64,
    pub upper: f64,
}

/// A collision primitive, in the frame of the body it belongs to.
#[derive(Debug, Clone)]
pub enum Geom {
    /// Half extents along x, y, z.
    Box {
        half: [f64; 3],
    },
    /// Axis along local z (the URDF convention).
    Cylinder {
        radius: f64,
        half_length: f64,
    },
    /// Axis along local z.
    Capsule {
        radius: f64,
        half_length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// Points of a mesh (already scaled); the simulator uses their convex hull.
    Mesh {
        points: Vec<[f64; 3]>,
    },
}

/// A collision shape placed in its body's frame.
#[derive(Debug, Clone)]
pub struct BodyShape {
    /// The URDF link it came from.
    pub link: String,
    pub origin: Isometry3<f64>,
    pub geom: Geom,
}

/// A rigid body of the chain: the base (index 0) or the part moved by joint `i` (index `i + 1`).
#[derive(Debug, Clone)]
pub struct ChainBody {
    /// The URDF link whose frame this body uses.
    pub link: String,
    pub shapes: Vec<BodyShape>,
}

/// A serial kinematic chain with collision geometry.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: String,
    pub joints: Vec<ChainJoint>,
    /// `joints.len() + 1` bodies: the base, then one per joint.
    pub bodies: Vec<ChainBody>,
    /// Tip frame in the last body's frame.
    pub tip: Isometry3<f64>,
    pub tip_link: String,
}

fn iso_from_urdf(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [r, pi, y] = p.rpy.0;
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(r, pi, y),
    )
}

impl Robot {
    /// The iiwa 14-like arm with its parallel gripper base shipped in `assets/iiwa14.urdf`
    /// (compiled into the binary, so it works from any directory).
    pub fn iiwa14() -> Robot {
        Self::from_urdf_str(include_str!("../../../assets/iiwa14.urdf"), None, None)
            .expect("the shipped URDF is valid")
    }

    /// Loads a URDF file; meshes are resolved relative to its directory.
    pub fn from_urdf_file(path: impl AsRef<Path>, tip: Option<&str>) -> Result<Robot, RobotError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| RobotError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_urdf_str_at(&text, tip, path, path.parent())
    }

    /// Loads a URDF from text; `base_dir` resolves relative mesh paths.
    pub fn from_urdf_str(
        text: &str,
        tip: Option<&str>,
        base_dir: Option<&Path>,
    ) -> Result<Robot, RobotError> {
        Self::from_urdf_str_at(text, tip, Path::new("<urdf string>"), base_dir)
    }

    fn from_urdf_str_at(
        text: &str,
        tip: Option<&str>,
        path: &Path,
        base_dir: Option<&Path>,
    ) -> Result<Robot, RobotError> {
        let structure = |message: String| RobotError::Structure {
            path: path.to_owned(),
            message,
        };
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        if urdf.links.is_empty() {
            return Err(structure("the robot has no links".into()));
        }
        let mut links: BTreeMap<&str, &urdf_rs::Link> = BTreeMap::new();
        for l in &urdf.links {
            if links.insert(l.name.as_str(), l).is_some() {
                return Err(structure(format!("link '{}' is defined twice", l.name)));
            }
        }
        let mut parent_joint: BTreeMap<&str, &urdf_rs::Joint> = BTreeMap::new();
        let mut children: BTreeMap<&str, Vec<&urdf_rs::Joint>> = BTreeMap::new();
        for j in &urdf.joints {
            for (role, l) in [("parent", &j.parent.link), ("child", &j.child.link)] {
                if !links.contains_key(l.as_str()) {
                    return Err(structure(format!(
                        "joint '{}' names {role} link '{l}', which does not exist",
                        j.name
                    )));
                }
            }
            if parent_joint.insert(j.child.link.as_str(), j).is_some() {
                return Err(structure(format!(
                    "link '{}' is the child of more than one joint (not a tree)",
                    j.child.link
                )));
            }
            children.entry(j.parent.link.as_str()).or_default().push(j);
        }
        let roots: Vec<&str> = links
            .keys()
            .copied()
            .filter(|l| !parent_joint.contains_key(l))
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => return Err(structure("the joints form a cycle: no root link".into())),
            many => {
                return Err(structure(format!(
                    "more than one root link ({}): links must form one tree",
                    many.join(", ")
                )));
            }
        };
        let movable = |j: &urdf_rs::Joint| !matches!(j.joint_type, urdf_rs::JointType::Fixed);
        // Path from the root to every link (cycles were excluded above: one parent each and a
        // single root means a tree, but guard against a detached cycle).
        let path_to = |link: &str| -> Result<Vec<&urdf_rs::Joint>, RobotError> {
            let mut path = Vec::new();
            let mut cur = link;
            let mut seen = BTreeSet::new();
            while let Some(j) = parent_joint.get(cur) {
                if !seen.insert(cur.to_owned()) {
                    return Err(structure(format!(
                        "the joints form a cycle through '{cur}'"
                    )));
                }
                path.push(*j);
                cur = j.parent.link.as_str();
            }
            if cur != root {
                return Err(structure(format!(
                    "link '{link}' is not connected to the root '{root}'"
                )));
            }
            path.reverse();
            Ok(path)
        };
        let tip_link: String = match tip {
            Some(t) => {
                if !links.contains_key(t) {
                    return Err(structure(format!("tip link '{t}' does not exist")));
                }
                t.to_owned()
            }
            None => {
                // The leaf with the most movable joints on its path, then the longest path;
                // ties go to the first in document order.
                let mut best: Option<(usize, usize, &str)> = None;
                for l in &urdf.links {
                    if children.contains_key(l.name.as_str()) {
                        continue;
                    }
                    let p = path_to(&l.name)?;
                    let key = (p.iter().filter(|j| movable(j)).count(), p.len());
                    if best.is_none_or(|(m, n, _)| key > (m, n)) {
                        best = Some((key.0, key.1, l.name.as_str()));
                    }
                }
                best.map(|b| b.2.to_owned())
                    .unwrap_or_else(|| root.to_owned())
            }
        };
        let chain = path_to(&tip_link)?;
        for l in links.keys() {
            path_to(l)?;
        }

        let on_chain: BTreeSet<&str> = std::iter::once(root)
            .chain(chain.iter().map(|j| j.child.link.as_str()))
            .collect();
        let mut joints = Vec::new();
        let mut bodies = vec![ChainBody {
            link: root.to_owned(),
            shapes: Vec::new(),
        }];
        let mut acc = Isometry3::identity(); // current chain link frame in the current body frame
        let mut cur_link = root;
        loop {
            // Shapes of the current link and of its off-chain subtrees.
            let body = bodies.last_mut().expect("non-empty");
            let mut stack = vec![(cur_link, acc)];
            while let Some((l, t)) = stack.pop() {
                let link = links[l];
                for c in &link.collision {
                    let geom = geom_from_urdf(&c.geometry, l, path, base_dir)?;
                    body.shapes.push(BodyShape {
                        link: l.to_owned(),
                        origin: t * iso_from_urdf(&c.origin),
                        geom,
                    });
                }
                for j in children.get(l).map(|v| v.as_slice()).unwrap_or(&[]) {
                    let child = j.child.link.as_str();
                    if on_chain.contains(child) {
                        continue;
                    }
                    if movable(j) {
                        tracing::warn!(
                            "{}: joint '{}' is off the chain to '{tip_link}'; it is held at zero",
                            path.display(),
                            j.name
                        );
                    }
                    stack.push((child, t * iso_from_urdf(&j.origin)));
                }
            }
            let Some(j) = chain
                .iter()
                .find(|j| j.parent.link.as_str() == cur_link)
                .copied()
            else {
                break;
            };
            let origin = acc * iso_from_urdf(&j.origin);
            cur_link = j.child.link.as_str();
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    acc = origin;
                    continue;
                }
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    JointKind::Revolute
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(structure(format!(
                        "joint '{}' is of type {other:?}; a serial chain supports revolute, \
                         continuous, prismatic and fixed joints",
                        j.name
                    )));
                }
            };
            let a = Vector3::from(j.axis.xyz.0);
            if a.norm() <= 1e-9 || !a.iter().all(|v| v.is_finite()) {
                return Err(structure(format!("joint '{}' has a zero axis", j.name)));
            }
            let (lower, upper) = if matches!(j.joint_type, urdf_rs::JointType::Continuous) {
                (-2.0 * std::f64::consts::PI, 2.0 * std::f64::consts::PI)
            } else {
                (j.limit.lower, j.limit.upper)
            };
            if lower.is_nan() || upper.is_nan() || lower >= upper {
                return Err(structure(format!(
                    "joint '{}' has no usable <limit> (lower {lower}, upper {upper})",
                    j.name
                )));
            }
            joints.push(ChainJoint {
                name: j.name.clone(),
                kind,
                origin,
                axis: Unit::new_normalize(a),
                lower,
                upper,
            });
            bodies.push(ChainBody {
                link: cur_link.to_owned(),
                shapes: Vec::new(),
            });
            acc = Isometry3::identity();
        }
        if joints.is_empty() {
            return Err(structure(format!(
                "no movable joint between root '{root}' and tip '{tip_link}'"
            )));
        }
        Ok(Robot {
            name: urdf.name.clone(),
            joints,
            bodies,
            tip: acc,
            tip_link,
        })
    }

    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.lower).collect()
    }

    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.upper).collect()
    }

    /// `q` clamped into the joint limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (v, j) in q.iter_mut().zip(&self.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    }

    fn joint_motion(j: &ChainJoint, q: f64) -> Isometry3<f64> {
        match j.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&j.axis, q),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(j.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }

    /// World poses of every body (base first) for joint positions `q`, given the base pose.
    pub fn body_poses(&self, base: &Isometry3<f64>, q: &[f64]) -> Vec<Isometry3<f64>> {
        assert_eq!(q.len(), self.dof(), "joint vector length");
        let mut out = Vec::with_capacity(self.bodies.len());
        let mut t = *base;
        out.push(t);
        for (j, &qi) in self.joints.iter().zip(q) {
            t = t * j.origin * Self::joint_motion(j, qi);
            out.push(t);
        }
        out
    }

    /// World pose of the tip frame.
    pub fn tip_pose(&self, base: &Isometry3<f64>, q: &[f64]) -> Isometry3<f64> {
        self.body_poses(base, q).last().copied().expect("base") * self.tip
    }

    /// Tip pose and the 6×n geometric Jacobian (rows: linear velocity, angular velocity).
    pub fn jacobian(&self, base: &Isometry3<f64>, q: &[f64]) -> (Isometry3<f64>, Matrix6xX<f64>) {
        let n = self.dof();
        let mut frames = Vec::with_capacity(n);
        let mut t = *base;
        for (j, &qi) in self.joints.iter().zip(q) {
            let jf = t * j.origin;
            frames.push(jf);
            t = jf * Self::joint_motion(j, qi);
        }
        let tip = t * self.tip;
        let p_tip = tip.translation.vector;
        let mut jac = Matrix6xX::zeros(n);
        for (i, (j, f)) in self.joints.iter().zip(&frames).enumerate() {
            let a = f.rotation * j.axis.into_inner();
            match j.kind {
                JointKind::Revolute => {
                    let lin = a.cross(&(p_tip - f.translation.vector));
                    jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
                    jac.fixed_view_mut::<3, 1>(3, i).copy_from(&a);
                }
                JointKind::Prismatic => {
                    jac.fixed_view_mut::<3, 1>(0, i).copy_from(&a);
                }
            }
        }
        (tip, jac)
    }
}

/// Palm of the built-in parallel gripper (half extents in the tool frame) and how far behind
/// the tool centre point its centre sits: the shipped arm's `gripper_base` box, whose top face
/// is on the flange 0.07 m behind the tool centre point. Mounting it on a bare flange gives
/// such an arm the same hand the demonstrator's grasp and release are tuned for.
const PALM_HALF: [f64; 3] = [0.025, 0.06, 0.015];
const PALM_BEHIND_TCP: f64 = 0.055;

/// Longest tool offset accepted: a gripper a metre off the flange is a typo, not a tool.
const MAX_TOOL_OFFSET: f64 = 1.0;

/// Where the tool centre point lies in the flange frame, metres (`X,Y,Z` on the command line).
///
/// A URDF that ends at the flange has no point between the fingers, so IK and the grasp would
/// put the flange where the fingers should be; this offset says where the fingers are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolOffset(pub Vector3<f64>);

/// Text that is not a tool offset.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tool offset '{text}': {reason}")]
pub struct ToolOffsetError {
    pub text: String,
    pub reason: String,
}

impl std::str::FromStr for ToolOffset {
    type Err = ToolOffsetError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fail = |reason: String| ToolOffsetError {
            text: s.to_owned(),
            reason,
        };
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [x, y, z] = parts.as_slice() else {
            return Err(fail(format!(
                "expected three comma-separated numbers X,Y,Z in metres, got {} field(s)",
                parts.len()
            )));
        };
        let mut v = [0.0; 3];
        for (out, (axis, text)) in v.iter_mut().zip([("X", x), ("Y", y), ("Z", z)]) {
            *out = text
                .parse::<f64>()
                .ok()
                .filter(|f| f.is_finite())
                .ok_or_else(|| fail(format!("{axis} '{text}' is not a finite number")))?;
        }
        let v = Vector3::from(v);
        if v.norm() > MAX_TOOL_OFFSET {
            return Err(fail(format!(
                "{:.3} m from the flange is more than {MAX_TOOL_OFFSET} m (metres, not millimetres?)",
                v.norm()
            )));
        }
        Ok(ToolOffset(v))
    }
}

/// The tool on the arm: which link carries it and, for a bare flange, where its centre is.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ToolSpec {
    /// Link whose frame is the flange (with `offset`) or the tool centre point itself
    /// (without); `None` is the chain's deepest leaf.
    pub tcp_link: Option<String>,
    /// Mount the built-in gripper on that link with its centre point here; `None` takes the
    /// link's frame as the tool centre point (a URDF that models its own gripper).
    pub offset: Option<ToolOffset>,
}

impl Robot {
    /// Loads a URDF file and fits it with `tool`.
    pub fn from_urdf_file_with_tool(
        path: impl AsRef<Path>,
        tool: &ToolSpec,
    ) -> Result<Robot, RobotError> {
        let robot = Self::from_urdf_file(path, tool.tcp_link.as_deref())?;
        Ok(match tool.offset {
            Some(offset) => robot.with_tool(offset),
            None => robot,
        })
    }

    /// This arm with the built-in gripper mounted on its tip (the flange): the tip moves to the
    /// tool centre point `offset` away in the flange frame, with the flange's orientation, and
    /// the palm is added to the last body. The fingers belong to the world, placed about the
    /// tip, so IK, the grasp and the release all act at the tool centre point.
    pub fn with_tool(mut self, offset: ToolOffset) -> Robot {
        self.tip *= Translation3::from(offset.0);
        let palm = self.tip * Translation3::new(0.0, 0.0, -PALM_BEHIND_TCP);
        if let Some(last) = self.bodies.last_mut() {
            last.shapes.push(BodyShape {
                link: format!("{}+gripper", self.tip_link),
                origin: palm,
                geom: Geom::Box { half: PALM_HALF },
            });
        }
        self
    }
}

fn geom_from_urdf(
    g: &urdf_rs::Geometry,
    link: &str,
    path: &Path,
    base_dir: Option<&Path>,
) -> Result<Geom, RobotError> {
    let bad = |what: &str| RobotError::Structure {
        path: path.to_owned(),
        message: format!("link '{link}': {what}"),
    };
    let positive = |v: f64| v.is_finite() && v > 0.0;
    Ok(match g {
        urdf_rs::Geometry::Box { size } => {
            if !size.iter().all(|&v| positive(v)) {
                return Err(bad(&format!("box size {:?} must be positive", size.0)));
            }
            Geom::Box {
                half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
            }
        }
        urdf_rs::Geometry::Cylinder { radius, length } => {
            if !positive(*radius) || !positive(*length) {
                return Err(bad("cylinder radius and length must be positive"));
            }
            Geom::Cylinder {
                radius: *radius,
                half_length: length / 2.0,
            }
        }
        urdf_rs::Geometry::Capsule { radius, length } => {
            if !positive(*radius) || !positive(*length) {
                return Err(bad("capsule radius and length must be positive"));
            }
            Geom::Capsule {
                radius: *radius,
                half_length: length / 2.0,
            }
        }
        urdf_rs::Geometry::Sphere { radius } => {
            if !positive(*radius) {
                return Err(bad("sphere radius must be positive"));
            }
            Geom::Sphere { radius: *radius }
        }
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
            let mesh_err = |message: String| RobotError::Mesh {
                path: path.to_owned(),
                link: link.to_owned(),
                mesh: filename.clone(),
                message,
            };
            let file = resolve_mesh(filename, base_dir)
                .ok_or_else(|| mesh_err("file not found".into()))?;
            let mut points = load_mesh_points(&file).map_err(mesh_err)?;
            if points.len() < 4 {
                return Err(mesh_err(format!("only {} vertices", points.len())));
            }
            for p in &mut points {
                for k in 0..3 {
                    p[k] *= scale[k];
                }
            }
            Geom::Mesh { points }
        }
    })
}

/// Finds a mesh named `package://pkg/rest`, `file:///abs` or a relative path.
fn resolve_mesh(name: &str, base_dir: Option<&Path>) -> Option<PathBuf> {
    let base = base_dir.unwrap_or(Path::new("."));
    if let Some(abs) = name.strip_prefix("file://") {
        let p = PathBuf::from(abs);
        return p.exists().then_some(p);
    }
    if let Some(rest) = name.strip_prefix("package://") {
        // Without a ROS package index, look for `pkg/rest` and `rest` in the URDF's folder
        // and its ancestors.
        let without_pkg = rest.split_once('/').map(|(_, r)| r).unwrap_or(rest);
        for dir in base.ancestors() {
            for cand in [dir.join(rest), dir.join(without_pkg)] {
                if cand.exists() {
                    return Some(cand);
                }
            }
        }
        return None;
    }
    let p = Path::new(name);
    let p = if p.is_absolute() {
        p.to_owned()
    } else {
        base.join(p)
    };
    p.exists().then_some(p)
}

fn load_mesh_points(file: &Path) -> Result<Vec<[f64; 3]>, String> {
    let ext = file
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "stl" => {
            let mut f = std::fs::File::open(file).map_err(|e| e.to_string())?;
            let mesh = stl_io::read_stl(&mut f).map_err(|e| format!("bad STL: {e}"))?;
            Ok(mesh
                .vertices
                .iter()
                .map(|v| [v[0] as f64, v[1] as f64, v[2] as f64])
                .collect())
        }
        "obj" => {
            let (models, _) = tobj::load_obj(file, &tobj::LoadOptions::default())
                .map_err(|e| format!("bad OBJ: {e}"))?;
            Ok(models
                .iter()
                .flat_map(|m| {
                    m.mesh
                        .positions
                        .chunks_exact(3)
                        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
                        .collect::<Vec<_>>()
                })
                .collect())
        }
        other => Err(format!(
            "unsupported mesh format '.{other}' (use STL or OBJ, or a primitive)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iiwa_offsets_match_the_published_kinematics() {
        let r = Robot::iiwa14();
        assert_eq!(r.dof(), 7);
        assert_eq!(r.tip_link, "tcp");
        let poses = r.body_poses(&Isometry3::identity(), &[0.0; 7]);
        // Body i+1 sits at joint i+1.
        let z = |i: usize| poses[i].translation.z;
        assert!((z(2) - 0.36).abs() < 1e-9, "J2 at {}", z(2));
        assert!((z(4) - z(2) - 0.42).abs() < 1e-9);
        assert!((z(6) - z(4) - 0.40).abs() < 1e-9);
        let flange = z(7) + 0.045;
        assert!((flange - z(6) - 0.126).abs() < 1e-9);
        let tip = r.tip_pose(&Isometry3::identity(), &[0.0; 7]);
        assert!((tip.translation.z - (flange + 0.07)).abs() < 1e-9);
        let deg: Vec<f64> = r
            .upper_limits()
            .iter()
            .map(|v| v.to_degrees().round())
            .collect();
        assert_eq!(deg, vec![170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]);
        // The gripper palm is folded into the last body.
        assert!(r.bodies[7].shapes.iter().any(|s| s.link == "gripper_base"));
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let r = Robot::iiwa14();
        let base = Isometry3::translation(-0.6, 0.0, 0.0);
        let q = [0.3, 0.5, -0.2, -1.2, 0.4, 0.9, -0.7];
        let (tip, jac) = r.jacobian(&base, &q);
        let h = 1e-6;
        for i in 0..7 {
            let mut qp = q;
            qp[i] += h;
            let tp = r.tip_pose(&base, &qp);
            let dv = (tp.translation.vector - tip.translation.vector) / h;
            let dr = (tp.rotation * tip.rotation.inverse()).scaled_axis() / h;
            for k in 0..3 {
                assert!((dv[k] - jac[(k, i)]).abs() < 1e-4, "lin {i},{k}");
                assert!((dr[k] - jac[(k + 3, i)]).abs() < 1e-4, "ang {i},{k}");
            }
        }
    }

    const TWO_LINK: &str = r#"<robot name="two">
      <link name="a"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
      <link name="b"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
      <link name="c"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/>
        <origin xyz="0 0 0.2"/><axis xyz="1 0 0"/><limit lower="0" upper="0.1" effort="1" velocity="1"/></joint>
    </robot>"#;

    #[test]
    fn loads_other_serial_chains() {
        let r = Robot::from_urdf_str(TWO_LINK, None, None).unwrap();
        assert_eq!(r.dof(), 2);
        assert_eq!(r.joints[1].kind, JointKind::Prismatic);
        let tip = r.tip_pose(&Isometry3::identity(), &[0.0, 0.05]);
        assert!((tip.translation.vector - Vector3::new(0.05, 0.0, 0.3)).norm() < 1e-12);
    }

    #[test]
    fn bad_urdfs_give_clear_errors() {
        let cases = [
            ("<robot name=\"x\"><link name=\"a\"/>", "not a valid URDF"),
            (
                &TWO_LINK.replace("<child link=\"c\"/>", "<child link=\"zz\"/>"),
                "names child link 'zz', which does not exist",
            ),
            (
                &TWO_LINK.replace(
                    "<limit lower=\"-1\" upper=\"1\"",
                    "<limit lower=\"0\" upper=\"0\"",
                ),
                "joint 'j1' has no usable <limit>",
            ),
            (
                &TWO_LINK.replace("type=\"revolute\"", "type=\"floating\""),
                "type Floating",
            ),
            (
                &TWO_LINK.replace("<sphere radius=\"0.05\"/>", "<mesh filename=\"nope.stl\"/>"),
                "mesh 'nope.stl': file not found",
            ),
            (
                &TWO_LINK.replace("<link name=\"c\"/>", "<link name=\"c\"/><link name=\"d\"/>"),
                "more than one root link",
            ),
        ];
        for (text, want) in cases {
            let err = Robot::from_urdf_str(text, None, None)
                .unwrap_err()
                .to_string();
            assert!(err.contains(want), "expected '{want}' in: {err}");
        }
    }

    #[test]
    fn loads_stl_and_obj_meshes() {
        let dir = tempfile::tempdir().unwrap();
        let obj = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n";
        std::fs::write(dir.path().join("m.obj"), obj).unwrap();
        let stl = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 0 1\nendloop\nendfacet\nendsolid t\n";
        std::fs::write(dir.path().join("m.stl"), stl).unwrap();
        for (name, scale) in [("m.obj", "1 1 1"), ("package://pkg/m.stl", "0.1 0.1 0.1")] {
            let text = TWO_LINK.replace(
                "<sphere radius=\"0.05\"/>",
                &format!("<mesh filename=\"{name}\" scale=\"{scale}\"/>"),
            );
            let file = dir.path().join("r.urdf");
            std::fs::write(&file, text).unwrap();
            let r = Robot::from_urdf_file(&file, None).unwrap();
            match &r.bodies[1].shapes[0].geom {
                Geom::Mesh { points } => {
                    let max = points.iter().map(|p| p[0]).fold(0.0, f64::max);
                    assert!((max - 0.1).abs() < 1e-6, "{name}: {max}");
                }
                g => panic!("{g:?}"),
            }
        }
    }
}
