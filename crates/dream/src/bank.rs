//! The object bank: labelled RGBA cut-outs with their depth, the raw material of dreaming.
//!
//! ```text
//! BANK/bank.json             labels (category order), per crop: label, files, box, source
//! BANK/crops/NNNN.png        RGBA crop, alpha = mask (255 object, 0 not)
//! BANK/crops/NNNN_depth.png  16-bit depth crop in units of `depth_scale` metres, 0 off the mask
//! ```
//!
//! Files are named by crop number rather than label so any label string is safe on disk. A
//! bank is always written whole into a staging directory and renamed into place, so a failed
//! or killed command leaves the previous bank (or none), never half of one.

use crate::error::DreamError;
use dreamitate_core::{BBox, DepthImage, Frame, Mask, RgbaImage, io};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Version of `bank.json` this build writes and reads.
pub const BANK_FORMAT_VERSION: u32 = 1;
/// Depth crops are stored in millimetres, like episode depth.
pub const BANK_DEPTH_SCALE: f64 = 0.001;
const BANK_FILE: &str = "bank.json";

/// Where a crop came from, so a bad crop can be traced back to its frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CropSource {
    /// The episode directory, image file or process (e.g. `re-dream`) that produced it.
    pub origin: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<usize>,
}

impl CropSource {
    pub fn new(origin: impl Into<String>) -> Self {
        Self {
            origin: origin.into(),
            view: None,
            frame: None,
        }
    }

    /// A frame of one view of an episode.
    pub fn episode_frame(dir: &Path, view: usize, frame: usize) -> Self {
        Self {
            origin: dir.display().to_string(),
            view: Some(view),
            frame: Some(frame),
        }
    }
}

/// One cut-out object.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    pub label: String,
    /// Colour with alpha = mask (0 or 255).
    pub rgba: RgbaImage,
    /// Depth in metres, same size as `rgba`, 0 off the mask or without a reading.
    pub depth: DepthImage,
    /// Where the crop sat in its source image.
    pub bbox: BBox,
    /// Source image size `[width, height]`.
    pub image_size: [u32; 2],
    pub source: CropSource,
    /// A distractor: pasted into dreamed images but never labelled.
    pub distractor: bool,
}

impl Crop {
    /// Foreground pixels.
    pub fn area(&self) -> usize {
        self.rgba.pixels().filter(|p| p.0[3] > 127).count()
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CropRecord {
    label: String,
    rgba: String,
    depth: String,
    bbox: BBox,
    image_size: [u32; 2],
    source: CropSource,
    #[serde(default)]
    distractor: bool,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BankFile {
    format_version: u32,
    depth_scale: f64,
    labels: Vec<String>,
    crops: Vec<CropRecord>,
}

/// Labels (in category order) and their crops, held in memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObjectBank {
    labels: Vec<String>,
    crops: Vec<Crop>,
}

fn check_label(label: &str) -> Result<(), DreamError> {
    if label.trim().is_empty() || label.contains([',', '@']) || label.chars().any(char::is_control)
    {
        return Err(DreamError::Invalid(format!(
            "label {label:?} must be non-empty without ',', '@' or control characters"
        )));
    }
    Ok(())
}

impl ObjectBank {
    /// An empty bank.
    pub fn new() -> Self {
        Self::default()
    }

    /// Labels in category order (the order they were first added).
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Every crop, labelled ones and distractors.
    pub fn crops(&self) -> &[Crop] {
        &self.crops
    }

    /// The labelled crops of one label.
    pub fn crops_of<'a>(&'a self, label: &'a str) -> impl Iterator<Item = &'a Crop> + 'a {
        self.crops
            .iter()
            .filter(move |c| !c.distractor && c.label == label)
    }

    /// Distractor crops (pasted, never labelled).
    pub fn distractors(&self) -> impl Iterator<Item = &Crop> {
        self.crops.iter().filter(|c| c.distractor)
    }

    /// Adds the object under `mask` in `frame` as a crop of `label` (a new label goes last in
    /// category order). This is the hook the detector's re-dreaming loop uses. Refuses an empty
    /// mask and one touching the image border, whose object is probably cut off; see
    /// [`ObjectBank::add_crop_allowing_border`].
    pub fn add_crop(
        &mut self,
        label: &str,
        frame: &Frame,
        mask: &Mask,
        source: CropSource,
    ) -> Result<(), DreamError> {
        self.add(label, frame, mask, source, CropKind::Object)
    }

    /// Like [`ObjectBank::add_crop`] but accepts masks that reach the image border (objects
    /// known to be whole, or deliberately truncated crops).
    pub fn add_crop_allowing_border(
        &mut self,
        label: &str,
        frame: &Frame,
        mask: &Mask,
        source: CropSource,
    ) -> Result<(), DreamError> {
        self.add(label, frame, mask, source, CropKind::ObjectAtBorder)
    }

    /// Adds a distractor: an object pasted into dreamed images to teach the detector what is
    /// *not* a task object. Its name is kept for the record only and is never a category.
    pub fn add_distractor(
        &mut self,
        name: &str,
        frame: &Frame,
        mask: &Mask,
        source: CropSource,
    ) -> Result<(), DreamError> {
        self.add(name, frame, mask, source, CropKind::Distractor)
    }

    fn add(
        &mut self,
        label: &str,
        frame: &Frame,
        mask: &Mask,
        source: CropSource,
        kind: CropKind,
    ) -> Result<(), DreamError> {
        check_label(label)?;
        let distractor = kind == CropKind::Distractor;
        if (mask.width(), mask.height()) != (frame.width(), frame.height()) {
            return Err(DreamError::SizeMismatch(format!(
                "mask for '{label}' is {}x{} but the frame is {}x{}",
                mask.width(),
                mask.height(),
                frame.width(),
                frame.height()
            )));
        }
        let bbox = mask
            .bbox()
            .ok_or_else(|| DreamError::EmptyMask(label.to_string()))?;
        let (x0, y0) = (bbox.x as u32, bbox.y as u32);
        let (w, h) = (bbox.w as u32, bbox.h as u32);
        let touches = x0 == 0 || y0 == 0 || x0 + w == frame.width() || y0 + h == frame.height();
        if touches && kind == CropKind::Object {
            return Err(DreamError::TouchesBorder {
                label: label.to_string(),
                bbox: bbox.into(),
            });
        }
        let mut rgba = RgbaImage::new(w, h);
        let mut depth = DepthImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let on = mask.get(x0 + x, y0 + y);
                let c = frame.rgb().get_pixel(x0 + x, y0 + y).0;
                rgba.put_pixel(
                    x,
                    y,
                    image::Rgba([c[0], c[1], c[2], if on { 255 } else { 0 }]),
                );
                if on {
                    depth.set(x, y, frame.depth().get(x0 + x, y0 + y));
                }
            }
        }
        if !distractor && !self.labels.iter().any(|l| l == label) {
            self.labels.push(label.to_string());
        }
        self.crops.push(Crop {
            label: label.to_string(),
            rgba,
            depth,
            bbox,
            image_size: [frame.width(), frame.height()],
            source,
            distractor,
        });
        Ok(())
    }

    /// Adds every crop of `other` to this bank: its labels not yet here go last, in `other`'s
    /// order, so merging the banks of several tasks gives one detector's label list (a label
    /// both banks share, such as a red cube used in two tasks, stays one category).
    pub fn merge(&mut self, other: &ObjectBank) {
        for l in &other.labels {
            if !self.labels.contains(l) {
                self.labels.push(l.clone());
            }
        }
        self.crops.extend(other.crops.iter().cloned());
    }

    /// Fails unless every label has at least one crop and there is at least one label.
    pub fn check_complete(&self) -> Result<(), DreamError> {
        if self.labels.is_empty() {
            return Err(DreamError::EmptyBank);
        }
        if let Some(l) = self
            .labels
            .iter()
            .find(|l| self.crops_of(l).next().is_none())
        {
            return Err(DreamError::LabelWithoutCrop(l.clone()));
        }
        Ok(())
    }

    /// Writes the bank to `dir`, replacing an existing bank there only once the new one is
    /// complete ([`ObjectBank::save_with`] with [`io::Existing::Replace`]).
    pub fn save(&self, dir: &Path) -> Result<(), DreamError> {
        self.save_with(dir, io::Existing::Replace)
    }

    /// Writes the bank to `dir` under the output policy of [`io::StagedDir`] (claimed against a
    /// second writer, built in a staging folder, renamed into place); an existing bank is
    /// refused unless `existing` is `Replace`.
    pub fn save_with(&self, dir: &Path, existing: io::Existing) -> Result<(), DreamError> {
        self.check_complete()?;
        let staged = io::StagedDir::create(dir, existing)?;
        self.write_into(staged.path())?;
        staged.commit()?;
        Ok(())
    }

    fn write_into(&self, root: &Path) -> Result<(), DreamError> {
        let mut records = Vec::with_capacity(self.crops.len());
        for (i, c) in self.crops.iter().enumerate() {
            let rgba = format!("crops/{i:04}.png");
            let depth = format!("crops/{i:04}_depth.png");
            io::write_rgba_png(&root.join(&rgba), &c.rgba)?;
            io::write_depth_png(&root.join(&depth), &c.depth, BANK_DEPTH_SCALE)?;
            records.push(CropRecord {
                label: c.label.clone(),
                rgba,
                depth,
                bbox: c.bbox,
                image_size: c.image_size,
                source: c.source.clone(),
                distractor: c.distractor,
            });
        }
        io::write_json(
            &root.join(BANK_FILE),
            &BankFile {
                format_version: BANK_FORMAT_VERSION,
                depth_scale: BANK_DEPTH_SCALE,
                labels: self.labels.clone(),
                crops: records,
            },
        )?;
        Ok(())
    }

    /// Reads a bank written by [`ObjectBank::save`], checking every crop against its record.
    pub fn load(dir: &Path) -> Result<Self, DreamError> {
        let path = dir.join(BANK_FILE);
        if !path.exists() {
            return Err(DreamError::Bank {
                path: dir.to_owned(),
                message: "not an object bank (no bank.json)".into(),
            });
        }
        let file: BankFile = io::read_json(&path)?;
        let bad = |message: String| DreamError::Bank {
            path: path.clone(),
            message,
        };
        if file.format_version != BANK_FORMAT_VERSION {
            return Err(bad(format!(
                "format version {} is not supported (this build reads {BANK_FORMAT_VERSION})",
                file.format_version
            )));
        }
        if !(file.depth_scale.is_finite() && file.depth_scale > 0.0) {
            return Err(bad("depth_scale must be positive".into()));
        }
        for l in &file.labels {
            check_label(l)?;
        }
        // Two labels of one name would become two COCO categories of one name.
        let mut seen = std::collections::BTreeSet::new();
        if let Some(dup) = file.labels.iter().find(|l| !seen.insert(l.as_str())) {
            return Err(bad(format!("label '{dup}' appears twice in labels")));
        }
        let mut crops = Vec::with_capacity(file.crops.len());
        for (i, r) in file.crops.into_iter().enumerate() {
            if !r.distractor && !file.labels.contains(&r.label) {
                return Err(bad(format!(
                    "crop {i} has label '{}', which is not in the label list",
                    r.label
                )));
            }
            for name in [&r.rgba, &r.depth] {
                if Path::new(name).is_absolute() || name.contains("..") {
                    return Err(bad(format!("crop {i}: file {name} is outside the bank")));
                }
            }
            let rgba = io::read_rgba_png(&dir.join(&r.rgba))?;
            let depth = io::read_depth_png(&dir.join(&r.depth), file.depth_scale)?;
            if rgba.dimensions() != (depth.width(), depth.height()) {
                return Err(bad(format!(
                    "crop {i}: RGBA is {}x{} but depth is {}x{}",
                    rgba.width(),
                    rgba.height(),
                    depth.width(),
                    depth.height()
                )));
            }
            let crop = Crop {
                label: r.label,
                rgba,
                depth,
                bbox: r.bbox,
                image_size: r.image_size,
                source: r.source,
                distractor: r.distractor,
            };
            if crop.area() == 0 {
                return Err(bad(format!("crop {i} ({}) has an empty mask", crop.label)));
            }
            crops.push(crop);
        }
        let bank = Self {
            labels: file.labels,
            crops,
        };
        bank.check_complete().map_err(|e| bad(e.to_string()))?;
        Ok(bank)
    }
}

/// What a crop added to the bank is, which decides the checks it gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CropKind {
    /// A task object cut by background subtraction: a mask at the image border means the
    /// object was cut off, so it is refused.
    Object,
    /// A task object known to be whole (or deliberately truncated) even at the border.
    ObjectAtBorder,
    /// Something pasted to teach what is not a task object (the arm reaches in from the
    /// border); never a category.
    Distractor,
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Rgb, RgbImage};
    use std::fs;

    fn frame() -> Frame {
        let rgb = RgbImage::from_fn(20, 10, |x, y| Rgb([x as u8 * 10, y as u8 * 20, 7]));
        let mut d = DepthImage::new(20, 10);
        d.as_raw_mut().fill(0.8);
        Frame::new(rgb, d).unwrap()
    }

    #[test]
    fn merge_joins_labels_in_order_and_keeps_shared_labels_once() {
        let f = frame();
        let m = Mask::from_fn(20, 10, |x, y| (3..8).contains(&x) && (2..6).contains(&y));
        let mut a = ObjectBank::new();
        a.add_crop("bowl", &f, &m, CropSource::new("a")).unwrap();
        a.add_crop("red", &f, &m, CropSource::new("a")).unwrap();
        let mut b = ObjectBank::new();
        b.add_crop("blue", &f, &m, CropSource::new("b")).unwrap();
        b.add_crop("red", &f, &m, CropSource::new("b")).unwrap();
        b.add_distractor("arm", &f, &m, CropSource::new("b"))
            .unwrap();
        a.merge(&b);
        assert_eq!(a.labels(), ["bowl", "red", "blue"]);
        assert_eq!(a.crops().len(), 5);
        assert_eq!(a.crops_of("red").count(), 2);
        assert_eq!(a.distractors().count(), 1);
    }

    #[test]
    fn save_load_round_trip_keeps_everything() {
        let f = frame();
        let mut bank = ObjectBank::new();
        let m = Mask::from_fn(20, 10, |x, y| {
            (3..8).contains(&x) && (2..6).contains(&y) && x + y != 9
        });
        bank.add_crop(
            "red",
            &f,
            &m,
            CropSource::episode_frame(Path::new("ep"), 0, 3),
        )
        .unwrap();
        let m2 = Mask::from_fn(20, 10, |x, y| (12..15).contains(&x) && (4..9).contains(&y));
        bank.add_crop("blue", &f, &m2, CropSource::new("hand"))
            .unwrap();
        bank.add_distractor("cup", &f, &m2, CropSource::new("hand"))
            .unwrap();
        let c = &bank.crops()[0];
        assert_eq!(c.bbox, BBox::new(3.0, 2.0, 5.0, 4.0));
        assert_eq!(c.rgba.get_pixel(0, 0).0, [30, 40, 7, 255]);
        assert_eq!(c.area(), m.area());
        assert_eq!(c.depth.get(1, 1), 0.8);
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bank");
        bank.save(&dir).unwrap();
        let back = ObjectBank::load(&dir).unwrap();
        assert_eq!(back.labels(), ["red", "blue"]);
        assert_eq!(back.crops().len(), 3);
        assert_eq!(back.distractors().count(), 1);
        for (a, b) in bank.crops().iter().zip(back.crops()) {
            assert_eq!(a.rgba, b.rgba);
            assert_eq!(a.bbox, b.bbox);
            assert_eq!(a.source, b.source);
            for (x, y) in a.depth.as_raw().iter().zip(b.depth.as_raw()) {
                assert!((x - y).abs() < 1e-3);
            }
        }
        assert!(io::leftovers(&dir).unwrap().is_empty());
        let err = bank.save_with(&dir, io::Existing::Refuse).unwrap_err();
        assert!(err.to_string().contains("already exists"), "{err}");
    }

    #[test]
    fn bad_crops_are_refused_and_nothing_is_written() {
        let f = frame();
        let mut bank = ObjectBank::new();
        let border = Mask::from_fn(20, 10, |x, _| x < 3);
        let err = bank
            .add_crop("edge", &f, &border, CropSource::new("t"))
            .unwrap_err();
        assert!(matches!(err, DreamError::TouchesBorder { .. }), "{err}");
        assert!(matches!(
            bank.add_crop("none", &f, &Mask::new(20, 10), CropSource::new("t")),
            Err(DreamError::EmptyMask(_))
        ));
        assert!(
            bank.add_crop("a,b", &f, &border, CropSource::new("t"))
                .is_err()
        );
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bank");
        assert!(matches!(bank.save(&dir), Err(DreamError::EmptyBank)));
        assert!(!dir.exists() && io::leftovers(&dir).unwrap().is_empty());
        bank.add_crop_allowing_border("edge", &f, &border, CropSource::new("t"))
            .unwrap();
        bank.save(&dir).unwrap();
        // Duplicate labels in bank.json are refused, naming the label.
        let json = dir.join(BANK_FILE);
        let mut v: serde_json::Value = io::read_json(&json).unwrap();
        let first = v["labels"][0].clone();
        v["labels"].as_array_mut().unwrap().push(first);
        io::write_json(&json, &v).unwrap();
        let err = ObjectBank::load(&dir).unwrap_err();
        assert!(
            err.to_string().contains("label 'edge' appears twice"),
            "{err}"
        );
        bank.save(&dir).unwrap();
        // A damaged crop file is named when loading.
        fs::write(dir.join("crops/0000.png"), b"not a png").unwrap();
        let err = ObjectBank::load(&dir).unwrap_err();
        assert!(err.to_string().contains("0000.png"), "{err}");
    }
}
