//! Pictures of detections for a person to look at: masks tinted, boxes outlined, label and
//! score written above each box.
//!
//! Text uses a built-in 3×5 pixel font: the frames are 160×120, where a TTF font would be
//! unreadable anyway, and it keeps the crate free of font files and font crates.

use crate::Detection;
use dreamitate_core::RgbImage;

/// Distinct colours for labels whose name says no colour.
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

/// Colours for label names that contain a colour word, so that `red_cube` is drawn red
/// whichever place it has in a detector's label list.
const NAMED: [(&str, [u8; 3]); 8] = [
    ("red", [255, 60, 60]),
    ("blue", [60, 140, 255]),
    ("green", [60, 220, 90]),
    ("yellow", [255, 210, 40]),
    ("purple", [220, 80, 255]),
    ("cyan", [40, 230, 230]),
    ("orange", [255, 140, 30]),
    ("white", [255, 255, 255]),
];

/// A stable colour per label name: the colour its name says, else one picked by a hash of the
/// name. Labels of one detector that would share a colour take the next free palette entry,
/// in label order, so the colours stay distinct within the set.
pub fn label_colours(labels: &[String]) -> Vec<[u8; 3]> {
    let mut out: Vec<[u8; 3]> = Vec::with_capacity(labels.len());
    for label in labels {
        let lower = label.to_ascii_lowercase();
        let wanted = NAMED
            .iter()
            .find(|(word, _)| lower.contains(word))
            .map(|(_, c)| *c)
            .unwrap_or_else(|| {
                // FNV-1a: the same name gives the same colour in every run and build.
                let h = lower.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                    (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
                });
                PALETTE[(h % PALETTE.len() as u64) as usize]
            });
        let colour = if out.contains(&wanted) {
            PALETTE
                .iter()
                .copied()
                .find(|c| !out.contains(c))
                .unwrap_or(wanted)
        } else {
            wanted
        };
        out.push(colour);
    }
    out
}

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

/// The frame with every detection drawn on it, each label in its [`label_colours`] colour
/// within `labels` (a label outside `labels` gets its colour alone).
pub fn draw(rgb: &RgbImage, detections: &[Detection], labels: &[String]) -> RgbImage {
    let mut img = rgb.clone();
    let colours = label_colours(labels);
    for d in detections {
        let colour = match labels.iter().position(|l| *l == d.label) {
            Some(k) => colours[k],
            None => label_colours(std::slice::from_ref(&d.label))[0],
        };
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_colours_follow_the_name_not_the_position() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let five = label_colours(&names(&["blue_cube", "red_cube", "bowl", "tower", "ring"]));
        let two = label_colours(&names(&["bowl", "red_cube"]));
        assert_eq!(five[1], [255, 60, 60], "red_cube is red");
        assert_eq!(five[0], [60, 140, 255], "blue_cube is blue");
        assert_eq!(two[1], five[1]);
        assert_eq!(
            two[0], five[2],
            "bowl's hashed colour does not depend on the set"
        );
        let mut distinct = five.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(
            distinct.len(),
            five.len(),
            "colours are distinct within a set: {five:?}"
        );
    }
}
