//! Crash-safe output writing and PNG codecs for the shared formats.
//!
//! One output policy for every command that writes (see [`OutputLock`] and [`StagedDir`]): an
//! output is claimed with a lock so a second writer fails instead of mixing its files in, an
//! existing output is refused unless the caller asks to replace it, the output is built under
//! a unique staging name and renamed into place, so a killed run leaves either the old output
//! or the new one, never half of one, and whatever a killed run left beside it is cleared by
//! the next writer.

use crate::error::{CoreError, Result};
use crate::frame::{DepthImage, InstanceImage};
use image::{ImageBuffer, Luma, RgbImage};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The file name of `path` as text, for building sibling names (lossy on non-UTF-8 names,
/// which only makes a staging name less readable, never wrong: it stays beside `path`).
fn file_name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into())
}

/// The folder holding `path` (`.` for a bare name).
fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Random characters in a temporary file's name (pinned so leftovers can be recognised).
const TEMP_RANDOM_CHARS: usize = 6;

/// Writes `bytes` to `path` atomically: a uniquely named temporary file beside it, fsync, and
/// a rename over `path`, so a reader (or a killed writer) sees the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let parent = parent_of(path);
    fs::create_dir_all(parent).map_err(|e| CoreError::io(parent, e))?;
    let prefix = format!(".{}.", file_name_of(path));
    let mut builder = tempfile::Builder::new();
    builder
        .prefix(&prefix)
        .suffix(".tmp")
        .rand_bytes(TEMP_RANDOM_CHARS);
    // tempfile creates private (0600) files; outputs get the usual umask-limited mode.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder
        .tempfile_in(parent)
        .map_err(|e| CoreError::io(path, e))?;
    tmp.write_all(bytes).map_err(|e| CoreError::io(path, e))?;
    tmp.as_file()
        .sync_all()
        .map_err(|e| CoreError::io(path, e))?;
    tmp.persist(path)
        .map_err(|e| CoreError::io(path, e.error))?;
    Ok(())
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|source| CoreError::Json {
        path: path.to_owned(),
        source,
    })?;
    write_atomic(path, &bytes)
}

/// Reads and parses a JSON file, naming the file in any error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| CoreError::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|source| CoreError::Json {
        path: path.to_owned(),
        source,
    })
}

fn encode_png<P, C>(path: &Path, img: &ImageBuffer<P, C>) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|source| CoreError::Image {
            path: path.to_owned(),
            source,
        })?;
    write_atomic(path, buf.get_ref())
}

fn open_image(path: &Path) -> Result<image::DynamicImage> {
    if !path.exists() {
        return Err(CoreError::MissingFrame {
            path: path.to_owned(),
        });
    }
    let bytes = fs::read(path).map_err(|e| CoreError::io(path, e))?;
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).map_err(|source| {
        CoreError::Image {
            path: path.to_owned(),
            source,
        }
    })
}

pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<()> {
    encode_png(path, img)
}

/// Reads an 8-bit colour PNG as RGB (8-bit grey and an alpha channel are converted without
/// loss); a 16-bit or floating-point image is refused, since converting it would silently
/// throw away what it holds (a depth map given as a colour image, say).
pub fn read_rgb_png(path: &Path) -> Result<RgbImage> {
    match open_image(path)? {
        image::DynamicImage::ImageRgb8(i) => Ok(i),
        img @ (image::DynamicImage::ImageRgba8(_)
        | image::DynamicImage::ImageLuma8(_)
        | image::DynamicImage::ImageLumaA8(_)) => Ok(img.into_rgb8()),
        other => Err(CoreError::invalid(
            path,
            format!(
                "a colour image must be an 8-bit RGB PNG, found {:?}",
                other.color()
            ),
        )),
    }
}

/// Writes `frames` (all one size) as a looping animated PNG (APNG), each frame shown
/// `delay_ms`, atomically: lossless, so a 160×120 frame keeps every pixel a person looks for,
/// and every browser plays it in an `<img>` (a still viewer shows the first frame).
pub fn write_apng(path: &Path, frames: &[RgbImage], delay_ms: u16) -> Result<()> {
    let first = frames
        .first()
        .ok_or_else(|| CoreError::invalid(path, "an animation needs at least one frame"))?;
    let (w, h) = first.dimensions();
    if let Some((i, f)) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| f.dimensions() != (w, h))
    {
        return Err(CoreError::invalid(
            path,
            format!(
                "frame {i} is {}x{}, the first {w}x{h}: an animation's frames must be one size",
                f.width(),
                f.height()
            ),
        ));
    }
    let n = u32::try_from(frames.len())
        .map_err(|_| CoreError::invalid(path, "too many frames for one animation"))?;
    let encode = || -> std::result::Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Pages weigh mostly these files: the better ratio is worth its time.
        enc.set_compression(png::Compression::Balanced);
        enc.set_animated(n, 0)?;
        enc.set_frame_delay(delay_ms.max(1), 1000)?;
        let mut writer = enc.write_header()?;
        for f in frames {
            writer.write_image_data(f.as_raw())?;
        }
        writer.finish()?;
        Ok(out)
    };
    let bytes = encode().map_err(|source| CoreError::Animation {
        path: path.to_owned(),
        source,
    })?;
    write_atomic(path, &bytes)
}

/// The frames of an animated PNG written by [`write_apng`] (every frame full size; a still
/// PNG is one frame) and its first frame's delay in milliseconds.
pub fn read_apng(path: &Path) -> Result<(Vec<RgbImage>, u16)> {
    let bad = |e: String| CoreError::invalid(path, e);
    let file = fs::File::open(path).map_err(|e| CoreError::io(path, e))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .map_err(|e| bad(e.to_string()))?;
    let (w, h) = (reader.info().width, reader.info().height);
    let n = reader
        .info()
        .animation_control()
        .map_or(1, |a| a.num_frames as usize);
    let delay = reader.info().frame_control().map_or(100, |f| {
        let den = if f.delay_den == 0 { 100 } else { f.delay_den };
        (u32::from(f.delay_num) * 1000 / u32::from(den)).clamp(1, 60_000) as u16
    });
    let mut buf = vec![
        0;
        reader
            .output_buffer_size()
            .ok_or_else(|| bad("too large".into()))?
    ];
    let mut frames = Vec::with_capacity(n);
    for _ in 0..n {
        let out = reader
            .next_frame(&mut buf)
            .map_err(|e| bad(e.to_string()))?;
        if (out.width, out.height) != (w, h) || out.color_type != png::ColorType::Rgb {
            return Err(bad("not an animation of full RGB frames".into()));
        }
        let img = RgbImage::from_raw(w, h, buf[..out.buffer_size()].to_vec())
            .ok_or_else(|| bad("a frame of the wrong size".into()))?;
        frames.push(img);
    }
    Ok((frames, delay))
}

/// A safetensors file with its header's keys in sorted order, the tensor data untouched.
///
/// burn's writer hands the file's `__metadata__` (format, producer, version) to safetensors as
/// a hash map, so the order of those keys in the header, and with it the file's bytes, differs
/// from run to run though the tensors are equal; sorted, the same training gives the same
/// file (the detector's and the embedding's weights both pass through here). The tensors' entries keep their offsets into the data, so the data is copied as is.
pub fn sort_safetensors_header(bytes: Vec<u8>) -> std::result::Result<Vec<u8>, String> {
    use serde_json::{Map, Value};
    let truncated = || "a truncated safetensors header".to_string();
    let len: [u8; 8] = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(truncated)?;
    let end = usize::try_from(u64::from_le_bytes(len))
        .ok()
        .and_then(|n| n.checked_add(8))
        .filter(|&e| e <= bytes.len())
        .ok_or_else(truncated)?;
    let header: Map<String, Value> =
        serde_json::from_slice(&bytes[8..end]).map_err(|e| e.to_string())?;
    // Inserted in sorted order: sorted whether the map keeps insertion order or sorts.
    fn sorted(map: Map<String, Value>) -> Map<String, Value> {
        let mut entries: Vec<(String, Value)> = map.into_iter().collect();
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        entries
            .into_iter()
            .map(|(k, v)| match v {
                Value::Object(m) => (k, Value::Object(sorted(m))),
                v => (k, v),
            })
            .collect()
    }
    let mut text = serde_json::to_vec(&sorted(header)).map_err(|e| e.to_string())?;
    // The data stays aligned to 8 bytes, as the safetensors writer pads it.
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - end);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[end..]);
    Ok(out)
}

pub fn write_rgba_png(path: &Path, img: &image::RgbaImage) -> Result<()> {
    encode_png(path, img)
}

pub fn read_rgba_png(path: &Path) -> Result<image::RgbaImage> {
    Ok(open_image(path)?.into_rgba8())
}

/// Writes depth as a 16-bit grey PNG in units of `depth_scale` metres.
pub fn write_depth_png(path: &Path, depth: &DepthImage, depth_scale: f64) -> Result<()> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(depth.width(), depth.height(), depth.to_u16(depth_scale))
            .ok_or_else(|| CoreError::invalid(path, "depth buffer has the wrong length"))?;
    encode_png(path, &img)
}

/// Reads a 16-bit depth PNG; an 8-bit PNG is refused since it cannot hold millimetres.
pub fn read_depth_png(path: &Path, depth_scale: f64) -> Result<DepthImage> {
    let img = open_image(path)?;
    let img = match img {
        image::DynamicImage::ImageLuma16(i) => i,
        other => {
            return Err(CoreError::invalid(
                path,
                format!("depth must be a 16-bit grey PNG, found {:?}", other.color()),
            ));
        }
    };
    let (w, h) = img.dimensions();
    DepthImage::from_u16(w, h, img.as_raw(), depth_scale)
}

pub fn write_instance_png(path: &Path, inst: &InstanceImage) -> Result<()> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(inst.width(), inst.height(), inst.as_raw().to_vec())
            .ok_or_else(|| CoreError::invalid(path, "instance buffer has the wrong length"))?;
    encode_png(path, &img)
}

pub fn read_instance_png(path: &Path) -> Result<InstanceImage> {
    let img = match open_image(path)? {
        image::DynamicImage::ImageLuma16(i) => i,
        image::DynamicImage::ImageLuma8(i) => image::DynamicImage::ImageLuma8(i).into_luma16(),
        other => {
            return Err(CoreError::invalid(
                path,
                format!("instance ids must be a grey PNG, found {:?}", other.color()),
            ));
        }
    };
    let (w, h) = img.dimensions();
    InstanceImage::from_raw(w, h, img.into_raw())
}

/// What a writer does when its output already exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Fail with [`CoreError::AlreadyExists`]: the default of every command.
    Refuse,
    /// Replace it, only once the new output is complete (`--force`, `--overwrite`, a resume).
    Replace,
}

impl Existing {
    /// `Replace` when the user passed the command's force flag, else `Refuse`.
    pub fn replace_if(force: bool) -> Self {
        if force { Self::Replace } else { Self::Refuse }
    }
}

/// Distinguishes the staging names one process makes for one output.
static STAGING_COUNTER: AtomicU64 = AtomicU64::new(0);

/// `NAME.lock` beside `dest`: the file a writer of `dest` holds locked while it writes.
pub fn lock_path(dest: &Path) -> PathBuf {
    dest.with_file_name(format!("{}.lock", file_name_of(dest)))
}

/// Whether the open `file` is still the file at `path` (the lock's holder may have removed
/// and another writer re-created it between our open and our lock).
#[cfg(unix)]
fn is_file_at(file: &fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn is_file_at(_file: &fs::File, path: &Path) -> bool {
    path.exists()
}

/// An exclusive claim on one output path, held from before its first byte is written until the
/// finished output is in place, so a second writer to the same path fails at once with
/// [`CoreError::Busy`] instead of both "succeeding" with a mixture of their files.
///
/// The claim is an advisory lock on `NAME.lock` beside the output (released by the operating
/// system if the process dies; the file is removed when the claim ends). Taking it also clears
/// what killed writers of this output left behind (see [`leftovers`]), which is safe because
/// no other writer can be running.
#[derive(Debug)]
pub struct OutputLock {
    dest: PathBuf,
    lock_path: PathBuf,
    file: fs::File,
}

impl OutputLock {
    /// Claims `dest`; with [`Existing::Refuse`] an existing `dest` is an error.
    pub fn acquire(dest: &Path, existing: Existing) -> Result<Self> {
        let parent = parent_of(dest);
        fs::create_dir_all(parent).map_err(|e| CoreError::io(parent, e))?;
        let lock_path = lock_path(dest);
        let file = loop {
            let file = fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&lock_path)
                .map_err(|e| CoreError::io(&lock_path, e))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    return Err(CoreError::Busy {
                        path: dest.to_owned(),
                        lock: lock_path,
                    });
                }
                Err(fs::TryLockError::Error(e)) => return Err(CoreError::io(&lock_path, e)),
            }
            if is_file_at(&file, &lock_path) {
                break file;
            }
        };
        let lock = Self {
            dest: dest.to_owned(),
            lock_path,
            file,
        };
        lock.recover()?;
        if existing == Existing::Refuse && fs::symlink_metadata(dest).is_ok() {
            return Err(CoreError::AlreadyExists {
                path: dest.to_owned(),
            });
        }
        Ok(lock)
    }

    /// The claimed output path.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Puts back an old output a killed writer had moved aside but not yet replaced, and
    /// removes every other leftover of killed writers.
    fn recover(&self) -> Result<()> {
        for left in leftovers(&self.dest)? {
            if left.kind == LeftoverKind::Replaced && fs::symlink_metadata(&self.dest).is_err() {
                fs::rename(&left.path, &self.dest).map_err(|e| CoreError::io(&left.path, e))?;
                continue;
            }
            let removed = if left.path.is_dir() {
                fs::remove_dir_all(&left.path)
            } else {
                fs::remove_file(&left.path)
            };
            removed.map_err(|e| CoreError::io(&left.path, e))?;
        }
        Ok(())
    }

    /// Starts building the output in a new staging directory beside it.
    pub fn stage_dir(self) -> Result<StagedDir> {
        let staging = self.dest.with_file_name(format!(
            "{}.partial-{}-{}",
            file_name_of(&self.dest),
            std::process::id(),
            STAGING_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        fs::create_dir(&staging).map_err(|e| CoreError::io(&staging, e))?;
        Ok(StagedDir {
            lock: Some(self),
            staging,
        })
    }

    /// Writes the file `dest` (atomically) under this claim.
    pub fn write_file(&self, bytes: &[u8]) -> Result<()> {
        write_atomic(&self.dest, bytes)
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Removed while still locked, so a writer that opened it meanwhile sees it is stale.
        let _ = fs::remove_file(&self.lock_path);
        let _ = self.file.unlock();
    }
}

/// A directory output being built under a unique staging name beside its destination
/// (`NAME.partial-PID-N`), under the output's [`OutputLock`]; [`StagedDir::commit`] renames it
/// into place. Dropped without committing, the staging directory is removed.
#[derive(Debug)]
pub struct StagedDir {
    /// Always `Some` until `commit` hands the claim back.
    lock: Option<OutputLock>,
    staging: PathBuf,
}

impl StagedDir {
    /// Claims `dest` and creates its staging directory.
    pub fn create(dest: &Path, existing: Existing) -> Result<Self> {
        OutputLock::acquire(dest, existing)?.stage_dir()
    }

    /// The staging directory to write into.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Where the output appears on commit.
    pub fn dest(&self) -> &Path {
        self.lock.as_ref().map_or(&self.staging, |l| l.dest())
    }

    /// Moves the finished directory into place, replacing an existing output only now that
    /// the new one is complete; returns the claim, still held (a training writes again).
    pub fn commit(mut self) -> Result<OutputLock> {
        let lock = self
            .lock
            .take()
            .ok_or_else(|| CoreError::invalid(&self.staging, "staging was already committed"))?;
        let dest = lock.dest().to_owned();
        let result = replace_dir(&self.staging, &dest);
        if result.is_err() {
            let _ = fs::remove_dir_all(&self.staging);
        }
        result.map(|()| lock)
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if self.lock.is_some() {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Replaces directory `dest` by the finished directory `staged` in two renames; an existing
/// `dest` is moved aside (`NAME.old-PID-N`) and removed only after the new one is in place.
fn replace_dir(staged: &Path, dest: &Path) -> Result<()> {
    if fs::symlink_metadata(dest).is_ok() {
        let old = dest.with_file_name(format!(
            "{}.old-{}-{}",
            file_name_of(dest),
            std::process::id(),
            STAGING_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        fs::rename(dest, &old).map_err(|e| CoreError::io(dest, e))?;
        if let Err(e) = fs::rename(staged, dest) {
            let _ = fs::rename(&old, dest);
            return Err(CoreError::io(dest, e));
        }
        let removed = if old.is_dir() {
            fs::remove_dir_all(&old)
        } else {
            fs::remove_file(&old)
        };
        removed.map_err(|e| CoreError::io(&old, e))?;
    } else {
        fs::rename(staged, dest).map_err(|e| CoreError::io(dest, e))?;
    }
    Ok(())
}

/// What a killed writer left beside its output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeftoverKind {
    /// A staging directory (`NAME.partial-PID-N`, or `NAME.partial` of earlier builds).
    Staging,
    /// The previous output moved aside for its replacement (`NAME.old-PID-N`, `.NAME.oldPID`).
    Replaced,
    /// A temporary file of an atomic write (`.NAME.XXXXXX.tmp`, `.NAME.tmpPID`).
    Temporary,
}

/// One leftover of a killed writer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Leftover {
    pub path: PathBuf,
    pub kind: LeftoverKind,
}

fn all_digits(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())
}

/// `PID-N`, the tail of this build's staging and replaced names.
fn is_pid_counter(s: &str) -> bool {
    s.split_once('-')
        .is_some_and(|(pid, n)| all_digits(pid) && all_digits(n))
}

/// Classifies the sibling `name` of an output called `dest_name`.
fn leftover_kind(dest_name: &str, name: &str) -> Option<LeftoverKind> {
    if name == format!("{dest_name}.partial") {
        return Some(LeftoverKind::Staging);
    }
    if let Some(rest) = name.strip_prefix(&format!("{dest_name}.partial-")) {
        return is_pid_counter(rest).then_some(LeftoverKind::Staging);
    }
    if let Some(rest) = name.strip_prefix(&format!("{dest_name}.old-")) {
        return is_pid_counter(rest).then_some(LeftoverKind::Replaced);
    }
    let hidden = name.strip_prefix(&format!(".{dest_name}."))?;
    if hidden.strip_prefix("old").is_some_and(all_digits) {
        return Some(LeftoverKind::Replaced);
    }
    if hidden.strip_prefix("tmp").is_some_and(all_digits) {
        return Some(LeftoverKind::Temporary);
    }
    let random = hidden.strip_suffix(".tmp")?;
    (random.len() == TEMP_RANDOM_CHARS && random.bytes().all(|b| b.is_ascii_alphanumeric()))
        .then_some(LeftoverKind::Temporary)
}

/// What killed writers of `dest` left beside it: staging directories, outputs moved aside and
/// temporary files. The next writer of `dest` removes them (or puts a moved-aside output back
/// if `dest` is missing); this lists them for a user who wants to look first.
pub fn leftovers(dest: &Path) -> Result<Vec<Leftover>> {
    let dest_name = file_name_of(dest);
    let parent = parent_of(dest);
    let entries = match fs::read_dir(parent) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(CoreError::io(parent, e)),
    };
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| CoreError::io(parent, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(kind) = leftover_kind(&dest_name, name) {
            found.push(Leftover {
                path: entry.path(),
                kind,
            });
        }
    }
    found.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(found)
}

/// Writes the file `dest` under an [`OutputLock`]: refused if it exists (unless `existing` is
/// `Replace`) or another writer holds it, written atomically otherwise.
pub fn write_output(dest: &Path, bytes: &[u8], existing: Existing) -> Result<()> {
    OutputLock::acquire(dest, existing)?.write_file(bytes)
}

/// `path` made absolute with symbolic links resolved as far as it exists (an output usually
/// does not exist yet), so two spellings of one place compare equal.
fn resolved(path: &Path) -> PathBuf {
    let mut existing = path.to_owned();
    let mut rest = Vec::new();
    loop {
        if let Ok(real) = fs::canonicalize(&existing) {
            return rest.iter().rev().fold(real, |p, c| p.join(c));
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_owned());
                existing = if parent.as_os_str().is_empty() {
                    PathBuf::from(".")
                } else {
                    parent.to_owned()
                };
            }
            _ => return path.to_owned(),
        }
    }
}

/// Fails if writing the output `out` could destroy one of the command's `inputs`: the same
/// path, a folder holding an input (replacing it removes the input), or a path inside an input
/// folder (an episode's `episode.json`, say).
pub fn check_output_apart(out: &Path, inputs: &[&Path]) -> Result<()> {
    let out_real = resolved(out);
    for input in inputs {
        let in_real = resolved(input);
        if out_real.starts_with(&in_real) || in_real.starts_with(&out_real) {
            return Err(CoreError::OutputOverlapsInput {
                output: out.to_owned(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header's keys come out sorted with the data untouched; a cut file is refused, not
    /// read past its end.
    #[test]
    fn a_safetensors_header_is_sorted_and_a_cut_one_refused() {
        let header = br#"{"__metadata__":{"version":"1","format":"pt"},"b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut file = (header.len() as u64).to_le_bytes().to_vec();
        file.extend_from_slice(header);
        file.extend_from_slice(&1.5f32.to_le_bytes());
        let sorted = sort_safetensors_header(file.clone()).unwrap();
        let n = u64::from_le_bytes(sorted[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0);
        let text = std::str::from_utf8(&sorted[8..8 + n]).unwrap();
        assert!(
            text.find("\"format\"").unwrap() < text.find("\"version\"").unwrap(),
            "{text}"
        );
        assert_eq!(&sorted[8 + n..], &1.5f32.to_le_bytes());
        assert_eq!(sort_safetensors_header(sorted.clone()).unwrap(), sorted);
        assert!(sort_safetensors_header(file[..6].to_vec()).is_err());
        assert!(sort_safetensors_header(file[..20].to_vec()).is_err());
    }

    #[test]
    fn an_apng_decodes_with_every_frame() {
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<RgbImage> = (0..4u8)
            .map(|k| RgbImage::from_pixel(8, 6, image::Rgb([k * 60, 0, 255 - k * 60])))
            .collect();
        let path = dir.path().join("a.png");
        write_apng(&path, &frames, 120).unwrap();
        let file = std::fs::File::open(&path).unwrap();
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .unwrap();
        assert_eq!(reader.info().animation_control().unwrap().num_frames, 4);
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let mut seen = Vec::new();
        while let Ok(out) = reader.next_frame(&mut buf) {
            seen.push(buf[..out.buffer_size()].to_vec());
        }
        assert_eq!(seen.len(), 4);
        assert_eq!(&seen[3][..3], &[180, 0, 75]);
        assert_eq!(read_apng(&path).unwrap(), (frames, 120));
    }

    #[test]
    fn frames_of_two_sizes_are_refused_and_nothing_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let frames = [RgbImage::new(8, 6), RgbImage::new(4, 6)];
        let e = write_apng(&path, &frames, 100).unwrap_err().to_string();
        assert!(e.contains("frame 1 is 4x6"), "{e}");
        assert!(!path.exists());
        assert!(write_apng(&path, &[], 100).is_err());
    }

    #[test]
    fn truncated_png_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000001.png");
        let mut img = RgbImage::new(8, 8);
        img.put_pixel(1, 1, image::Rgb([200, 10, 10]));
        write_rgb_png(&path, &img).unwrap();
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_rgb_png(&path).unwrap_err();
        assert!(matches!(err, CoreError::Image { .. }), "{err}");
        assert!(err.to_string().contains("000001.png"), "{err}");
    }

    #[test]
    fn a_sixteen_bit_grey_png_is_not_read_as_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000000.png");
        let d = DepthImage::from_raw(2, 2, vec![0.5; 4]).unwrap();
        write_depth_png(&path, &d, 0.001).unwrap();
        let err = read_rgb_png(&path).unwrap_err();
        assert!(
            err.to_string().contains("8-bit RGB") && err.to_string().contains("000000.png"),
            "{err}"
        );
        // 8-bit grey converts without loss.
        let grey = image::GrayImage::from_pixel(2, 2, Luma([7]));
        grey.save(&path).unwrap();
        assert_eq!(read_rgb_png(&path).unwrap().get_pixel(1, 1).0, [7, 7, 7]);
    }

    #[test]
    fn depth_png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        let d = DepthImage::from_raw(3, 2, vec![0.0, 0.25, 1.0, 2.5, 0.001, 65.0]).unwrap();
        write_depth_png(&path, &d, 0.001).unwrap();
        let back = read_depth_png(&path, 0.001).unwrap();
        for (a, b) in d.as_raw().iter().zip(back.as_raw()) {
            assert!((a - b).abs() < 5e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn eight_bit_depth_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        write_rgb_png(&path, &RgbImage::new(2, 2)).unwrap();
        let err = read_depth_png(&path, 0.001).unwrap_err();
        assert!(err.to_string().contains("16-bit"), "{err}");
    }

    #[test]
    fn atomic_write_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_json(&path, &vec![1, 2, 3]).unwrap();
        write_json(&path, &vec![4]).unwrap();
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
        let v: Vec<i32> = read_json(&path).unwrap();
        assert_eq!(v, vec![4]);
    }

    #[test]
    fn a_second_writer_of_one_output_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("data");
        let first = StagedDir::create(&dest, Existing::Refuse).unwrap();
        fs::write(first.path().join("a.txt"), "first").unwrap();
        let err = StagedDir::create(&dest, Existing::Replace).unwrap_err();
        assert!(matches!(err, CoreError::Busy { .. }), "{err}");
        assert!(err.to_string().contains("another process"), "{err}");
        drop(first.commit().unwrap());
        assert!(!lock_path(&dest).exists());
        assert_eq!(fs::read_to_string(dest.join("a.txt")).unwrap(), "first");
        // Once the first writer is done the output can be claimed again.
        let second = StagedDir::create(&dest, Existing::Replace).unwrap();
        fs::write(second.path().join("b.txt"), "second").unwrap();
        drop(second.commit().unwrap());
        assert!(!dest.join("a.txt").exists());
        assert!(leftovers(&dest).unwrap().is_empty());
    }

    #[test]
    fn racing_writers_never_both_succeed() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("race");
        let barrier = std::sync::Barrier::new(8);
        let claimed = std::sync::atomic::AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..8 {
                s.spawn(|| {
                    barrier.wait();
                    if let Ok(lock) = OutputLock::acquire(&dest, Existing::Refuse) {
                        // Hold the claim until every thread has tried.
                        claimed.fetch_add(1, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(200));
                        lock.write_file(b"x").unwrap();
                    }
                });
            }
        });
        assert_eq!(claimed.load(Ordering::SeqCst), 1);
        assert_eq!(fs::read(&dest).unwrap(), b"x");
    }

    #[test]
    fn an_existing_output_is_refused_unless_replacing() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out.json");
        write_output(&dest, b"old", Existing::Refuse).unwrap();
        let err = write_output(&dest, b"new", Existing::Refuse).unwrap_err();
        assert!(matches!(err, CoreError::AlreadyExists { .. }), "{err}");
        assert_eq!(fs::read(&dest).unwrap(), b"old");
        write_output(&dest, b"new", Existing::Replace).unwrap();
        assert_eq!(fs::read(&dest).unwrap(), b"new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn staging_names_are_unique_and_dropped_staging_is_removed() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("model");
        let a = StagedDir::create(&dest, Existing::Refuse).unwrap();
        let a_path = a.path().to_owned();
        let lock = a.commit().unwrap();
        let b = lock.stage_dir().unwrap();
        assert_ne!(a_path, b.path());
        let b_path = b.path().to_owned();
        drop(b);
        assert!(!b_path.exists());
        assert!(dest.is_dir());
    }

    #[test]
    fn leftovers_of_killed_writers_are_cleared_and_others_kept() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("ds");
        fs::create_dir(&dest).unwrap();
        let stale = [
            "ds.partial-123-0",
            "ds.partial",
            "ds.old-77-3",
            ".ds.old4242",
            ".ds.tmp99",
            ".ds.aB3dE9.tmp",
        ];
        for name in &stale[..4] {
            fs::create_dir(dir.path().join(name)).unwrap();
        }
        for name in &stale[4..] {
            fs::write(dir.path().join(name), "x").unwrap();
        }
        let kept = [
            "ds.partial-x",
            "ds2.partial-1-1",
            "ds.old",
            ".ds.json.tmp",
            "dsa",
        ];
        for name in kept {
            fs::write(dir.path().join(name), "keep").unwrap();
        }
        let kinds: Vec<LeftoverKind> = leftovers(&dest).unwrap().iter().map(|l| l.kind).collect();
        assert_eq!(kinds.len(), stale.len(), "{kinds:?}");
        let lock = OutputLock::acquire(&dest, Existing::Replace).unwrap();
        drop(lock);
        for name in stale {
            assert!(!dir.path().join(name).exists(), "{name}");
        }
        for name in kept {
            assert!(dir.path().join(name).exists(), "{name}");
        }
        assert!(dest.is_dir());
    }

    #[test]
    fn an_output_moved_aside_by_a_killed_writer_is_put_back() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("bank");
        let aside = dir.path().join("bank.old-9-0");
        fs::create_dir(&aside).unwrap();
        fs::write(aside.join("bank.json"), "old").unwrap();
        fs::create_dir(dir.path().join("bank.partial-9-1")).unwrap();
        let err = OutputLock::acquire(&dest, Existing::Refuse).unwrap_err();
        assert!(matches!(err, CoreError::AlreadyExists { .. }), "{err}");
        assert_eq!(fs::read_to_string(dest.join("bank.json")).unwrap(), "old");
        assert!(leftovers(&dest).unwrap().is_empty());
    }

    #[test]
    fn outputs_may_not_overlap_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let ep = dir.path().join("ep");
        fs::create_dir(&ep).unwrap();
        fs::write(ep.join("episode.json"), "{}").unwrap();
        let inputs = [ep.as_path()];
        for out in [
            ep.clone(),
            ep.join("episode.json"),
            ep.join("new/dets.json"),
            dir.path().to_owned(),
            dir.path().join("ep/../ep"),
        ] {
            let err = check_output_apart(&out, &inputs).unwrap_err();
            assert!(
                matches!(err, CoreError::OutputOverlapsInput { .. }),
                "{}: {err}",
                out.display()
            );
        }
        check_output_apart(&dir.path().join("dets.json"), &inputs).unwrap();
        check_output_apart(&dir.path().join("ep2"), &inputs).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn atomic_writes_are_not_private() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_atomic(&path, b"x").unwrap();
        let plain = dir.path().join("b.txt");
        fs::write(&plain, b"x").unwrap();
        // The same mode as any file the process creates (0666 less the umask), not 0600.
        let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&path), mode(&plain), "{:o}", mode(&path));
    }
}
