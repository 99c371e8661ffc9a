//! Axis-aligned boxes in the COCO convention: `[x, y, width, height]` in pixels.

use serde::{Deserialize, Serialize};

/// An axis-aligned box, top-left corner plus size, in pixels (continuous coordinates: a box
/// covering exactly pixel (0, 0) is `[0, 0, 1, 1]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f32; 4]", into = "[f32; 4]")]
pub struct BBox {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    pub h: f32,
}

impl From<[f32; 4]> for BBox {
    fn from(v: [f32; 4]) -> Self {
        Self {
            x: v[0],
            y: v[1],
            w: v[2],
            h: v[3],
        }
    }
}

impl From<BBox> for [f32; 4] {
    fn from(b: BBox) -> Self {
        [b.x, b.y, b.w, b.h]
    }
}

impl BBox {
    pub fn new(x: f32, y: f32, w: f32, h: f32) -> Self {
        Self { x, y, w, h }
    }

    /// From corners `(x0, y0)`–`(x1, y1)`; a reversed pair gives an empty box.
    pub fn from_corners(x0: f32, y0: f32, x1: f32, y1: f32) -> Self {
        Self {
            x: x0,
            y: y0,
            w: (x1 - x0).max(0.0),
            h: (y1 - y0).max(0.0),
        }
    }

    pub fn x1(&self) -> f32 {
        self.x + self.w
    }

    pub fn y1(&self) -> f32 {
        self.y + self.h
    }

    pub fn area(&self) -> f32 {
        self.w.max(0.0) * self.h.max(0.0)
    }

    pub fn centre(&self) -> [f32; 2] {
        [self.x + 0.5 * self.w, self.y + 0.5 * self.h]
    }

    pub fn is_empty(&self) -> bool {
        self.w <= 0.0 || self.h <= 0.0
    }

    pub fn intersection(&self, other: &BBox) -> BBox {
        BBox::from_corners(
            self.x.max(other.x),
            self.y.max(other.y),
            self.x1().min(other.x1()),
            self.y1().min(other.y1()),
        )
    }

    /// Intersection over union; 0 when both are empty.
    pub fn iou(&self, other: &BBox) -> f32 {
        let inter = self.intersection(other).area();
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// The part of the box inside a `width × height` image.
    pub fn clip(&self, width: u32, height: u32) -> BBox {
        self.intersection(&BBox::new(0.0, 0.0, width as f32, height as f32))
    }

    /// Grown by `margin` times its size on every side (used to pad crops).
    pub fn padded(&self, margin: f32) -> BBox {
        BBox::new(
            self.x - margin * self.w,
            self.y - margin * self.h,
            self.w * (1.0 + 2.0 * margin),
            self.h * (1.0 + 2.0 * margin),
        )
    }

    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.w, self.h]
            .iter()
            .all(|v| v.is_finite())
    }

    /// Finite with a positive width and height: a box there is something to crop or measure
    /// in (a detection clipped at the image border can have none).
    pub fn has_area(&self) -> bool {
        self.is_finite() && self.w > 0.0 && self.h > 0.0
    }

    /// The smallest box holding both.
    pub fn union(&self, other: &BBox) -> BBox {
        BBox::from_corners(
            self.x.min(other.x),
            self.y.min(other.y),
            self.x1().max(other.x1()),
            self.y1().max(other.y1()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn union_holds_both_and_area_needs_a_finite_positive_size() {
        let u = BBox::new(1.0, 2.0, 3.0, 4.0).union(&BBox::new(0.0, 5.0, 2.0, 2.0));
        assert_eq!(u, BBox::new(0.0, 2.0, 4.0, 5.0));
        assert!(u.has_area());
        // A detection's box clipped to nothing at the image border is a miss.
        assert!(!BBox::new(1.0, 1.0, 0.0, 3.0).has_area());
        assert!(!BBox::new(f32::NAN, 1.0, 2.0, 3.0).has_area());
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b = BBox::new(5.0, 0.0, 10.0, 10.0);
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&BBox::new(20.0, 20.0, 1.0, 1.0)), 0.0);
        assert_eq!(a.iou(&a), 1.0);
    }

    #[test]
    fn clip_keeps_inside_part() {
        let b = BBox::new(-5.0, 90.0, 20.0, 40.0).clip(100, 100);
        assert_eq!(b, BBox::new(0.0, 90.0, 15.0, 10.0));
    }

    #[test]
    fn serialises_as_coco_array() {
        let s = serde_json::to_string(&BBox::new(1.0, 2.0, 3.0, 4.0)).unwrap();
        assert_eq!(s, "[1.0,2.0,3.0,4.0]");
    }
}
