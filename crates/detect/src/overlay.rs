//! Pictures of detections for a person to look at: masks tinted, boxes outlined, label and
//! score written above each box.
//!
//! Text uses a built-in 3×5 pixel font: the frames are 160×120, where a TTF font would be
//! unreadable anyway, and it keeps the crate free of font files and font crates.

use crate::Detection;
use dreamitate_core::RgbImage;

/// Distinct colours per label index.
const PALETTE: [[u8; 3]; 8] = [
    [255, 60, 60],
    [60, 140, 255],
    [60, 220, 90],
    [255, 210, 40],
    [220, 80, 255],
    [40, 230, 230],
    [255, 140, 30],
    [255, 255, 255],
];

/// Detections below this score are drawn dashed and dimmed: the detector is not sure.
const CONFIDENT: f32 = 0.5;

/// 3×5 glyphs: five rows of three bits each (bit 2 is the left column).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_lowercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'a' => [2, 5, 7, 5, 5],
        'b' => [6, 5, 6, 5, 6],
        'c' => [3, 4, 4, 4, 3],
        'd' => [6, 5, 5, 5, 6],
        'e' => [7, 4, 6, 4, 7],
        'f' => [7, 4, 6, 4, 4],
        'g' => [3, 4, 5, 5, 3],
        'h' => [5, 5, 7, 5, 5],
        'i' => [7, 2, 2, 2, 7],
        'j' => [1, 1, 1, 5, 2],
        'k' => [5, 5, 6, 5, 5],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'o' => [2, 5, 5, 5, 2],
        'p' => [6, 5, 6, 4, 4],
        'q' => [2, 5, 5, 6, 3],
        'r' => [6, 5, 6, 5, 5],
        's' => [3, 4, 2, 1, 6],
        't' => [7, 2, 2, 2, 2],
        'u' => [5, 5, 5, 5, 7],
        'v' => [5, 5, 5, 5, 2],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        'y' => [5, 5, 2, 2, 2],
        'z' => [7, 1, 2, 4, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' | '_' => [0, 0, 7, 0, 0],
        _ => [0, 0, 0, 0, 0],
    }
}

fn blend(img: &mut RgbImage, x: i64, y: i64, colour: [u8; 3], alpha: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (v, c) in p.0.iter_mut().zip(colour) {
        *v = (*v as f32 * (1.0 - alpha) + c as f32 * alpha).round() as u8;
    }
}

/// Writes `text` with its top-left corner at `(x, y)` on a dark backing so it reads on any
/// background.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, colour: [u8; 3]) {
    let n = text.chars().count() as i64;
    for dy in -1..6 {
        for dx in -1..(4 * n) {
            blend(img, x + dx, y + dy, [0, 0, 0], 0.6);
        }
    }
    for (i, c) in text.chars().enumerate() {
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    blend(img, x + 4 * i as i64 + col, y + row as i64, colour, 1.0);
                }
            }
        }
    }
}

/// The frame with every detection drawn on it; `labels` fixes each label's colour.
pub fn draw(rgb: &RgbImage, detections: &[Detection], labels: &[String]) -> RgbImage {
    let mut img = rgb.clone();
    for d in detections {
        let k = labels.iter().position(|l| *l == d.label).unwrap_or(0);
        let colour = PALETTE[k % PALETTE.len()];
        let sure = d.score >= CONFIDENT;
        if d.mask.width() == img.width() && d.mask.height() == img.height() {
            for (x, y) in d.mask.pixels() {
                blend(
                    &mut img,
                    x as i64,
                    y as i64,
                    colour,
                    if sure { 0.45 } else { 0.2 },
                );
            }
        }
        let b = d.bbox;
        let (x0, y0) = (b.x.round() as i64, b.y.round() as i64);
        let (x1, y1) = (
            (b.x1().round() as i64 - 1).max(x0),
            (b.y1().round() as i64 - 1).max(y0),
        );
        let dashed = |i: i64| sure || (i / 2) % 2 == 0;
        for x in x0..=x1 {
            if dashed(x) {
                blend(&mut img, x, y0, colour, 1.0);
                blend(&mut img, x, y1, colour, 1.0);
            }
        }
        for y in y0..=y1 {
            if dashed(y) {
                blend(&mut img, x0, y, colour, 1.0);
                blend(&mut img, x1, y, colour, 1.0);
            }
        }
        let text = format!("{} {:.2}", d.label, d.score);
        let ty = if y0 >= 7 { y0 - 7 } else { y1 + 2 };
        draw_text(&mut img, x0.max(0), ty, &text, colour);
    }
    img
}
