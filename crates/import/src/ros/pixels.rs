//! Pixels of `sensor_msgs/Image` and `sensor_msgs/CompressedImage` as colour or metric depth.
//!
//! Depth follows ROS REP 118: `16UC1` (and `mono16`) in millimetres, `32FC1` in metres, with 0,
//! NaN or ±inf meaning "no reading" (stored as 0, the episode's "no reading").

use super::wire::{CompressedImage, Image};
use dreamitate_core::{DepthImage, RgbImage};

/// Why an image message could not be turned into pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PixelError {
    /// An encoding or compressed format this importer does not read.
    Unsupported(String),
    /// The message contradicts itself (sizes, lengths) or its payload is corrupt.
    Invalid(String),
}

type Pixels<T> = std::result::Result<T, PixelError>;

/// Millimetres per unit of `16UC1` depth (REP 118).
pub const MILLIMETRE: f64 = 0.001;

/// What a depth image message stores, known before its pixels are decoded: the episode keeps a
/// 16-bit source's unit so its values are written back exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthUnit {
    /// Integer millimetres (`16UC1`, `mono16`, `compressedDepth` of `16UC1`).
    Millimetres,
    /// Floating-point metres (`32FC1`), quantised to millimetres in the episode.
    Metres,
}

/// Rows of `bytes_per_pixel * width` bytes, `step` apart, checked against the data length.
fn rows<'a>(img: &Image<'a>, bytes_per_pixel: usize) -> Pixels<impl Iterator<Item = &'a [u8]>> {
    let (w, h, step) = (img.width as usize, img.height as usize, img.step as usize);
    let row = w * bytes_per_pixel;
    if w == 0 || h == 0 {
        return Err(PixelError::Invalid(format!("image is {w}x{h}")));
    }
    if step < row {
        return Err(PixelError::Invalid(format!(
            "row step {step} is shorter than {w} pixels of {bytes_per_pixel} bytes"
        )));
    }
    let needed = step * (h - 1) + row;
    if img.data.len() < needed {
        return Err(PixelError::Invalid(format!(
            "{w}x{h} {} needs {needed} bytes, the message has {}",
            img.encoding,
            img.data.len()
        )));
    }
    let data = img.data;
    Ok((0..h).map(move |y| &data[y * step..y * step + row]))
}

/// Maps one source pixel's bytes to RGB.
type PixelOrder = fn(&[u8]) -> [u8; 3];

/// Colour of a raw image: `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8`.
pub fn colour_from_image(img: &Image<'_>) -> Pixels<RgbImage> {
    let (bpp, order): (usize, PixelOrder) = match img.encoding.as_str() {
        "rgb8" => (3, |p| [p[0], p[1], p[2]]),
        "bgr8" => (3, |p| [p[2], p[1], p[0]]),
        "rgba8" => (4, |p| [p[0], p[1], p[2]]),
        "bgra8" => (4, |p| [p[2], p[1], p[0]]),
        "mono8" => (1, |p| [p[0]; 3]),
        other => return Err(PixelError::Unsupported(other.to_string())),
    };
    // The rows are checked against the data first, so a damaged header cannot ask for more
    // memory than the message holds.
    let rows = rows(img, bpp)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize * 3);
    for row in rows {
        for p in row.chunks_exact(bpp) {
            out.extend(order(p));
        }
    }
    RgbImage::from_raw(img.width, img.height, out)
        .ok_or_else(|| PixelError::Invalid("colour buffer has the wrong length".into()))
}

/// The unit of a raw depth image's encoding, or why it is not depth.
pub fn depth_unit(encoding: &str) -> Pixels<DepthUnit> {
    match encoding {
        "16UC1" | "mono16" => Ok(DepthUnit::Millimetres),
        "32FC1" => Ok(DepthUnit::Metres),
        other => Err(PixelError::Unsupported(other.to_string())),
    }
}

fn metres_or_none(v: f32) -> f32 {
    if v.is_finite() && v > 0.0 { v } else { 0.0 }
}

/// Metric depth of a raw `16UC1`, `mono16` or `32FC1` image.
pub fn depth_from_image(img: &Image<'_>) -> Pixels<DepthImage> {
    let unit = depth_unit(&img.encoding)?;
    let bpp = match unit {
        DepthUnit::Millimetres => 2,
        DepthUnit::Metres => 4,
    };
    let rows = rows(img, bpp)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize);
    for row in rows {
        for p in row.chunks_exact(bpp) {
            out.push(match (unit, img.is_bigendian) {
                (DepthUnit::Millimetres, false) => {
                    (f64::from(u16::from_le_bytes([p[0], p[1]])) * MILLIMETRE) as f32
                }
                (DepthUnit::Millimetres, true) => {
                    (f64::from(u16::from_be_bytes([p[0], p[1]])) * MILLIMETRE) as f32
                }
                (DepthUnit::Metres, false) => {
                    metres_or_none(f32::from_le_bytes([p[0], p[1], p[2], p[3]]))
                }
                (DepthUnit::Metres, true) => {
                    metres_or_none(f32::from_be_bytes([p[0], p[1], p[2], p[3]]))
                }
            });
        }
    }
    DepthImage::from_raw(img.width, img.height, out).map_err(|e| PixelError::Invalid(e.to_string()))
}

fn decode(data: &[u8]) -> Pixels<image::DynamicImage> {
    let format = image::guess_format(data).map_err(|_| {
        PixelError::Unsupported("compressed data that is neither PNG nor JPEG".into())
    })?;
    if !matches!(format, image::ImageFormat::Png | image::ImageFormat::Jpeg) {
        return Err(PixelError::Unsupported(format!(
            "{format:?} compressed image"
        )));
    }
    image::load_from_memory_with_format(data, format)
        .map_err(|e| PixelError::Invalid(format!("compressed {format:?} does not decode: {e}")))
}

/// Whether a `CompressedImage` holds depth (image_transport's `compressedDepth` plugin).
pub fn is_compressed_depth(format: &str) -> bool {
    format.contains("compressedDepth")
}

/// Colour of a PNG or JPEG `CompressedImage`. The codec's own colour order is used (image
/// transport encodes BGR input into a standard JPEG or PNG, so no channel swap is needed).
pub fn colour_from_compressed(img: &CompressedImage<'_>) -> Pixels<RgbImage> {
    if is_compressed_depth(&img.format) {
        return Err(PixelError::Unsupported(img.format.clone()));
    }
    Ok(decode(img.data)?.into_rgb8())
}

/// Length of compressedDepth's config header: `int32 format`, `float32 depthParam[2]`.
const COMPRESSED_DEPTH_HEADER: usize = 12;

/// The source unit of a `compressedDepth` message, from its format string (`16UC1; ...` or
/// `32FC1; ...`).
pub fn compressed_depth_unit(format: &str) -> Pixels<DepthUnit> {
    if !is_compressed_depth(format) || format.contains("rvl") {
        return Err(PixelError::Unsupported(format.to_string()));
    }
    depth_unit(format.split(';').next().unwrap_or("").trim())
}

/// Metric depth of a `compressedDepth` message: a 12-byte config header and a 16-bit PNG. For
/// `16UC1` sources the PNG holds the millimetres; for `32FC1` sources it holds quantised
/// inverse depth, `depth = a / (q - b)` with `a, b` the header's two parameters and `q = 0` no
/// reading (image_transport_plugins' compressed_depth_image_transport).
pub fn depth_from_compressed(img: &CompressedImage<'_>) -> Pixels<DepthImage> {
    let unit = compressed_depth_unit(&img.format)?;
    let (head, png) = img
        .data
        .split_at_checked(COMPRESSED_DEPTH_HEADER)
        .ok_or_else(|| PixelError::Invalid("compressedDepth shorter than its header".into()))?;
    let param = |i: usize| f32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    let (a, b) = (param(4), param(8));
    let grey = match decode(png)? {
        image::DynamicImage::ImageLuma16(g) => g,
        other => {
            return Err(PixelError::Invalid(format!(
                "compressedDepth PNG must be 16-bit grey, found {:?}",
                other.color()
            )));
        }
    };
    let (w, h) = grey.dimensions();
    let values = grey.into_raw().into_iter().map(|q| match unit {
        DepthUnit::Millimetres => (f64::from(q) * MILLIMETRE) as f32,
        DepthUnit::Metres if q == 0 => 0.0,
        DepthUnit::Metres => metres_or_none(a / (f32::from(q) - b)),
    });
    DepthImage::from_raw(w, h, values.collect()).map_err(|e| PixelError::Invalid(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::wire::Header;

    fn image<'a>(encoding: &str, w: u32, h: u32, step: u32, data: &'a [u8]) -> Image<'a> {
        Image {
            header: Header {
                stamp_ns: 0,
                frame_id: String::new(),
            },
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: false,
            step,
            data,
        }
    }

    #[test]
    fn padded_rows_and_channel_orders() {
        // 2x2 bgr8 with one byte of padding per row.
        let data = [1, 2, 3, 4, 5, 6, 99, 7, 8, 9, 10, 11, 12, 99];
        let rgb = colour_from_image(&image("bgr8", 2, 2, 7, &data)).unwrap();
        assert_eq!(rgb.get_pixel(1, 0).0, [6, 5, 4]);
        assert_eq!(rgb.get_pixel(0, 1).0, [9, 8, 7]);
        let err = colour_from_image(&image("bgr8", 2, 2, 7, &data[..12])).unwrap_err();
        assert!(matches!(err, PixelError::Invalid(_)), "{err:?}");
        assert_eq!(
            colour_from_image(&image("yuv422", 2, 2, 4, &data)).unwrap_err(),
            PixelError::Unsupported("yuv422".into())
        );
    }

    #[test]
    fn depth_units_and_invalid_readings() {
        let mm = [0xE8, 0x03, 0, 0]; // 1000 mm, 0
        let d = depth_from_image(&image("16UC1", 2, 1, 4, &mm)).unwrap();
        assert_eq!(d.as_raw(), &[1.0, 0.0]);
        let mut f = Vec::new();
        for v in [1.5f32, f32::NAN, -1.0, f32::INFINITY] {
            f.extend(v.to_le_bytes());
        }
        let d = depth_from_image(&image("32FC1", 4, 1, 16, &f)).unwrap();
        assert_eq!(d.as_raw(), &[1.5, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn compressed_depth_formats() {
        assert_eq!(
            compressed_depth_unit("16UC1; compressedDepth png"),
            Ok(DepthUnit::Millimetres)
        );
        assert_eq!(
            compressed_depth_unit("32FC1; compressedDepth"),
            Ok(DepthUnit::Metres)
        );
        assert!(matches!(
            compressed_depth_unit("16UC1; compressedDepth rvl"),
            Err(PixelError::Unsupported(_))
        ));
        assert!(matches!(
            compressed_depth_unit("rgb8; jpeg compressed bgr8"),
            Err(PixelError::Unsupported(_))
        ));
    }
}
