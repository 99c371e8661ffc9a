//! Crash-safe file writing and PNG codecs for the shared formats.
//!
//! Every file is written to a temporary name beside its destination and renamed into place, so
//! a killed run leaves either the old file or the new one, never half of one.

use crate::error::{CoreError, Result};
use crate::frame::{DepthImage, InstanceImage};
use image::{ImageBuffer, Luma, RgbImage};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

fn temp_name(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| CoreError::io(parent, e))?;
    }
    let tmp = temp_name(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(CoreError::io(path, e));
    }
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

/// Reads an 8-bit RGB PNG (other colour types are converted).
pub fn read_rgb_png(path: &Path) -> Result<RgbImage> {
    Ok(open_image(path)?.into_rgb8())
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

/// Replaces directory `dest` by the finished directory `staged` in two renames, so readers
/// never see a half-written directory; an existing `dest` is only removed after the new one
/// is complete.
pub fn replace_dir(staged: &Path, dest: &Path) -> Result<()> {
    if dest.exists() {
        let old = dest.with_file_name(format!(
            ".{}.old{}",
            dest.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            std::process::id()
        ));
        fs::rename(dest, &old).map_err(|e| CoreError::io(dest, e))?;
        fs::rename(staged, dest).map_err(|e| CoreError::io(dest, e))?;
        fs::remove_dir_all(&old).map_err(|e| CoreError::io(&old, e))?;
    } else {
        fs::rename(staged, dest).map_err(|e| CoreError::io(dest, e))?;
    }
    Ok(())
}

/// The staging directory used while building `dest` (`DEST.partial` beside it).
pub fn staging_dir(dest: &Path) -> PathBuf {
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    dest.with_file_name(format!("{name}.partial"))
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
