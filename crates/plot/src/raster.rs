//! Drawing into an RGB image: anti-aliased thick polylines, translucent fills and bitmap text.

use crate::font;
use image::{Rgb, RgbImage};

/// A clip rectangle in pixels: `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Debug, Clone, Copy)]
pub struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    pub fn new(width: u32, height: u32) -> Canvas {
        Canvas {
            img: RgbImage::from_pixel(width, height, Rgb([255, 255, 255])),
        }
    }

    /// Mixes `colour` into pixel (x, y) with opacity `alpha`; outside the image does nothing.
    pub fn blend(&mut self, x: i64, y: i64, colour: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x >= self.img.width() as i64 || y >= self.img.height() as i64 {
            return;
        }
        let a = alpha.clamp(0.0, 1.0);
        let p = self.img.get_pixel_mut(x as u32, y as u32);
        for (c, &target) in p.0.iter_mut().zip(colour.iter()) {
            *c = (*c as f64 * (1.0 - a) + target as f64 * a).round() as u8;
        }
    }

    pub fn fill_rect(&mut self, r: Rect, colour: [u8; 3], alpha: f64) {
        for y in r.y0.round() as i64..r.y1.round() as i64 {
            for x in r.x0.round() as i64..r.x1.round() as i64 {
                self.blend(x, y, colour, alpha);
            }
        }
    }

    /// Draws a polyline of the given width. Coverage is the maximum over the segments, so the
    /// joints of a line are not drawn twice (which would darken them).
    pub fn polyline(&mut self, points: &[(f64, f64)], width: f64, colour: [u8; 3], clip: Rect) {
        if points.is_empty() {
            return;
        }
        let half = width / 2.0;
        let (x0, y0) = (clip.x0.floor() as i64, clip.y0.floor() as i64);
        let (w, h) = (
            (clip.x1.ceil() as i64 - x0).max(0) as usize,
            (clip.y1.ceil() as i64 - y0).max(0) as usize,
        );
        let mut coverage = vec![0f64; w * h];
        let segments: Vec<((f64, f64), (f64, f64))> = if points.len() == 1 {
            vec![(points[0], points[0])]
        } else {
            points.windows(2).map(|p| (p[0], p[1])).collect()
        };
        for (a, b) in segments {
            let lo_x = (a.0.min(b.0) - half - 1.0).floor().max(clip.x0) as i64;
            let hi_x = (a.0.max(b.0) + half + 1.0).ceil().min(clip.x1) as i64;
            let lo_y = (a.1.min(b.1) - half - 1.0).floor().max(clip.y0) as i64;
            let hi_y = (a.1.max(b.1) + half + 1.0).ceil().min(clip.y1) as i64;
            for py in lo_y..hi_y {
                for px in lo_x..hi_x {
                    let d = distance_to_segment((px as f64 + 0.5, py as f64 + 0.5), a, b);
                    let c = (half + 0.5 - d).clamp(0.0, 1.0);
                    let (cx, cy) = (px - x0, py - y0);
                    if c > 0.0 && cx >= 0 && cy >= 0 && (cx as usize) < w && (cy as usize) < h {
                        let cell = &mut coverage[cy as usize * w + cx as usize];
                        *cell = cell.max(c);
                    }
                }
            }
        }
        for (i, &c) in coverage.iter().enumerate() {
            if c > 0.0 {
                self.blend(x0 + (i % w) as i64, y0 + (i / w) as i64, colour, c);
            }
        }
    }

    /// Fills the band between two piecewise-linear curves sampled at the same x positions.
    pub fn band(
        &mut self,
        xs: &[f64],
        lo: &[f64],
        hi: &[f64],
        colour: [u8; 3],
        alpha: f64,
        clip: Rect,
    ) {
        for i in 1..xs.len() {
            let (xa, xb) = (xs[i - 1], xs[i]);
            if xb <= xa {
                continue;
            }
            for px in xa.round() as i64..xb.round() as i64 {
                let centre = px as f64 + 0.5;
                if centre < clip.x0 || centre >= clip.x1 {
                    continue;
                }
                let t = ((centre - xa) / (xb - xa)).clamp(0.0, 1.0);
                let top = lo[i - 1] + t * (lo[i] - lo[i - 1]);
                let bottom = hi[i - 1] + t * (hi[i] - hi[i - 1]);
                let (top, bottom) = (top.min(bottom).max(clip.y0), top.max(bottom).min(clip.y1));
                for py in top.round() as i64..bottom.round() as i64 {
                    self.blend(px, py, colour, alpha);
                }
            }
        }
    }

    /// Writes `text` with its top-left corner at (x, y), each font pixel a `scale`² block.
    pub fn text(&mut self, text: &str, x: f64, y: f64, scale: u32, colour: [u8; 3]) {
        let (x, y, s) = (x.round() as i64, y.round() as i64, scale as i64);
        for (k, c) in text.chars().enumerate() {
            let left = x + k as i64 * font::ADVANCE as i64 * s;
            self.glyph(c, scale, colour, |gx, gy| (left + gx * s, y + gy * s));
        }
    }

    /// Writes `text` turned a quarter anticlockwise (reading upwards), starting at the bottom
    /// left corner (x, y).
    pub fn text_upwards(&mut self, text: &str, x: f64, y: f64, scale: u32, colour: [u8; 3]) {
        let (x, y, s) = (x.round() as i64, y.round() as i64, scale as i64);
        for (k, c) in text.chars().enumerate() {
            let bottom = y - k as i64 * font::ADVANCE as i64 * s;
            self.glyph(c, scale, colour, |gx, gy| {
                (x + gy * s, bottom - (gx + 1) * s)
            });
        }
    }

    fn glyph(&mut self, c: char, scale: u32, colour: [u8; 3], at: impl Fn(i64, i64) -> (i64, i64)) {
        for gy in 0..font::GLYPH_H {
            for gx in 0..font::GLYPH_W {
                if !font::pixel(c, gx, gy) {
                    continue;
                }
                let (px, py) = at(gx as i64, gy as i64);
                for dy in 0..scale as i64 {
                    for dx in 0..scale as i64 {
                        self.blend(px + dx, py + dy, colour, 1.0);
                    }
                }
            }
        }
    }
}

fn distance_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a.0 + t * dx - p.0, a.1 + t * dy - p.1);
    (qx * qx + qy * qy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: [u8; 3] = [255, 0, 0];

    fn whole(c: &Canvas) -> Rect {
        Rect {
            x0: 0.0,
            y0: 0.0,
            x1: c.img.width() as f64,
            y1: c.img.height() as f64,
        }
    }

    #[test]
    fn a_thick_line_covers_its_centre_fully_and_fades_at_its_edge() {
        let mut c = Canvas::new(40, 20);
        let clip = whole(&c);
        c.polyline(&[(2.0, 10.0), (38.0, 10.0)], 4.0, RED, clip);
        assert_eq!(c.img.get_pixel(20, 10).0, RED);
        assert_eq!(c.img.get_pixel(20, 8).0, RED);
        assert_eq!(c.img.get_pixel(20, 2).0, [255, 255, 255]);
        // A line clipped away leaves the image untouched.
        let mut d = Canvas::new(40, 20);
        let top = Rect {
            y1: 5.0,
            ..whole(&d)
        };
        d.polyline(&[(2.0, 10.0), (38.0, 10.0)], 4.0, RED, top);
        assert!(d.img.pixels().all(|p| p.0 == [255, 255, 255]));
    }

    #[test]
    fn text_draws_the_glyph_cells_scaled() {
        let mut c = Canvas::new(20, 20);
        c.text("L", 2.0, 2.0, 2, [0, 0, 0]);
        // 'L' has its left column on: font cell (0, 0) is the 2×2 block at (2..4, 2..4).
        assert_eq!(c.img.get_pixel(3, 3).0, [0, 0, 0]);
        // Font cell (1, 0) is off.
        assert_eq!(c.img.get_pixel(5, 3).0, [255, 255, 255]);
        let dark = c.img.pixels().filter(|p| p.0 == [0, 0, 0]).count();
        assert_eq!(dark, 11 * 4, "7 + 4 cells of 'L', 4 pixels each");
    }

    #[test]
    fn bands_blend_between_their_curves() {
        let mut c = Canvas::new(20, 20);
        let clip = whole(&c);
        c.band(&[0.0, 20.0], &[5.0, 5.0], &[15.0, 15.0], RED, 0.5, clip);
        assert_eq!(c.img.get_pixel(10, 10).0, [255, 128, 128]);
        assert_eq!(c.img.get_pixel(10, 2).0, [255, 255, 255]);
        assert_eq!(c.img.get_pixel(10, 17).0, [255, 255, 255]);
    }
}
