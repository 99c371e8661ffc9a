//! Folders of image files: the TUM RGB-D benchmark's layout and a plain numbered layout.
//!
//! ```text
//! TUM:    DIR/rgb.txt, DIR/depth.txt   "timestamp path" lines, '#' comments
//!         DIR/rgb/*.png, DIR/depth/*.png (16-bit, 5000 units per metre)
//!         DIR/groundtruth.txt          optional "timestamp tx ty tz qx qy qz qw" camera poses
//!         DIR/intrinsics.json          optional (or --intrinsics)
//! plain:  DIR/color/NNNNNN.png|jpg, DIR/depth/NNNNNN.png (16-bit), DIR/intrinsics.json
//! ```

use crate::error::{ImportError, Result};
use crate::plan::Pairing;
use crate::source::{PoseSource, Recording, Scan};
use crate::track::{JointTrack, PoseTrack, isometry};
use crate::{GivenIntrinsics, Progress, StreamInfo};
use dreamitate_core::{DepthImage, Frame, RgbImage};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Depth units per metre in the TUM RGB-D benchmark.
pub const TUM_DEPTH_FACTOR: f64 = 5000.0;

/// The intrinsics file both layouts may hold.
pub const INTRINSICS_FILE: &str = "intrinsics.json";

/// Whether `dir` has the TUM layout's two lists.
pub(crate) fn is_tum(dir: &Path) -> bool {
    dir.join("rgb.txt").is_file() && dir.join("depth.txt").is_file()
}

/// Whether `dir` has the plain layout's two folders.
pub(crate) fn is_plain(dir: &Path) -> bool {
    dir.join("color").is_dir() && dir.join("depth").is_dir()
}

fn seconds_to_ns(path: &Path, line: usize, s: &str) -> Result<i64> {
    let t: f64 = s.parse().map_err(|_| {
        ImportError::corrupt(path, format!("line {line}: '{s}' is not a timestamp"))
    })?;
    if !t.is_finite() || t < 0.0 {
        return Err(ImportError::corrupt(
            path,
            format!("line {line}: timestamp {s} is not a time"),
        ));
    }
    Ok((t * 1e9).round() as i64)
}

/// The data lines of a TUM list: whitespace-separated fields, `#` comments and blanks skipped,
/// with their 1-based line numbers.
fn tum_lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text = fs::read_to_string(path).map_err(|e| ImportError::io(path, e))?;
    Ok(text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
        .map(|(i, l)| (i, l.split_whitespace().map(str::to_string).collect()))
        .collect())
}

/// `rgb.txt` / `depth.txt`: timestamps and files, sorted by time.
fn tum_list(dir: &Path, name: &str) -> Result<Vec<(i64, PathBuf)>> {
    let path = dir.join(name);
    let mut out = Vec::new();
    for (line, fields) in tum_lines(&path)? {
        let [t, file] = fields.as_slice() else {
            return Err(ImportError::corrupt(
                &path,
                format!("line {line}: expected 'timestamp filename'"),
            ));
        };
        out.push((seconds_to_ns(&path, line, t)?, dir.join(file)));
    }
    out.sort_by_key(|(t, _)| *t);
    Ok(out)
}

/// `groundtruth.txt`: `world_from_camera` of the colour camera's optical frame.
fn tum_groundtruth(path: &Path) -> Result<PoseTrack> {
    let mut track = PoseTrack::default();
    for (line, fields) in tum_lines(path)? {
        let v: Vec<f64> = fields
            .iter()
            .map(|f| f.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| ImportError::corrupt(path, format!("line {line}: not a number")))?;
        let [_, tx, ty, tz, qx, qy, qz, qw] = v.as_slice() else {
            return Err(ImportError::corrupt(
                path,
                format!("line {line}: expected 'timestamp tx ty tz qx qy qz qw'"),
            ));
        };
        let pose = isometry([*tx, *ty, *tz], [*qx, *qy, *qz, *qw]).ok_or_else(|| {
            ImportError::corrupt(path, format!("line {line}: not a rigid transform"))
        })?;
        track.push(seconds_to_ns(path, line, &fields[0])?, pose);
    }
    Ok(track)
}

/// `color/NNNNNN.*` or `depth/NNNNNN.png`: the numbered image files, by number.
fn numbered(dir: &Path, extensions: &[&str]) -> Result<BTreeMap<u64, PathBuf>> {
    let mut out = BTreeMap::new();
    for entry in fs::read_dir(dir).map_err(|e| ImportError::io(dir, e))? {
        let path = entry.map_err(|e| ImportError::io(dir, e))?.path();
        let (Some(stem), Some(ext)) = (
            path.file_stem().and_then(|s| s.to_str()),
            path.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if !extensions.contains(&ext.to_ascii_lowercase().as_str()) {
            continue;
        }
        let n: u64 = stem.parse().map_err(|_| {
            ImportError::corrupt(&path, "image files here must be named by frame number")
        })?;
        if let Some(other) = out.insert(n, path.clone()) {
            return Err(ImportError::corrupt(
                &path,
                format!("frame {n} also exists as {}", other.display()),
            ));
        }
    }
    Ok(out)
}

fn read_colour(path: &Path) -> Result<RgbImage> {
    let bytes = fs::read(path).map_err(|e| ImportError::io(path, e))?;
    image::load_from_memory(&bytes)
        .map(|i| i.into_rgb8())
        .map_err(|e| ImportError::corrupt(path, format!("not a readable image ({e})")))
}

/// A 16-bit grey PNG as metric depth, `scale` metres per unit.
fn read_depth(path: &Path, scale: f64) -> Result<DepthImage> {
    let bytes = fs::read(path).map_err(|e| ImportError::io(path, e))?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| ImportError::corrupt(path, format!("not a readable PNG ({e})")))?;
    let image::DynamicImage::ImageLuma16(g) = img else {
        return Err(ImportError::UnknownEncoding {
            path: path.to_owned(),
            topic: "depth".into(),
            encoding: format!("{:?} PNG (depth must be 16-bit grey)", img.color()),
        });
    };
    let (w, h) = g.dimensions();
    DepthImage::from_u16(w, h, g.as_raw(), scale)
        .map_err(|e| ImportError::corrupt(path, e.to_string()))
}

fn image_size(path: &Path) -> Result<(u32, u32)> {
    image::image_dimensions(path)
        .map_err(|e| ImportError::corrupt(path, format!("not a readable image ({e})")))
}

/// Reads `intrinsics.json` if the folder has one.
fn folder_intrinsics(dir: &Path) -> Result<Option<GivenIntrinsics>> {
    let path = dir.join(INTRINSICS_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let bytes = fs::read(&path).map_err(|e| ImportError::io(&path, e))?;
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| ImportError::corrupt(&path, format!("not intrinsics ({e})")))
}

/// A folder of colour and depth image files, either layout.
pub(crate) struct FolderRecording {
    dir: PathBuf,
    colour: Vec<(i64, PathBuf)>,
    depth: Vec<(i64, PathBuf)>,
    depth_scale: f64,
    groundtruth: Option<PathBuf>,
    layout: &'static str,
}

impl FolderRecording {
    /// The TUM layout; `depth_scale` overrides its 1/5000 m.
    pub fn tum(dir: &Path, depth_scale: Option<f64>) -> Result<Self> {
        let gt = dir.join("groundtruth.txt");
        Ok(Self {
            dir: dir.to_owned(),
            colour: tum_list(dir, "rgb.txt")?,
            depth: tum_list(dir, "depth.txt")?,
            depth_scale: depth_scale.unwrap_or(1.0 / TUM_DEPTH_FACTOR),
            groundtruth: gt.is_file().then_some(gt),
            layout: "tum",
        })
    }

    /// The plain layout: frame `n` is timed `n / fps` (the layout has no timestamps); every
    /// colour frame needs its depth frame.
    pub fn plain(dir: &Path, fps: f64, depth_scale: f64) -> Result<Self> {
        let colour = numbered(&dir.join("color"), &["png", "jpg", "jpeg"])?;
        let depth = numbered(&dir.join("depth"), &["png"])?;
        for (n, p) in &colour {
            if !depth.contains_key(n) {
                return Err(ImportError::corrupt(
                    p,
                    format!("colour frame {n} has no depth/{n:06}.png"),
                ));
            }
        }
        if let Some((n, p)) = depth.iter().find(|(n, _)| !colour.contains_key(n)) {
            return Err(ImportError::corrupt(
                p,
                format!("depth frame {n} has no colour frame"),
            ));
        }
        let time = |n: u64| (n as f64 * 1e9 / fps).round() as i64;
        Ok(Self {
            dir: dir.to_owned(),
            colour: colour.into_iter().map(|(n, p)| (time(n), p)).collect(),
            depth: depth.into_iter().map(|(n, p)| (time(n), p)).collect(),
            depth_scale,
            groundtruth: None,
            layout: "folder",
        })
    }

    /// The two image streams with their counts and rates.
    pub fn list(&self) -> Vec<StreamInfo> {
        let info = |name: &str, v: &[(i64, PathBuf)]| StreamInfo {
            name: name.to_string(),
            message_type: format!("{} images", self.layout),
            count: v.len(),
            span_ns: (self.layout == "tum")
                .then(|| v.first().zip(v.last()).map(|(a, b)| (a.0, b.0)))
                .flatten(),
        };
        vec![info("colour", &self.colour), info("depth", &self.depth)]
    }
}

impl Recording for FolderRecording {
    fn scan(&mut self, progress: &mut dyn FnMut(Progress)) -> Result<Scan> {
        let (Some((_, first_colour)), Some((_, first_depth))) =
            (self.colour.first(), self.depth.first())
        else {
            return Err(ImportError::NoFrames {
                path: self.dir.clone(),
                message: "the folder lists no colour or no depth images".into(),
            });
        };
        let colour_size = image_size(first_colour)?;
        // Decoding the first depth image checks its type before anything is written.
        let d = read_depth(first_depth, self.depth_scale)?;
        let depth_size = (d.width(), d.height());
        let intrinsics = folder_intrinsics(&self.dir)?
            .map(|g| g.sized(&self.dir.join(INTRINSICS_FILE), colour_size))
            .transpose()?;
        let camera_pose = match &self.groundtruth {
            Some(p) => {
                let track = tum_groundtruth(p)?;
                if track.is_empty() {
                    PoseSource::Unknown
                } else {
                    PoseSource::Track {
                        name: "groundtruth.txt".into(),
                        track,
                    }
                }
            }
            None => PoseSource::Unknown,
        };
        let mut sources = BTreeMap::new();
        let name = |f: &str| f.to_string();
        if self.layout == "tum" {
            sources.insert(name("colour"), name("rgb.txt"));
            sources.insert(name("depth"), name("depth.txt"));
        } else {
            sources.insert(name("colour"), name("color/"));
            sources.insert(name("depth"), name("depth/"));
        }
        if intrinsics.is_some() {
            sources.insert(name("intrinsics"), name(INTRINSICS_FILE));
        }
        progress(Progress::Scanned {
            messages: (self.colour.len() + self.depth.len()) as u64,
        });
        Ok(Scan {
            colour_times: self.colour.iter().map(|(t, _)| *t).collect(),
            depth_times: self.depth.iter().map(|(t, _)| *t).collect(),
            colour_size,
            depth_size,
            intrinsics,
            depth_scale: self.depth_scale,
            camera_pose,
            joints: JointTrack::default(),
            sources,
            warnings: Vec::new(),
        })
    }

    fn load(
        &mut self,
        frames: &[Pairing],
        emit: &mut dyn FnMut(usize, Frame) -> Result<()>,
    ) -> Result<()> {
        for (k, p) in frames.iter().enumerate() {
            let colour_path = &self.colour[p.colour].1;
            let depth_path = &self.depth[p.depth].1;
            let rgb = read_colour(colour_path)?;
            let depth = read_depth(depth_path, self.depth_scale)?;
            let (cw, ch) = rgb.dimensions();
            let frame = Frame::new(rgb, depth).map_err(|_| ImportError::NotRegistered {
                path: depth_path.clone(),
                message: format!(
                    "colour {} is {cw}x{ch}, this depth image is another size",
                    colour_path.display()
                ),
            })?;
            emit(k, frame)?;
        }
        Ok(())
    }
}
