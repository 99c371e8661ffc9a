//! Loading base images for dreaming: episode frames (RGB-D) or plain PNG images (RGB only).

use crate::error::DreamError;
use dreamitate_core::{DepthImage, Frame, Mask, Recording, io};
use image::imageops::{self, FilterType};
use image::{ImageBuffer, Luma};
use std::path::{Path, PathBuf};

/// Loads backgrounds from each path: an episode directory (frames `frames` of view `view`,
/// with depth), a directory of PNG images, or one PNG image (plain images have no depth:
/// every pixel reads 0, "no reading", and pasted objects bring their own depth). All must have
/// one size: with `resize` they are resized to the first one's size (bilinear colour,
/// nearest-neighbour depth, so no depth is invented between surfaces); without it a different
/// size is an error naming the file.
pub fn load_backgrounds(
    paths: &[PathBuf],
    frames: &[usize],
    view: usize,
    resize: bool,
) -> Result<Vec<Frame>, DreamError> {
    let mut named: Vec<(String, Frame)> = Vec::new();
    for path in paths {
        if path.join("episode.json").exists() {
            let ep = Recording::open(path)?;
            for &f in frames {
                named.push((format!("{} frame {f}", path.display()), ep.frame(view, f)?));
            }
        } else if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| DreamError::io(path, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(DreamError::Invalid(format!(
                    "{}: neither an episode (no episode.json) nor a folder with PNG images",
                    path.display()
                )));
            }
            for f in files {
                named.push((f.display().to_string(), plain_image(&f)?));
            }
        } else if path.exists() {
            named.push((path.display().to_string(), plain_image(path)?));
        } else {
            return Err(DreamError::Invalid(format!(
                "{}: no such episode, folder or PNG image",
                path.display()
            )));
        }
    }
    let Some((_, first)) = named.first() else {
        return Err(DreamError::Invalid("no background images given".into()));
    };
    let (w, h) = (first.width(), first.height());
    named
        .into_iter()
        .map(|(name, f)| {
            if (f.width(), f.height()) == (w, h) {
                Ok(f)
            } else if resize {
                Ok(resize_frame(&f, w, h))
            } else {
                Err(DreamError::SizeMismatch(format!(
                    "{name} is {}x{} but the first background is {w}x{h}; pass --resize to \
                     resize every background to the first one's size",
                    f.width(),
                    f.height()
                )))
            }
        })
        .collect()
}

/// `frame` with the pixels of `mask` replaced by the same pixels of `empty`, the empty scene
/// seen by the same fixed camera: a demonstration frame with its task objects painted out.
///
/// Why: dreaming on the empty scene alone shows the detector the arm only at rest and none of
/// a demonstration's clutter (the arm or hand reaching over the table, distractor objects,
/// occluder panels); with the task objects painted out, a demonstration frame becomes a
/// background in which all of that is present and nothing is labelled. Depth is painted the
/// same way.
pub fn paint_out(frame: &Frame, empty: &Frame, mask: &Mask) -> Result<Frame, DreamError> {
    let size = (frame.width(), frame.height());
    if (empty.width(), empty.height()) != size || (mask.width(), mask.height()) != size {
        return Err(DreamError::SizeMismatch(format!(
            "frame {}x{}, empty scene {}x{} and mask {}x{} must have one size",
            size.0,
            size.1,
            empty.width(),
            empty.height(),
            mask.width(),
            mask.height()
        )));
    }
    let (mut rgb, mut depth) = frame.clone().into_parts();
    for (x, y) in mask.pixels() {
        rgb.put_pixel(x, y, *empty.rgb().get_pixel(x, y));
        depth.set(x, y, empty.depth().get(x, y));
    }
    Ok(Frame::new(rgb, depth)?)
}

/// `mask` grown by `radius` pixels in every direction (a square neighbourhood): the margin a
/// painted-out or cut-away object needs so its anti-aliased rim does not stay behind.
pub fn dilate(mask: &Mask, radius: u8) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    let gray =
        image::GrayImage::from_fn(w, h, |x, y| image::Luma([u8::from(mask.get(x, y)) * 255]));
    let grown =
        imageproc::morphology::dilate(&gray, imageproc::distance_transform::Norm::LInf, radius);
    Mask::from_fn(w, h, |x, y| grown.get_pixel(x, y).0[0] > 0)
}

fn plain_image(path: &Path) -> Result<Frame, DreamError> {
    let rgb = io::read_rgb_png(path)?;
    let depth = DepthImage::new(rgb.width(), rgb.height());
    Ok(Frame::new(rgb, depth)?)
}

/// `frame` resized to `width × height` (bilinear colour, nearest-neighbour depth).
pub fn resize_frame(frame: &Frame, width: u32, height: u32) -> Frame {
    let rgb = imageops::resize(frame.rgb(), width, height, FilterType::Triangle);
    let (sw, sh) = (frame.width(), frame.height());
    let d: ImageBuffer<Luma<f32>, Vec<f32>> =
        ImageBuffer::from_raw(sw, sh, frame.depth().as_raw().to_vec())
            .expect("depth buffer matches its size");
    let d = imageops::resize(&d, width, height, FilterType::Nearest);
    let mut depth = DepthImage::new(width, height);
    depth.as_raw_mut().copy_from_slice(d.as_raw());
    Frame::new(rgb, depth).expect("both resized to the same size")
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::RgbImage;

    #[test]
    fn png_folder_sizes_are_checked_or_resized() {
        let tmp = tempfile::tempdir().unwrap();
        io::write_rgb_png(&tmp.path().join("a.png"), &RgbImage::new(40, 30)).unwrap();
        io::write_rgb_png(&tmp.path().join("b.png"), &RgbImage::new(20, 10)).unwrap();
        let paths = vec![tmp.path().to_owned()];
        let err = load_backgrounds(&paths, &[0], 0, false).unwrap_err();
        assert!(
            err.to_string().contains("b.png") && err.to_string().contains("--resize"),
            "{err}"
        );
        let frames = load_backgrounds(&paths, &[0], 0, true).unwrap();
        assert_eq!(frames.len(), 2);
        assert!(frames.iter().all(|f| (f.width(), f.height()) == (40, 30)));
        let missing = vec![tmp.path().join("nope.png")];
        let err = load_backgrounds(&missing, &[0], 0, false).unwrap_err();
        assert!(err.to_string().contains("nope.png"), "{err}");
    }

    #[test]
    fn painting_out_replaces_only_the_named_instances() {
        use dreamitate_core::Rgb;
        let frame = Frame::new(
            RgbImage::from_pixel(6, 4, Rgb([200, 0, 0])),
            DepthImage::from_raw(6, 4, vec![0.5; 24]).unwrap(),
        )
        .unwrap();
        let empty = Frame::new(
            RgbImage::from_pixel(6, 4, Rgb([10, 20, 30])),
            DepthImage::from_raw(6, 4, vec![1.0; 24]).unwrap(),
        )
        .unwrap();
        let mask = Mask::from_fn(6, 4, |x, y| (x, y) == (1, 1));
        let out = paint_out(&frame, &empty, &mask).unwrap();
        assert_eq!(out.rgb().get_pixel(1, 1).0, [10, 20, 30]);
        assert_eq!(out.depth().get(1, 1), 1.0);
        assert_eq!(
            out.rgb().get_pixel(2, 1).0,
            [200, 0, 0],
            "outside the mask stays"
        );
        assert_eq!(out.rgb().get_pixel(0, 0).0, [200, 0, 0]);
        assert!(paint_out(&frame, &empty, &Mask::new(3, 2)).is_err());
    }

    #[test]
    fn dilating_grows_a_mask_by_its_radius_and_stays_in_the_image() {
        let one = Mask::from_fn(7, 5, |x, y| (x, y) == (3, 2));
        assert_eq!(dilate(&one, 1).area(), 9);
        assert_eq!(dilate(&one, 2).area(), 25);
        assert_eq!(dilate(&one, 0), one);
        let corner = Mask::from_fn(7, 5, |x, y| (x, y) == (0, 0));
        assert_eq!(dilate(&corner, 1).area(), 4);
    }
}
