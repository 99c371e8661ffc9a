//! Rendered rollouts for a person to look at: the frames of one episode tiled into a single
//! contact-sheet image, left to right and top to bottom in time.

use dreamitate_core::{Rgb, RgbImage};

/// Pixels between tiles (drawn white, so dark frames stay apart).
const GAP: u32 = 2;

/// The frames tiled `cols` to a row; `None` for no frames or frames of different sizes.
pub fn contact_sheet(frames: &[RgbImage], cols: usize) -> Option<RgbImage> {
    let first = frames.first()?;
    let (w, h) = first.dimensions();
    if cols == 0 || frames.iter().any(|f| f.dimensions() != (w, h)) {
        return None;
    }
    let cols = cols.min(frames.len()) as u32;
    let rows = frames.len().div_ceil(cols as usize) as u32;
    let mut sheet = RgbImage::from_pixel(
        cols * w + (cols + 1) * GAP,
        rows * h + (rows + 1) * GAP,
        Rgb([255, 255, 255]),
    );
    for (i, f) in frames.iter().enumerate() {
        let (c, r) = (i as u32 % cols, i as u32 / cols);
        let (x0, y0) = (GAP + c * (w + GAP), GAP + r * (h + GAP));
        for (x, y, p) in f.enumerate_pixels() {
            sheet.put_pixel(x0 + x, y0 + y, *p);
        }
    }
    Some(sheet)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_in_time_order_and_rejects_mixed_sizes() {
        let frames: Vec<RgbImage> = (0..5u8)
            .map(|i| RgbImage::from_pixel(3, 2, Rgb([i * 40, 0, 0])))
            .collect();
        let s = contact_sheet(&frames, 3).unwrap();
        assert_eq!(s.dimensions(), (3 * 3 + 4 * GAP, 2 * 2 + 3 * GAP));
        // Frame 4 is the second tile of the second row.
        let (x, y) = (GAP + (3 + GAP), GAP + (2 + GAP));
        assert_eq!(s.get_pixel(x, y), &Rgb([160, 0, 0]));
        // The unused last tile stays white.
        assert_eq!(
            s.get_pixel(2 * GAP + 2 * (3 + GAP) - GAP, y),
            &Rgb([255, 255, 255])
        );
        let mut mixed = frames.clone();
        mixed.push(RgbImage::new(4, 2));
        assert!(contact_sheet(&mixed, 3).is_none());
        assert!(contact_sheet(&[], 3).is_none());
    }
}
