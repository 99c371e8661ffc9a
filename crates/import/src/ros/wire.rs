//! Decoders for the few ROS message layouts the importer reads, in both wire formats.
//!
//! ROS 1 serialises fields back to back, little-endian, with `u32` lengths before strings and
//! variable arrays. ROS 2 uses OMG CDR (XCDR1): a 4-byte encapsulation header (its second byte
//! says little- or big-endian), then fields aligned to their own size relative to the end of
//! that header, strings counted *with* a terminating NUL. The message layouts themselves are the
//! same apart from `std_msgs/Header`, which has a `seq` field in ROS 1 only.
//!
//! The importer reads six fixed layouts (`Header`, `Image`, `CompressedImage`, `CameraInfo`,
//! `TFMessage`, `JointState`), so a small reader that knows both formats is used instead of a
//! general serialisation crate: one definition of each message serves both ROS versions, and
//! every length is checked against the buffer, so a corrupt message is an error, never a panic
//! or a huge allocation.

/// Which wire format a message buffer is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// ROS 1 serialisation (rosbag).
    Ros1,
    /// ROS 2 CDR with its encapsulation header (MCAP with `cdr` message encoding).
    Cdr,
}

/// A decoding problem inside one message; the caller adds the file, topic and index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError(pub String);

type Decoded<T> = std::result::Result<T, DecodeError>;

/// Cursor over one serialised message.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Where CDR alignment is counted from (just after the encapsulation header).
    origin: usize,
    wire: Wire,
    big_endian: bool,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], wire: Wire) -> Decoded<Self> {
        match wire {
            Wire::Ros1 => Ok(Self {
                buf,
                pos: 0,
                origin: 0,
                wire,
                big_endian: false,
            }),
            Wire::Cdr => {
                let head = buf
                    .get(..4)
                    .ok_or_else(|| DecodeError("shorter than the CDR header".into()))?;
                // Representation identifiers: 0x0000 CDR_BE, 0x0001 CDR_LE (plain CDR only;
                // PL_CDR and XCDR2 are not what ROS 2 writes for these messages).
                let big_endian = match (head[0], head[1]) {
                    (0, 0) => true,
                    (0, 1) => false,
                    (a, b) => {
                        return Err(DecodeError(format!(
                            "unsupported CDR representation 0x{a:02x}{b:02x}"
                        )));
                    }
                };
                Ok(Self {
                    buf,
                    pos: 4,
                    origin: 4,
                    wire,
                    big_endian,
                })
            }
        }
    }

    fn align(&mut self, size: usize) {
        if self.wire == Wire::Cdr {
            let offset = self.pos - self.origin;
            self.pos += (size - offset % size) % size;
        }
    }

    fn take(&mut self, n: usize) -> Decoded<&'a [u8]> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                DecodeError(format!(
                    "message ends after {} bytes, {n} more needed at byte {}",
                    self.buf.len(),
                    self.pos
                ))
            })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Decoded<[u8; N]> {
        self.align(N);
        let mut b = [0u8; N];
        b.copy_from_slice(self.take(N)?);
        if self.big_endian {
            b.reverse();
        }
        Ok(b)
    }

    fn u8(&mut self) -> Decoded<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32(&mut self) -> Decoded<u32> {
        Ok(u32::from_le_bytes(self.fixed()?))
    }

    fn i32(&mut self) -> Decoded<i32> {
        Ok(i32::from_le_bytes(self.fixed()?))
    }

    fn f64(&mut self) -> Decoded<f64> {
        Ok(f64::from_le_bytes(self.fixed()?))
    }

    /// A sequence length, checked against the bytes left so a corrupt length cannot ask for a
    /// huge allocation.
    fn seq_len(&mut self, element_size: usize) -> Decoded<usize> {
        let n = self.u32()? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(element_size) > left {
            return Err(DecodeError(format!(
                "sequence of {n} elements at byte {} is longer than the {left} bytes left",
                self.pos
            )));
        }
        Ok(n)
    }

    fn string(&mut self) -> Decoded<String> {
        let n = self.seq_len(1)?;
        let mut bytes = self.take(n)?;
        if self.wire == Wire::Cdr {
            // CDR counts the terminating NUL.
            match bytes.split_last() {
                Some((0, rest)) => bytes = rest,
                _ => return Err(DecodeError("CDR string without its terminating NUL".into())),
            }
        }
        String::from_utf8(bytes.to_vec()).map_err(|_| DecodeError("string is not UTF-8".into()))
    }

    fn bytes(&mut self) -> Decoded<&'a [u8]> {
        let n = self.seq_len(1)?;
        self.take(n)
    }

    fn f64_seq(&mut self) -> Decoded<Vec<f64>> {
        let n = self.seq_len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }

    fn f64_array<const N: usize>(&mut self) -> Decoded<[f64; N]> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64()?;
        }
        Ok(a)
    }

    fn string_seq(&mut self) -> Decoded<Vec<String>> {
        let n = self.seq_len(4)?;
        (0..n).map(|_| self.string()).collect()
    }

    fn header(&mut self) -> Decoded<Header> {
        let (sec, nanosec) = match self.wire {
            Wire::Ros1 => {
                let _seq = self.u32()?;
                (i64::from(self.u32()?), self.u32()?)
            }
            Wire::Cdr => (i64::from(self.i32()?), self.u32()?),
        };
        Ok(Header {
            stamp_ns: sec * 1_000_000_000 + i64::from(nanosec),
            frame_id: self.string()?,
        })
    }
}

/// `std_msgs/Header`: when and in which frame the data was taken.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// Sensor time in nanoseconds since the epoch (0 when the driver left it unset).
    pub stamp_ns: i64,
    pub frame_id: String,
}

/// `sensor_msgs/Image`; `data` borrows the message buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    /// Bytes per row, which may include padding.
    pub step: u32,
    pub data: &'a [u8],
}

/// `sensor_msgs/CompressedImage`; `data` borrows the message buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    pub header: Header,
    /// image_transport's description, e.g. `rgb8; jpeg compressed bgr8` or
    /// `16UC1; compressedDepth png`.
    pub format: String,
    pub data: &'a [u8],
}

/// The parts of `sensor_msgs/CameraInfo` the importer uses.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Row-major 3x3 camera matrix of the raw image.
    pub k: [f64; 9],
    /// Row-major 3x4 projection matrix of the rectified image.
    pub p: [f64; 12],
}

/// One `geometry_msgs/TransformStamped`: `parent_from_child`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: [f64; 3],
    /// `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// `sensor_msgs/JointState` (velocities and efforts are not kept).
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
}

/// Only the header, which every image message starts with (the first pass needs no pixels).
pub fn header(buf: &[u8], wire: Wire) -> Decoded<Header> {
    Reader::new(buf, wire)?.header()
}

pub fn image(buf: &[u8], wire: Wire) -> Decoded<Image<'_>> {
    let mut r = Reader::new(buf, wire)?;
    Ok(Image {
        header: r.header()?,
        height: r.u32()?,
        width: r.u32()?,
        encoding: r.string()?,
        is_bigendian: r.u8()? != 0,
        step: r.u32()?,
        data: r.bytes()?,
    })
}

pub fn compressed_image(buf: &[u8], wire: Wire) -> Decoded<CompressedImage<'_>> {
    let mut r = Reader::new(buf, wire)?;
    Ok(CompressedImage {
        header: r.header()?,
        format: r.string()?,
        data: r.bytes()?,
    })
}

pub fn camera_info(buf: &[u8], wire: Wire) -> Decoded<CameraInfo> {
    let mut r = Reader::new(buf, wire)?;
    let header = r.header()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let distortion_model = r.string()?;
    let d = r.f64_seq()?;
    let k = r.f64_array::<9>()?;
    let _r = r.f64_array::<9>()?;
    let p = r.f64_array::<12>()?;
    Ok(CameraInfo {
        header,
        height,
        width,
        distortion_model,
        d,
        k,
        p,
    })
}

pub fn tf_message(buf: &[u8], wire: Wire) -> Decoded<Vec<Transform>> {
    let mut r = Reader::new(buf, wire)?;
    // A TransformStamped is at least 68 bytes in either format.
    let n = r.seq_len(68)?;
    (0..n)
        .map(|_| {
            Ok(Transform {
                header: r.header()?,
                child_frame_id: r.string()?,
                translation: r.f64_array::<3>()?,
                rotation: r.f64_array::<4>()?,
            })
        })
        .collect()
}

pub fn joint_state(buf: &[u8], wire: Wire) -> Decoded<JointState> {
    let mut r = Reader::new(buf, wire)?;
    let header = r.header()?;
    let name = r.string_seq()?;
    let position = r.f64_seq()?;
    if position.len() != name.len() {
        return Err(DecodeError(format!(
            "{} joint names but {} positions",
            name.len(),
            position.len()
        )));
    }
    Ok(JointState {
        header,
        name,
        position,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CDR header message written by hand: alignment of the string after the stamp.
    #[test]
    fn cdr_header_and_alignment() {
        let mut b = vec![0, 1, 0, 0];
        b.extend(5i32.to_le_bytes());
        b.extend(7u32.to_le_bytes());
        b.extend(4u32.to_le_bytes());
        b.extend(b"cam\0");
        // JointState continues: one name, then the f64 sequence aligned to 8.
        b.extend(1u32.to_le_bytes());
        b.extend(3u32.to_le_bytes());
        b.extend(b"j1\0");
        b.push(0); // pad to 4 for the sequence length
        b.extend(1u32.to_le_bytes());
        // The double starts at offset 32 from the header's end: aligned, no padding.
        b.extend(0.25f64.to_le_bytes());
        let js = joint_state(&b, Wire::Cdr).unwrap();
        assert_eq!(js.header.stamp_ns, 5_000_000_007);
        assert_eq!(js.header.frame_id, "cam");
        assert_eq!(js.name, vec!["j1".to_string()]);
        assert_eq!(js.position, vec![0.25]);
    }

    #[test]
    fn big_endian_cdr() {
        let mut b = vec![0, 0, 0, 0];
        b.extend(5i32.to_be_bytes());
        b.extend(7u32.to_be_bytes());
        b.extend(1u32.to_be_bytes());
        b.push(0);
        assert_eq!(header(&b, Wire::Cdr).unwrap().stamp_ns, 5_000_000_007);
    }

    #[test]
    fn truncated_and_oversized_lengths_are_errors() {
        let mut b = vec![0u8; 12];
        b.extend(9u32.to_le_bytes());
        b.extend(b"abc");
        // The length is checked before the bytes are taken.
        let err = header(&b[..b.len() - 1], Wire::Ros1).unwrap_err();
        assert!(err.0.contains("longer than"), "{err:?}");
        let mut c = vec![0u8; 12];
        c.extend(u32::MAX.to_le_bytes());
        assert!(image(&c, Wire::Ros1).is_err());
        assert!(header(&[0, 1], Wire::Cdr).is_err());
        assert!(
            header(&[0, 2, 0, 0], Wire::Cdr)
                .unwrap_err()
                .0
                .contains("representation")
        );
    }

    #[test]
    fn cdr_string_needs_its_nul() {
        let mut b = vec![0, 1, 0, 0];
        b.extend([0u8; 8]);
        b.extend(2u32.to_le_bytes());
        b.extend(b"ab");
        assert!(header(&b, Wire::Cdr).unwrap_err().0.contains("NUL"));
    }
}
