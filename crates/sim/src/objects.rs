//! Tabletop objects: their shapes as rapier colliders, mass, friction and appearance.
//!
//! Every object is one rigid body with one collider, so one [`Appearance`] (and its texture's
//! local frame) covers the whole object. Concave objects are compounds of convex parts: the
//! bowl is a floor disc plus a ring of flared wall plates, the ring (a torus) a loop of capsules.
//! Each object's local frame has z up; its origin is where [`ObjectShape::rest_height`] says,
//! so success tests can read heights straight from the body pose.

use crate::render::{Appearance, Texture};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::{SharedShape, Vector};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Geometry of an object, in metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ObjectShape {
    /// A cube of side `size`; origin at its centre.
    Cube { size: f64 },
    /// A box of half extents `half`; origin at its centre.
    Box { half: [f64; 3] },
    /// An upright cylinder; origin at its centre.
    Cylinder { radius: f64, height: f64 },
    /// An open bowl: floor of inner radius `radius`, walls of thickness `wall` flared outwards
    /// by `flare_deg` up to height `height`; origin at the centre of the floor's underside.
    Bowl {
        radius: f64,
        height: f64,
        wall: f64,
        flare_deg: f64,
    },
    /// A torus of centre-line radius `major` and tube radius `minor`; origin at its centre.
    Ring { major: f64, minor: f64 },
    /// A pole of radius `radius` and height `height` standing on a disc of `base_radius` ×
    /// `base_height`; origin at the centre of the disc's underside.
    Tower {
        radius: f64,
        height: f64,
        base_radius: f64,
        base_height: f64,
    },
}

/// Wall plates of the bowl and capsules of the ring: enough that the silhouettes read as round
/// at 320×240 and a cube cannot slip between plates.
const BOWL_SEGMENTS: usize = 20;
const RING_SEGMENTS: usize = 20;

fn iso(t: [f64; 3], r: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), r)
}

/// nalgebra isometry → rapier pose (f32).
pub fn to_pose(i: &Isometry3<f64>) -> rapier3d::math::Pose {
    let t = i.translation.vector;
    let q = i.rotation.quaternion();
    rapier3d::math::Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        rapier3d::math::Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32)
            .normalize(),
    )
}

/// rapier pose (f32) → nalgebra isometry.
pub fn from_pose(p: &rapier3d::math::Pose) -> Isometry3<f64> {
    let t = p.translation;
    let q = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}

/// Sides of the polygonal prisms that stand in for flat cylinders.
const PRISM_SIDES: usize = 32;

/// An upright `PRISM_SIDES`-gon prism around the local z axis (round parts that stand upright).
pub fn prism(radius: f64, half_height: f64) -> SharedShape {
    let mut pts = Vec::with_capacity(2 * PRISM_SIDES);
    for k in 0..PRISM_SIDES {
        let a = 2.0 * PI * (k as f64 + 0.5) / PRISM_SIDES as f64;
        // Circumscribe the circle, so the prism is never thinner than the nominal cylinder.
        let r = radius / (PI / PRISM_SIDES as f64).cos();
        for z in [-half_height, half_height] {
            pts.push(Vector::new(
                (r * a.cos()) as f32,
                (r * a.sin()) as f32,
                z as f32,
            ));
        }
    }
    SharedShape::convex_hull(&pts).expect("a prism has a proper hull")
}

/// A wide flat disc of thickness `2 half_height` centred at height `z`, as boxes: four squares
/// inscribed in its circle, turned by 22.5° each, and a ring of tiles along the rim.
///
/// Why not a cylinder or a polygonal prism: face-on-face contact of a wide thin round convex
/// shape with a box comes out of rapier's general convex contact generator with too few points,
/// so a bowl rocks onto a tilt of a few degrees and a cube dropped in sinks into its floor.
/// Box–box contacts get full manifolds.
fn flat_disc(radius: f64, half_height: f64, z: f64) -> Vec<(Isometry3<f64>, SharedShape)> {
    let side = radius * std::f64::consts::FRAC_1_SQRT_2;
    let mut parts: Vec<_> = (0..4)
        .map(|k| {
            (
                iso(
                    [0.0, 0.0, z],
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), k as f64 * PI / 8.0),
                ),
                SharedShape::cuboid(side as f32, side as f32, half_height as f32),
            )
        })
        .collect();
    // The squares reach 0.85 r everywhere; a ring of flat tiles fills the rest to the rim.
    let width = 0.2 * radius;
    let half_chord = radius * (PI / RIM_TILES as f64).tan() * 1.05;
    for k in 0..RIM_TILES {
        let a = 2.0 * PI * k as f64 / RIM_TILES as f64;
        let r = radius - width / 2.0;
        parts.push((
            iso(
                [r * a.cos(), r * a.sin(), z],
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a),
            ),
            SharedShape::cuboid((width / 2.0) as f32, half_chord as f32, half_height as f32),
        ));
    }
    parts
}

/// Tiles around the rim of a flat disc.
const RIM_TILES: usize = 24;

/// A rapier cylinder is along y; URDF and our objects want z.
pub fn z_up() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 2.0)
}

impl ObjectShape {
    /// Convex parts in the object's local frame.
    pub fn parts(&self) -> Vec<(Isometry3<f64>, SharedShape)> {
        match *self {
            ObjectShape::Cube { size } => {
                let h = (size / 2.0) as f32;
                vec![(Isometry3::identity(), SharedShape::cuboid(h, h, h))]
            }
            ObjectShape::Box { half } => vec![(
                Isometry3::identity(),
                SharedShape::cuboid(half[0] as f32, half[1] as f32, half[2] as f32),
            )],
            ObjectShape::Cylinder { radius, height } => {
                vec![(Isometry3::identity(), prism(radius, height / 2.0))]
            }
            ObjectShape::Bowl {
                radius,
                height,
                wall,
                flare_deg,
            } => {
                let flare = flare_deg.to_radians();
                let mut parts = flat_disc(radius + wall, wall / 2.0, wall / 2.0);
                // Each plate leans outwards by `flare`; its inner face starts at the floor's
                // rim. Plates are sized for the wider top, so they overlap lower down.
                let slant = (height - wall) / flare.cos();
                let top_radius = radius + (height - wall) * flare.tan() + wall;
                let half_chord = top_radius * (PI / BOWL_SEGMENTS as f64).tan() * 1.05;
                for k in 0..BOWL_SEGMENTS {
                    let a = 2.0 * PI * k as f64 / BOWL_SEGMENTS as f64;
                    let mid_r = radius + wall / 2.0 * flare.cos() + slant / 2.0 * flare.sin();
                    let mid_z = wall + slant / 2.0 * flare.cos() - wall / 2.0 * flare.sin();
                    let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
                        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), flare);
                    parts.push((
                        iso([mid_r * a.cos(), mid_r * a.sin(), mid_z], rot),
                        SharedShape::cuboid(
                            (wall / 2.0) as f32,
                            half_chord as f32,
                            (slant / 2.0) as f32,
                        ),
                    ));
                }
                parts
            }
            ObjectShape::Ring { major, minor } => (0..RING_SEGMENTS)
                .map(|k| {
                    let a0 = 2.0 * PI * k as f64 / RING_SEGMENTS as f64;
                    let a1 = 2.0 * PI * (k + 1) as f64 / RING_SEGMENTS as f64;
                    let p = |a: f64| {
                        Vector::new((major * a.cos()) as f32, (major * a.sin()) as f32, 0.0)
                    };
                    (
                        Isometry3::identity(),
                        SharedShape::capsule(p(a0), p(a1), minor as f32),
                    )
                })
                .collect(),
            ObjectShape::Tower {
                radius,
                height,
                base_radius,
                base_height,
            } => {
                let mut parts = flat_disc(base_radius, base_height / 2.0, base_height / 2.0);
                parts.push((
                    iso([0.0, 0.0, base_height + height / 2.0], z_up()),
                    SharedShape::cylinder((height / 2.0) as f32, radius as f32),
                ));
                parts
            }
        }
    }

    /// One shape for the whole object (a compound where it has several parts).
    pub fn shared_shape(&self) -> SharedShape {
        let mut parts = self.parts();
        if parts.len() == 1 && parts[0].0 == Isometry3::identity() {
            return parts.remove(0).1;
        }
        SharedShape::compound(parts.iter().map(|(i, s)| (to_pose(i), s.clone())).collect())
    }

    /// Height of the local origin above the table when the object stands upright on it.
    pub fn rest_height(&self) -> f64 {
        match *self {
            ObjectShape::Cube { size } => size / 2.0,
            ObjectShape::Box { half } => half[2],
            ObjectShape::Cylinder { height, .. } => height / 2.0,
            ObjectShape::Bowl { .. } | ObjectShape::Tower { .. } => 0.0,
            ObjectShape::Ring { minor, .. } => minor,
        }
    }

    /// Overall height when upright.
    pub fn height(&self) -> f64 {
        match *self {
            ObjectShape::Cube { size } => size,
            ObjectShape::Box { half } => 2.0 * half[2],
            ObjectShape::Cylinder { height, .. } => height,
            ObjectShape::Bowl { height, .. } => height,
            ObjectShape::Ring { minor, .. } => 2.0 * minor,
            ObjectShape::Tower {
                height,
                base_height,
                ..
            } => height + base_height,
        }
    }

    /// The centre of the object's upright bounding box in its local frame: the origin for
    /// shapes centred on it, half the height above the base for a bowl or a tower (whose
    /// origin is on the table). A centroid estimated from the depth image aims at the middle of
    /// the object's volume, so this, not the origin, is what it should be measured against.
    pub fn volume_centre(&self) -> [f64; 3] {
        [0.0, 0.0, self.height() / 2.0 - self.rest_height()]
    }

    /// Radius of the smallest upright cylinder around the origin that holds the footprint.
    pub fn footprint_radius(&self) -> f64 {
        match *self {
            ObjectShape::Cube { size } => size / 2.0 * 2f64.sqrt(),
            ObjectShape::Box { half } => half[0].hypot(half[1]),
            ObjectShape::Cylinder { radius, .. } => radius,
            ObjectShape::Bowl {
                radius,
                height,
                wall,
                flare_deg,
            } => radius + wall * 2.0 + height * flare_deg.to_radians().tan(),
            ObjectShape::Ring { major, minor } => major + minor,
            ObjectShape::Tower { base_radius, .. } => base_radius,
        }
    }

    /// Radius of a sphere about [`ObjectShape::volume_centre`] that holds the whole object
    /// (the upright footprint cylinder's corner): what a screen must cover to hide it.
    pub fn bounding_radius(&self) -> f64 {
        self.footprint_radius().hypot(self.height() / 2.0)
    }

    /// Every length multiplied by `s`.
    pub fn scaled(&self, s: f64) -> ObjectShape {
        match *self {
            ObjectShape::Cube { size } => ObjectShape::Cube { size: size * s },
            ObjectShape::Box { half } => ObjectShape::Box {
                half: half.map(|h| h * s),
            },
            ObjectShape::Cylinder { radius, height } => ObjectShape::Cylinder {
                radius: radius * s,
                height: height * s,
            },
            ObjectShape::Bowl {
                radius,
                height,
                wall,
                flare_deg,
            } => ObjectShape::Bowl {
                radius: radius * s,
                height: height * s,
                wall: wall * s,
                flare_deg,
            },
            ObjectShape::Ring { major, minor } => ObjectShape::Ring {
                major: major * s,
                minor: minor * s,
            },
            ObjectShape::Tower {
                radius,
                height,
                base_radius,
                base_height,
            } => ObjectShape::Tower {
                radius: radius * s,
                height: height * s,
                base_radius: base_radius * s,
                base_height: base_height * s,
            },
        }
    }

    /// Inner radius at the rim (bowl only).
    pub fn rim_radius(&self) -> Option<f64> {
        match *self {
            ObjectShape::Bowl {
                radius,
                height,
                wall,
                flare_deg,
            } => Some(radius + (height - wall) * flare_deg.to_radians().tan()),
            _ => None,
        }
    }
}

/// What an object is for: recorded and labelled either way, but only task objects take part in
/// the success test and the demonstrator's plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Task,
    Distractor,
    /// Stands between the camera and the task objects (fixed, so the arm cannot knock it over).
    Occluder,
}

/// Everything needed to put an object into the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    pub label: String,
    pub shape: ObjectShape,
    /// Linear RGB, 0..1.
    pub colour: [f32; 3],
    pub texture: Texture,
    /// kg/m³.
    pub density: f64,
    pub friction: f64,
    pub role: Role,
}

impl ObjectSpec {
    pub fn new(label: &str, shape: ObjectShape, colour: [f32; 3]) -> Self {
        Self {
            label: label.to_owned(),
            shape,
            colour,
            texture: Texture::Plain,
            density: 500.0,
            friction: 0.6,
            role: Role::Task,
        }
    }

    pub fn with_texture(mut self, t: Texture) -> Self {
        self.texture = t;
        self
    }

    pub fn with_density(mut self, d: f64) -> Self {
        self.density = d;
        self
    }

    pub fn with_role(mut self, r: Role) -> Self {
        self.role = r;
        self
    }

    pub fn appearance(&self, instance_id: u16) -> Appearance {
        Appearance {
            instance_id,
            colour: self.colour,
            texture: self.texture,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_conversion_round_trips() {
        let i = iso(
            [0.1, -0.2, 0.3],
            UnitQuaternion::from_euler_angles(0.3, -0.5, 1.2),
        );
        let back = from_pose(&to_pose(&i));
        assert!((back.translation.vector - i.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&i.rotation) < 1e-6);
    }

    #[test]
    fn bowl_rim_is_wider_than_its_floor() {
        let b = ObjectShape::Bowl {
            radius: 0.055,
            height: 0.05,
            wall: 0.006,
            flare_deg: 15.0,
        };
        let rim = b.rim_radius().unwrap();
        assert!(rim > 0.055 && rim < b.footprint_radius());
        assert_eq!(b.parts().len(), BOWL_SEGMENTS + 4 + RIM_TILES);
    }

    #[test]
    fn volume_centre_is_the_middle_of_the_colliders_bounding_box() {
        let shapes = [
            ObjectShape::Cube { size: 0.05 },
            ObjectShape::Cylinder {
                radius: 0.03,
                height: 0.08,
            },
            ObjectShape::Bowl {
                radius: 0.055,
                height: 0.05,
                wall: 0.006,
                flare_deg: 15.0,
            },
            ObjectShape::Ring {
                major: 0.04,
                minor: 0.01,
            },
            ObjectShape::Tower {
                radius: 0.01,
                height: 0.12,
                base_radius: 0.04,
                base_height: 0.01,
            },
        ];
        for shape in shapes {
            let aabb = shape.shared_shape().compute_local_aabb();
            let c = shape.volume_centre();
            let mid = |a: usize| 0.5 * (aabb.mins[a] + aabb.maxs[a]) as f64;
            assert!((c[2] - mid(2)).abs() < 1e-4, "{shape:?}: {c:?} vs {aabb:?}");
            assert!(mid(0).hypot(mid(1)) < 2e-3, "{shape:?}: {aabb:?}");
        }
        let bowl = ObjectShape::Bowl {
            radius: 0.055,
            height: 0.05,
            wall: 0.006,
            flare_deg: 15.0,
        };
        assert_eq!(bowl.volume_centre(), [0.0, 0.0, 0.025]);
    }
}
