//! The object bank from a recording of the empty scene and the objects standing apart, with a
//! picture of which object got which name: the one way `bank create` and the pipeline's bank
//! stage build a bank.

use crate::error::{PipelineError, Result};
use dreamitate_core::{Recording, RgbImage, io};
use dreamitate_detect::Detection;
use dreamitate_detect::overlay::{draw, draw_text};
use dreamitate_dream::{Extracted, LabelSpec, ObjectBank, SegmentConfig, add_extracted};
use std::path::Path;

/// The picture of the naming, written beside `bank.json`.
pub const NAMING_OVERLAY: &str = "naming.png";

/// How the objects of a recording are found and named.
#[derive(Debug, Clone)]
pub struct BankSpec {
    /// Camera view the objects are cut from.
    pub view: usize,
    /// Frames showing the empty scene (one or more): background subtraction compares with
    /// their per-pixel median and spread, so several frames of a noisy sensor are better than
    /// one (see `dreamitate_dream::segment::Background`).
    pub background_frames: Vec<usize>,
    /// Frames in which the objects stand apart.
    pub frames: Vec<usize>,
    /// Left to right, or a point per label (a user's click).
    pub names: LabelSpec,
    pub segment: SegmentConfig,
    /// Accept masks that touch the image border.
    pub allow_border: bool,
}

/// What a bank build found: the bank written and each object's mask per frame.
#[derive(Debug)]
pub struct BankBuild {
    pub bank: ObjectBank,
    pub found: Vec<Extracted>,
}

/// Finds the objects of `spec.frames` by background subtraction against the empty scene, names
/// them, writes the bank to `out` (replacing one there only once complete) and the naming
/// overlay to `out/naming.png`.
pub fn build(rec: &Recording, spec: &BankSpec, out: &Path) -> Result<BankBuild> {
    let found = dreamitate_dream::extract_from_episode(
        rec,
        spec.view,
        &spec.background_frames,
        &spec.frames,
        &spec.names,
        &spec.segment,
    )?;
    let mut bank = ObjectBank::new();
    add_extracted(&mut bank, rec, spec.view, &found, spec.allow_border)?;
    bank.save(out)?;
    let picture = naming_overlay(rec, spec, &found)?;
    io::write_rgb_png(&out.join(NAMING_OVERLAY), &picture)?;
    Ok(BankBuild { bank, found })
}

/// The object frames side by side, each found object's mask tinted and its name written over
/// it, and each click (where names come from clicks) marked with a cross, so a person sees at
/// a glance whether every object got the right name.
pub fn naming_overlay(rec: &Recording, spec: &BankSpec, found: &[Extracted]) -> Result<RgbImage> {
    let labels = spec.names.labels();
    let mut panels = Vec::new();
    let mut frames: Vec<usize> = found.iter().map(|e| e.frame).collect();
    frames.dedup();
    for f in frames {
        let frame = rec.frame(spec.view, f)?;
        let shown: Vec<Detection> = found
            .iter()
            .filter(|e| e.frame == f)
            .map(|e| Detection {
                label: e.label.clone(),
                score: 1.0,
                bbox: e.component.bbox,
                mask: e.component.mask.clone(),
            })
            .collect();
        let mut img = draw(frame.rgb(), &shown, &labels);
        if let LabelSpec::Seeds(seeds) = &spec.names
            && Some(f) == spec.frames.first().copied()
        {
            for (_, x, y) in seeds {
                cross(&mut img, *x as i64, *y as i64);
            }
        }
        draw_text(&mut img, 1, 1, &format!("frame {f}"), [255, 255, 255]);
        panels.push(img);
    }
    side_by_side(&panels)
}

fn cross(img: &mut RgbImage, x: i64, y: i64) {
    for d in -3i64..=3 {
        for (px, py) in [(x + d, y), (x, y + d)] {
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, dreamitate_core::Rgb([255, 255, 255]));
            }
        }
    }
}

fn side_by_side(panels: &[RgbImage]) -> Result<RgbImage> {
    let Some(first) = panels.first() else {
        return Err(PipelineError::Invalid("no object frames to draw".into()));
    };
    let (w, h) = (first.width(), first.height());
    let mut out = RgbImage::new(w * panels.len() as u32, h);
    for (k, p) in panels.iter().enumerate() {
        image_copy(&mut out, p, k as u32 * w);
    }
    Ok(out)
}

fn image_copy(dst: &mut RgbImage, src: &RgbImage, x0: u32) {
    for (x, y, p) in src.enumerate_pixels() {
        if x0 + x < dst.width() && y < dst.height() {
            dst.put_pixel(x0 + x, y, *p);
        }
    }
}
