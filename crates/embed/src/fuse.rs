//! One object's 3D centroid fused from several fixed cameras.
//!
//! Every camera that sees the object measures a centroid from its own visible mask and depth
//! ([`crate::centroid`]). Expressed in the common world frame (each camera's recorded
//! `world_from_camera` pose) they estimate the same point, each with an error that grows as
//! less of the object is in view: a sliver of a mask behind an occluder gives a point on the
//! visible edge, or the amodal box's ray, not the centre. The fused centroid is therefore the
//! mean of the views' centroids weighted by how much of the object each one sees: its visible
//! mask pixels times the perception's score for the detection (1 for segmentation truth). A
//! view that sees nothing of the object adds nothing, so an object hidden from the main camera
//! is still measured wherever a side camera sees it.
//!
//! Where a single view measures the object its centroid is returned unchanged (no arithmetic
//! at all), so a one-camera state is bit-identical to the state without fusion.

use crate::centroid::{CentroidFrame, CentroidSource};
use dreamitate_core::Camera;

/// What one view measured of one object, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCentroid {
    /// World-frame centroid (metres).
    pub centroid: [f64; 3],
    /// Pixels of the object's visible mask in this view.
    pub pixels: usize,
    /// The perception's score of the detection (its trust), 0..=1.
    pub score: f32,
    /// How this view's centroid was measured.
    pub source: CentroidSource,
}

impl ViewCentroid {
    /// The view's weight in the fused mean: visible pixels times the score (a negative or
    /// non-finite score counts as no trust at all).
    pub fn weight(&self) -> f64 {
        let score = f64::from(self.score);
        if score.is_finite() && score > 0.0 {
            self.pixels as f64 * score
        } else {
            0.0
        }
    }
}

/// The fused measurement of one object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedCentroid {
    /// World-frame centroid (metres).
    pub centroid: [f64; 3],
    /// The heaviest contributing view's source (what the centroid mostly rests on).
    pub source: CentroidSource,
    /// The highest score among the contributing views: the detection the fused measurement
    /// can be trusted as much as.
    pub score: f32,
    /// Index (into the slice given to [`fuse`]) of the heaviest contributing view.
    pub main: usize,
    /// Number of views that contributed.
    pub views: usize,
}

/// The weighted mean of the views that measured the object (`None` entries did not), or
/// `None` where no view measured it with a positive weight. A single contributing view's
/// centroid is returned exactly as it was measured.
pub fn fuse(views: &[Option<ViewCentroid>]) -> Option<FusedCentroid> {
    let contributing: Vec<(usize, &ViewCentroid, f64)> = views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.as_ref().map(|v| (i, v, v.weight())))
        .filter(|&(_, v, w)| w > 0.0 && v.centroid.iter().all(|c| c.is_finite()))
        .collect();
    let &(main, heaviest, _) = contributing
        .iter()
        .max_by(|a, b| a.2.total_cmp(&b.2).then(b.0.cmp(&a.0)))?;
    let score = contributing
        .iter()
        .map(|&(_, v, _)| v.score)
        .fold(f32::NEG_INFINITY, f32::max);
    let centroid = if contributing.len() == 1 {
        heaviest.centroid
    } else {
        let total: f64 = contributing.iter().map(|&(_, _, w)| w).sum();
        [0, 1, 2].map(|a| {
            contributing
                .iter()
                .map(|&(_, v, w)| v.centroid[a] * w)
                .sum::<f64>()
                / total
        })
    };
    Some(FusedCentroid {
        centroid,
        source: heaviest.source,
        score,
        main,
        views: contributing.len(),
    })
}

/// A centroid measured in `frame` through `camera`, in the world frame.
pub fn to_world(centroid: [f64; 3], frame: CentroidFrame, camera: &Camera) -> [f64; 3] {
    match frame {
        CentroidFrame::World => centroid,
        CentroidFrame::Camera => camera.pose.transform_point(centroid),
    }
}

/// A world-frame centroid expressed in `frame` of `camera` (the main camera's, where φ is in
/// the camera frame).
pub fn from_world(centroid: [f64; 3], frame: CentroidFrame, camera: &Camera) -> [f64; 3] {
    match frame {
        CentroidFrame::World => centroid,
        CentroidFrame::Camera => camera.pose.inverse().transform_point(centroid),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Intrinsics, Pose};

    fn view(centroid: [f64; 3], pixels: usize, score: f32) -> Option<ViewCentroid> {
        Some(ViewCentroid {
            centroid,
            pixels,
            score,
            source: CentroidSource::VisibleMask,
        })
    }

    #[test]
    fn weights_follow_visible_pixels_and_trust() {
        // 300 visible pixels at x = 0.1, 100 at x = 0.5: the mean sits a quarter of the way.
        let f = fuse(&[
            view([0.1, 0.0, 0.0], 300, 1.0),
            view([0.5, 0.0, 0.0], 100, 1.0),
        ])
        .unwrap();
        assert!((f.centroid[0] - 0.2).abs() < 1e-12, "{:?}", f.centroid);
        assert_eq!((f.main, f.views), (0, 2));
        // Swap the pixel counts and the mean moves to three quarters.
        let f = fuse(&[
            view([0.1, 0.0, 0.0], 100, 1.0),
            view([0.5, 0.0, 0.0], 300, 1.0),
        ])
        .unwrap();
        assert!((f.centroid[0] - 0.4).abs() < 1e-12, "{:?}", f.centroid);
        assert_eq!(f.main, 1);
        // The same pixels but a third of the trust: the views weigh equally.
        let f = fuse(&[
            view([0.1, 0.0, 0.0], 300, 1.0 / 3.0),
            view([0.5, 0.0, 0.0], 100, 1.0),
        ])
        .unwrap();
        assert!((f.centroid[0] - 0.3).abs() < 1e-6, "{:?}", f.centroid);
        assert_eq!(f.score, 1.0);
        // A view without pixels or without trust adds nothing.
        let f = fuse(&[
            view([0.1, 0.0, 0.0], 0, 1.0),
            view([0.5, 0.2, 0.1], 50, 0.9),
        ])
        .unwrap();
        assert_eq!(f.centroid, [0.5, 0.2, 0.1]);
        let f = fuse(&[
            view([0.1, 0.0, 0.0], 90, -1.0),
            view([0.5, 0.2, 0.1], 50, 0.9),
        ])
        .unwrap();
        assert_eq!(f.centroid, [0.5, 0.2, 0.1]);
        assert!(fuse(&[None, view([0.1, 0.0, 0.0], 0, 1.0)]).is_none());
        assert!(fuse(&[]).is_none());
    }

    #[test]
    fn one_view_is_returned_bit_for_bit() {
        // 0.1 * 7 / 7 is not 0.1 in floating point; fusion must not do that arithmetic.
        let c = [0.1, 0.2 + 1e-17, 0.30000000000000004];
        for score in [1.0, 0.37] {
            let f = fuse(&[None, view(c, 7, score)]).unwrap();
            assert_eq!(f.centroid, c);
            assert_eq!((f.main, f.views, f.score), (1, 1, score));
        }
    }

    #[test]
    fn camera_frame_centroids_go_through_the_world_and_back() {
        let cam = Camera {
            intrinsics: Intrinsics::from_fov_y(32, 24, 60.0),
            pose: Pose::look_at([0.8, 0.3, 0.6], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let p = [0.05, -0.02, 0.9];
        let w = to_world(p, CentroidFrame::Camera, &cam);
        assert_eq!(w, cam.pose.transform_point(p));
        let back = from_world(w, CentroidFrame::Camera, &cam);
        assert!((0..3).all(|a| (back[a] - p[a]).abs() < 1e-12), "{back:?}");
        assert_eq!(to_world(p, CentroidFrame::World, &cam), p);
        assert_eq!(from_world(p, CentroidFrame::World, &cam), p);
    }
}
