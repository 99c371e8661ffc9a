//! Binary masks over an image grid.

use crate::bbox::BBox;
use crate::error::{CoreError, Result};

/// A binary mask, row-major, one byte per pixel (0 or 1) so it can be handed to image tools
/// and COCO RLE encoders without repacking.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl Mask {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; (width as usize) * (height as usize)],
        }
    }

    /// From row-major bytes; any non-zero byte is foreground.
    pub fn from_raw(width: u32, height: u32, data: Vec<u8>) -> Result<Self> {
        if data.len() != (width as usize) * (height as usize) {
            return Err(CoreError::Data(format!(
                "mask of {width}x{height} needs {} values, got {}",
                width as usize * height as usize,
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            data: data.into_iter().map(|v| u8::from(v != 0)).collect(),
        })
    }

    pub fn from_fn(width: u32, height: u32, f: impl Fn(u32, u32) -> bool) -> Self {
        let mut m = Self::new(width, height);
        for y in 0..height {
            for x in 0..width {
                if f(x, y) {
                    m.set(x, y, true);
                }
            }
        }
        m
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Row-major bytes, 0 or 1.
    pub fn as_raw(&self) -> &[u8] {
        &self.data
    }

    pub fn get(&self, x: u32, y: u32) -> bool {
        self.data[(y as usize) * (self.width as usize) + x as usize] != 0
    }

    pub fn set(&mut self, x: u32, y: u32, value: bool) {
        self.data[(y as usize) * (self.width as usize) + x as usize] = u8::from(value);
    }

    /// Number of foreground pixels.
    pub fn area(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }

    pub fn is_empty(&self) -> bool {
        self.data.iter().all(|&v| v == 0)
    }

    /// Tight box around the foreground, or `None` for an empty mask.
    pub fn bbox(&self) -> Option<BBox> {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0u32, 0u32);
        for y in 0..self.height {
            for x in 0..self.width {
                if self.get(x, y) {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                }
            }
        }
        (x0 != u32::MAX)
            .then(|| BBox::from_corners(x0 as f32, y0 as f32, (x1 + 1) as f32, (y1 + 1) as f32))
    }

    fn check_same_size(&self, other: &Mask) -> Result<()> {
        if self.width != other.width || self.height != other.height {
            return Err(CoreError::Data(format!(
                "mask sizes differ: {}x{} vs {}x{}",
                self.width, self.height, other.width, other.height
            )));
        }
        Ok(())
    }

    pub fn intersection_area(&self, other: &Mask) -> Result<usize> {
        self.check_same_size(other)?;
        Ok(self
            .data
            .iter()
            .zip(&other.data)
            .filter(|(a, b)| **a != 0 && **b != 0)
            .count())
    }

    /// Intersection over union; 0 when both are empty.
    pub fn iou(&self, other: &Mask) -> Result<f64> {
        let inter = self.intersection_area(other)?;
        let union = self.area() + other.area() - inter;
        Ok(if union == 0 {
            0.0
        } else {
            inter as f64 / union as f64
        })
    }

    /// Pixels in `self` and not in `other` (e.g. what an occluder leaves visible).
    pub fn subtract(&self, other: &Mask) -> Result<Mask> {
        self.check_same_size(other)?;
        Ok(Mask {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(a, b)| u8::from(*a != 0 && *b == 0))
                .collect(),
        })
    }

    pub fn union(&self, other: &Mask) -> Result<Mask> {
        self.check_same_size(other)?;
        Ok(Mask {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(a, b)| u8::from(*a != 0 || *b != 0))
                .collect(),
        })
    }

    /// Iterator over foreground pixel coordinates.
    pub fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let w = self.width as usize;
        self.data
            .iter()
            .enumerate()
            .filter(|(_, v)| **v != 0)
            .map(move |(i, _)| ((i % w) as u32, (i / w) as u32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bbox_area_and_iou() {
        let a = Mask::from_fn(10, 10, |x, y| (2..5).contains(&x) && (3..7).contains(&y));
        assert_eq!(a.area(), 12);
        assert_eq!(a.bbox(), Some(BBox::new(2.0, 3.0, 3.0, 4.0)));
        let b = Mask::from_fn(10, 10, |x, _| x < 4);
        let inter = a.intersection_area(&b).unwrap();
        assert_eq!(inter, 8);
        let iou = a.iou(&b).unwrap();
        assert!((iou - 8.0 / (12.0 + 40.0 - 8.0)).abs() < 1e-12);
        assert_eq!(Mask::new(4, 4).bbox(), None);
    }

    #[test]
    fn subtract_and_union_partition() {
        let a = Mask::from_fn(8, 8, |x, _| x < 5);
        let b = Mask::from_fn(8, 8, |x, _| x >= 3);
        let visible = a.subtract(&b).unwrap();
        assert_eq!(visible.area() + b.area(), a.union(&b).unwrap().area());
        assert!(a.iou(&Mask::new(3, 3)).is_err());
    }
}
