//! Frame sequences for pages: which frames an animation shows, and frames laid side by side
//! or in a grid. The animations themselves are written with [`dreamitate_core::io::write_apng`].

use dreamitate_core::RgbImage;

/// At most this many frames per animation: a page of a dozen animations stays a few MB.
pub const MAX_FRAMES: usize = 60;

/// `count` indices spread evenly over `0..n`, first and last included (all of them when
/// `n <= count`).
pub fn pick(n: usize, count: usize) -> Vec<usize> {
    if n <= count || count < 2 {
        return (0..n.min(count)).collect();
    }
    (0..count).map(|k| k * (n - 1) / (count - 1)).collect()
}

/// The images side by side, top-aligned, on black, `gap` pixels apart.
pub fn side_by_side(images: &[&RgbImage], gap: u32) -> RgbImage {
    let w: u32 =
        images.iter().map(|i| i.width()).sum::<u32>() + gap * images.len().saturating_sub(1) as u32;
    let h = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let mut out = RgbImage::new(w.max(1), h.max(1));
    let mut x = 0;
    for img in images {
        image::imageops::replace(&mut out, *img, i64::from(x), 0);
        x += img.width() + gap;
    }
    out
}

/// The images in a grid of `columns`, `gap` pixels apart on white (all tiles the size of the
/// largest).
pub fn grid(images: &[RgbImage], columns: usize, gap: u32) -> RgbImage {
    let columns = columns.max(1);
    let tw = images.iter().map(|i| i.width()).max().unwrap_or(1);
    let th = images.iter().map(|i| i.height()).max().unwrap_or(1);
    let rows = images.len().div_ceil(columns).max(1);
    let cols = columns.min(images.len().max(1));
    let mut out = RgbImage::from_pixel(
        cols as u32 * (tw + gap) - gap,
        rows as u32 * (th + gap) - gap,
        image::Rgb([255, 255, 255]),
    );
    for (k, img) in images.iter().enumerate() {
        let (c, r) = ((k % columns) as u32, (k / columns) as u32);
        image::imageops::replace(
            &mut out,
            img,
            i64::from(c * (tw + gap)),
            i64::from(r * (th + gap)),
        );
    }
    out
}

/// A band of `height` pixels in `colour` across the top of the image, for marking a frame
/// (e.g. a frame where an object was missed).
pub fn mark_top(img: &mut RgbImage, height: u32, colour: [u8; 3]) {
    for y in 0..height.min(img.height()) {
        for x in 0..img.width() {
            img.put_pixel(x, y, image::Rgb(colour));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_spread_evenly_and_keep_the_ends() {
        assert_eq!(pick(5, 10), vec![0, 1, 2, 3, 4]);
        assert_eq!(pick(101, 5), vec![0, 25, 50, 75, 100]);
        assert_eq!(pick(0, 5), Vec::<usize>::new());
        assert_eq!(pick(7, 1), vec![0]);
    }

    #[test]
    fn grids_and_strips_place_every_tile() {
        let a = RgbImage::from_pixel(4, 3, image::Rgb([255, 0, 0]));
        let b = RgbImage::from_pixel(4, 5, image::Rgb([0, 255, 0]));
        let s = side_by_side(&[&a, &b], 2);
        assert_eq!(s.dimensions(), (10, 5));
        assert_eq!(s.get_pixel(7, 4).0, [0, 255, 0]);
        let g = grid(&[a.clone(), b.clone(), a], 2, 1);
        assert_eq!(g.dimensions(), (9, 11));
        assert_eq!(g.get_pixel(0, 6).0, [255, 0, 0]);
    }
}
