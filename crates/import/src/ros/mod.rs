//! ROS recordings (ROS 1 bags and MCAP files): which topics hold what, the first pass that
//! learns timestamps, intrinsics, `/tf` and joint states, and the second that decodes frames.

pub(crate) mod bag;
pub(crate) mod mcap;
pub(crate) mod pixels;
pub(crate) mod wire;

use crate::error::{ImportError, Result};
use crate::plan::Pairing;
use crate::source::{PoseSource, Recording, Scan};
use crate::track::{JointTrack, TfTree, isometry};
use crate::{Progress, StreamInfo, Topics};
use dreamitate_core::{DepthImage, Frame, Intrinsics, RgbImage};
use pixels::PixelError;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use wire::{DecodeError, Wire};

/// MCAP's name for ROS 1 serialisation (what a ROS 1 bag holds).
pub(crate) const ROS1_ENCODING: &str = "ros1";

/// One message as the container stores it.
pub(crate) struct RawMessage<'a> {
    pub topic: &'a str,
    /// As written in the file (`sensor_msgs/Image` or `sensor_msgs/msg/Image`).
    pub message_type: &'a str,
    /// `ros1`, `cdr`, or another MCAP message encoding.
    pub encoding: &'a str,
    /// When the recorder received it (ns since the epoch).
    pub log_time_ns: i64,
    pub data: &'a [u8],
}

/// A container of ROS messages.
pub(crate) trait MessageSource {
    fn path(&self) -> &Path;
    /// Calls `f` for every message in file order.
    fn for_each(&mut self, f: &mut dyn FnMut(RawMessage<'_>) -> Result<()>) -> Result<()>;
}

/// The message types the importer reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Image,
    CompressedImage,
    CameraInfo,
    Tf,
    JointState,
    Other,
}

impl Kind {
    /// From a ROS 1 (`pkg/Type`) or ROS 2 (`pkg/msg/Type`) type name.
    fn of(message_type: &str) -> Self {
        match message_type.replace("/msg/", "/").as_str() {
            "sensor_msgs/Image" => Kind::Image,
            "sensor_msgs/CompressedImage" => Kind::CompressedImage,
            "sensor_msgs/CameraInfo" => Kind::CameraInfo,
            "tf2_msgs/TFMessage" | "tf/tfMessage" => Kind::Tf,
            "sensor_msgs/JointState" => Kind::JointState,
            _ => Kind::Other,
        }
    }

    fn is_image(self) -> bool {
        matches!(self, Kind::Image | Kind::CompressedImage)
    }
}

fn wire_of(encoding: &str) -> Option<Wire> {
    match encoding {
        "cdr" => Some(Wire::Cdr),
        ROS1_ENCODING => Some(Wire::Ros1),
        _ => None,
    }
}

/// One message kept by the first pass: its log time and bytes.
#[derive(Debug)]
struct Kept {
    log_time_ns: i64,
    data: Vec<u8>,
}

/// A header stamp, or the log time where the driver left the stamp unset (0).
fn stamp_or_log(stamp_ns: i64, log_time_ns: i64) -> i64 {
    if stamp_ns > 0 { stamp_ns } else { log_time_ns }
}

/// What the first pass keeps of one topic.
#[derive(Debug)]
struct TopicScan {
    message_type: String,
    kind: Kind,
    encoding: String,
    count: usize,
    first_log_ns: i64,
    last_log_ns: i64,
    /// Images: each message's header stamp (its log time where the stamp is unset).
    stamps: Vec<i64>,
    /// The first message whose header did not decode, with its index.
    bad_header: Option<(usize, DecodeError)>,
    /// Images and CameraInfo: the first message; tf and joint states: all of them; each with
    /// its log time.
    kept: Vec<Kept>,
}

/// Everything the first pass learned, topic by topic.
struct Survey {
    topics: BTreeMap<String, TopicScan>,
}

fn survey(source: &mut dyn MessageSource, progress: &mut dyn FnMut(Progress)) -> Result<Survey> {
    let mut topics: BTreeMap<String, TopicScan> = BTreeMap::new();
    let mut messages = 0u64;
    source.for_each(&mut |m| {
        let t = topics
            .entry(m.topic.to_string())
            .or_insert_with(|| TopicScan {
                message_type: m.message_type.to_string(),
                kind: Kind::of(m.message_type),
                encoding: m.encoding.to_string(),
                count: 0,
                first_log_ns: m.log_time_ns,
                last_log_ns: m.log_time_ns,
                stamps: Vec::new(),
                bad_header: None,
                kept: Vec::new(),
            });
        let index = t.count;
        t.count += 1;
        // Only the messages the scan needs again are copied.
        let keep = || Kept {
            log_time_ns: m.log_time_ns,
            data: m.data.to_vec(),
        };
        t.first_log_ns = t.first_log_ns.min(m.log_time_ns);
        t.last_log_ns = t.last_log_ns.max(m.log_time_ns);
        match (t.kind, wire_of(m.encoding)) {
            (kind, Some(w)) if kind.is_image() => {
                match wire::header(m.data, w) {
                    Ok(h) => t.stamps.push(stamp_or_log(h.stamp_ns, m.log_time_ns)),
                    Err(e) => {
                        t.bad_header.get_or_insert((index, e));
                        t.stamps.push(m.log_time_ns);
                    }
                }
                if index == 0 {
                    t.kept.push(keep());
                }
            }
            (Kind::CameraInfo, _) if index == 0 => t.kept.push(keep()),
            (Kind::Tf | Kind::JointState, _) => t.kept.push(keep()),
            _ => {}
        }
        messages += 1;
        if messages.is_multiple_of(256) {
            progress(Progress::Scanned { messages });
        }
        Ok(())
    })?;
    progress(Progress::Scanned { messages });
    Ok(Survey { topics })
}

/// The topics of a recording with their types, counts and rates.
pub(crate) fn list(
    source: &mut dyn MessageSource,
    progress: &mut dyn FnMut(Progress),
) -> Result<Vec<StreamInfo>> {
    let s = survey(source, progress)?;
    Ok(s.topics
        .into_iter()
        .map(|(name, t)| StreamInfo {
            name,
            message_type: t.message_type,
            count: t.count,
            span_ns: Some((t.first_log_ns, t.last_log_ns)),
        })
        .collect())
}

/// The chosen topic of each role.
#[derive(Debug, Clone)]
struct Chosen {
    colour: String,
    depth: String,
    camera_info: Option<String>,
    tf: Vec<String>,
    joints: Option<String>,
}

fn is_depth_name(topic: &str) -> bool {
    topic.to_ascii_lowercase().contains("depth")
}

/// Preference of a topic as the colour stream: a colour-sounding name, a raw image (exact
/// pixels) over a compressed one, then the driver's conventional `image_raw` / `image_rect_color`.
fn colour_score(topic: &str, t: &TopicScan) -> (bool, bool, bool) {
    let lower = topic.to_ascii_lowercase();
    (
        lower.contains("color") || lower.contains("colour") || lower.contains("rgb"),
        t.kind == Kind::Image,
        lower.ends_with("image_raw") || lower.ends_with("image_rect_color"),
    )
}

/// Preference as the depth stream: registered to colour by name (RealSense
/// `aligned_depth_to_color`, openni `depth_registered`, Azure Kinect `depth_to_rgb`), then raw.
fn depth_score(topic: &str, t: &TopicScan) -> (bool, bool, bool) {
    let lower = topic.to_ascii_lowercase();
    (
        lower.contains("aligned")
            || lower.contains("registered")
            || lower.contains("depth_to_rgb")
            || lower.contains("depth_to_color"),
        t.kind == Kind::Image,
        lower.ends_with("image_raw") || lower.ends_with("image_rect_raw"),
    )
}

/// Path segments two topics share from the start.
fn shared_prefix(a: &str, b: &str) -> usize {
    a.split('/')
        .zip(b.split('/'))
        .take_while(|(x, y)| x == y)
        .count()
}

fn names_of(s: &Survey, pred: impl Fn(&TopicScan) -> bool) -> String {
    let v: Vec<&str> = s
        .topics
        .iter()
        .filter(|(_, t)| pred(t))
        .map(|(n, _)| n.as_str())
        .collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

fn choose(path: &Path, s: &Survey, want: &Topics) -> Result<Chosen> {
    let topic_err = |message: String| ImportError::Topic {
        path: path.to_owned(),
        message,
    };
    let check = |role: &str, name: &str, ok: &dyn Fn(Kind) -> bool| -> Result<()> {
        match s.topics.get(name) {
            None => Err(topic_err(format!(
                "{role} topic '{name}' is not in the recording (topics: {})",
                names_of(s, |_| true)
            ))),
            Some(t) if !ok(t.kind) => Err(topic_err(format!(
                "{role} topic '{name}' has type {}, which cannot be a {role} stream",
                t.message_type
            ))),
            Some(_) => Ok(()),
        }
    };
    let best = |role: &str,
                explicit: &Option<String>,
                filter: &dyn Fn(&str, &TopicScan) -> bool,
                score: &dyn Fn(&str, &TopicScan) -> (bool, bool, bool)|
     -> Result<String> {
        if let Some(name) = explicit {
            check(role, name, &|k| k.is_image())?;
            return Ok(name.clone());
        }
        s.topics
            .iter()
            .filter(|(n, t)| t.kind.is_image() && filter(n, t))
            // Highest score first; among equals the alphabetically first, so the choice is
            // the same on every run.
            .max_by(|(na, ta), (nb, tb)| score(na, ta).cmp(&score(nb, tb)).then(nb.cmp(na)))
            .map(|(n, _)| n.clone())
            .ok_or_else(|| {
                topic_err(format!(
                    "no {role} image topic found (image topics: {}); name one with --topics {role}=TOPIC",
                    names_of(s, |t| t.kind.is_image())
                ))
            })
    };
    let colour = best(
        "colour",
        &want.colour,
        &|n, _| !is_depth_name(n),
        &colour_score,
    )?;
    let depth = best("depth", &want.depth, &|n, _| is_depth_name(n), &depth_score)?;
    let camera_info = match &want.camera_info {
        Some(name) => {
            check("camera_info", name, &|k| k == Kind::CameraInfo)?;
            Some(name.clone())
        }
        // The CameraInfo beside the colour image (same namespace).
        None => s
            .topics
            .iter()
            .filter(|(_, t)| t.kind == Kind::CameraInfo)
            .max_by(|(a, _), (b, _)| {
                shared_prefix(a, &colour)
                    .cmp(&shared_prefix(b, &colour))
                    .then(b.cmp(a))
            })
            .map(|(n, _)| n.clone()),
    };
    let tf = match &want.tf {
        Some(name) => {
            check("tf", name, &|k| k == Kind::Tf)?;
            vec![name.clone()]
        }
        None => ["/tf", "/tf_static"]
            .iter()
            .filter(|n| s.topics.get(**n).is_some_and(|t| t.kind == Kind::Tf))
            .map(|n| n.to_string())
            .collect(),
    };
    let joints = match &want.joints {
        Some(name) => {
            check("joints", name, &|k| k == Kind::JointState)?;
            Some(name.clone())
        }
        None => {
            let all: Vec<&String> = s
                .topics
                .iter()
                .filter(|(_, t)| t.kind == Kind::JointState)
                .map(|(n, _)| n)
                .collect();
            all.iter()
                .find(|n| n.as_str() == "/joint_states")
                .or(all.first())
                .map(|n| n.to_string())
        }
    };
    Ok(Chosen {
        colour,
        depth,
        camera_info,
        tf,
        joints,
    })
}

/// A ROS recording opened for import.
pub(crate) struct RosRecording {
    source: Box<dyn MessageSource>,
    topics: Topics,
    chosen: Option<Chosen>,
}

impl RosRecording {
    pub fn new(source: Box<dyn MessageSource>, topics: Topics) -> Self {
        Self {
            source,
            topics,
            chosen: None,
        }
    }
}

fn message_err(path: &Path, topic: &str, index: usize, message: impl Into<String>) -> ImportError {
    ImportError::Message {
        path: path.to_owned(),
        topic: topic.to_string(),
        index,
        message: message.into(),
    }
}

fn wire_for(path: &Path, topic: &str, t: &TopicScan) -> Result<Wire> {
    wire_of(&t.encoding).ok_or_else(|| ImportError::Topic {
        path: path.to_owned(),
        message: format!(
            "topic {topic} is encoded as '{}', not as ROS messages (ros1 or cdr)",
            t.encoding
        ),
    })
}

/// A decoded image of one role.
enum Decoded {
    Colour(RgbImage),
    Depth(DepthImage),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Colour,
    Depth,
}

/// Pixels of one image message for a role, with errors that name the message.
fn decode_image(
    path: &Path,
    topic: &str,
    index: usize,
    kind: Kind,
    w: Wire,
    role: Role,
    data: &[u8],
) -> Result<(Decoded, String)> {
    let bad = |e: DecodeError| message_err(path, topic, index, e.0);
    let pixel = |e: PixelError| match e {
        PixelError::Unsupported(encoding) => ImportError::UnknownEncoding {
            path: path.to_owned(),
            topic: topic.to_string(),
            encoding,
        },
        PixelError::Invalid(m) => message_err(path, topic, index, m),
    };
    match kind {
        Kind::Image => {
            let img = wire::image(data, w).map_err(bad)?;
            let d = match role {
                Role::Colour => Decoded::Colour(pixels::colour_from_image(&img).map_err(pixel)?),
                Role::Depth => Decoded::Depth(pixels::depth_from_image(&img).map_err(pixel)?),
            };
            Ok((d, img.header.frame_id))
        }
        Kind::CompressedImage => {
            let img = wire::compressed_image(data, w).map_err(bad)?;
            let d = match role {
                Role::Colour => {
                    Decoded::Colour(pixels::colour_from_compressed(&img).map_err(pixel)?)
                }
                Role::Depth => Decoded::Depth(pixels::depth_from_compressed(&img).map_err(pixel)?),
            };
            Ok((d, img.header.frame_id))
        }
        _ => Err(message_err(path, topic, index, "not an image message")),
    }
}

fn size_of(d: &Decoded) -> (u32, u32) {
    match d {
        Decoded::Colour(c) => c.dimensions(),
        Decoded::Depth(d) => (d.width(), d.height()),
    }
}

impl Recording for RosRecording {
    fn scan(&mut self, progress: &mut dyn FnMut(Progress)) -> Result<Scan> {
        let path = self.source.path().to_owned();
        let s = survey(self.source.as_mut(), progress)?;
        let chosen = choose(&path, &s, &self.topics)?;
        let mut warnings = Vec::new();
        let mut sizes = [(0, 0); 2];
        let mut frame_ids = [String::new(), String::new()];
        for (k, (role, topic)) in [(Role::Colour, &chosen.colour), (Role::Depth, &chosen.depth)]
            .into_iter()
            .enumerate()
        {
            let t = &s.topics[topic];
            let w = wire_for(&path, topic, t)?;
            if let Some((index, e)) = &t.bad_header {
                return Err(message_err(&path, topic, *index, e.0.clone()));
            }
            let first = t
                .kept
                .first()
                .ok_or_else(|| message_err(&path, topic, 0, "topic has no messages"))?;
            let (img, frame_id) = decode_image(&path, topic, 0, t.kind, w, role, &first.data)?;
            sizes[k] = size_of(&img);
            frame_ids[k] = frame_id;
        }
        let [colour_frame, depth_frame] = &frame_ids;
        if !colour_frame.is_empty() && !depth_frame.is_empty() && colour_frame != depth_frame {
            return Err(ImportError::NotRegistered {
                path,
                message: format!(
                    "colour ({}) is in frame '{colour_frame}' but depth ({}) is in frame '{depth_frame}'; \
                     choose a depth topic registered to colour (e.g. aligned_depth_to_color or depth_registered)",
                    chosen.colour, chosen.depth
                ),
            });
        }

        let mut camera_frame = colour_frame.clone();
        let intrinsics = match &chosen.camera_info {
            Some(topic) => {
                let t = &s.topics[topic];
                let w = wire_for(&path, topic, t)?;
                let first = t
                    .kept
                    .first()
                    .ok_or_else(|| message_err(&path, topic, 0, "topic has no messages"))?;
                let info = wire::camera_info(&first.data, w)
                    .map_err(|e| message_err(&path, topic, 0, e.0))?;
                let [fx, _, cx, _, fy, cy, ..] = info.k;
                if camera_frame.is_empty() {
                    camera_frame = info.header.frame_id.clone();
                }
                if info.d.iter().any(|&d| d != 0.0) {
                    warnings.push(format!(
                        "{topic}: distortion ({}) is not undone; the images are imported as recorded",
                        info.distortion_model
                    ));
                }
                let finite = [fx, fy, cx, cy].iter().all(|v| v.is_finite());
                if !(finite && fx > 0.0 && fy > 0.0) {
                    return Err(ImportError::MissingIntrinsics {
                        path,
                        message: format!(
                            "{topic}: the camera matrix K is zero or not finite (an uncalibrated camera); give --intrinsics"
                        ),
                    });
                }
                Some(Intrinsics {
                    fx,
                    fy,
                    cx,
                    cy,
                    width: info.width,
                    height: info.height,
                })
            }
            None => None,
        };

        let mut tree = TfTree::default();
        for topic in &chosen.tf {
            let t = &s.topics[topic];
            let w = wire_for(&path, topic, t)?;
            for (index, kept) in t.kept.iter().enumerate() {
                let transforms = wire::tf_message(&kept.data, w)
                    .map_err(|e| message_err(&path, topic, index, e.0))?;
                for tr in transforms {
                    let pose = isometry(tr.translation, tr.rotation).ok_or_else(|| {
                        message_err(
                            &path,
                            topic,
                            index,
                            format!(
                                "transform to '{}' is not a rigid transform",
                                tr.child_frame_id
                            ),
                        )
                    })?;
                    tree.insert(
                        &tr.header.frame_id,
                        &tr.child_frame_id,
                        stamp_or_log(tr.header.stamp_ns, kept.log_time_ns),
                        pose,
                    )
                    .map_err(|m| message_err(&path, topic, index, m))?;
                }
            }
        }
        let camera_pose = if tree.is_empty() || camera_frame.is_empty() {
            PoseSource::Unknown
        } else {
            PoseSource::Tf {
                tree,
                frame: camera_frame,
            }
        };

        let mut joints = JointTrack::default();
        if let Some(topic) = &chosen.joints {
            let t = &s.topics[topic];
            let w = wire_for(&path, topic, t)?;
            for (index, kept) in t.kept.iter().enumerate() {
                let js = wire::joint_state(&kept.data, w)
                    .map_err(|e| message_err(&path, topic, index, e.0))?;
                joints
                    .push(
                        stamp_or_log(js.header.stamp_ns, kept.log_time_ns),
                        &js.name,
                        &js.position,
                    )
                    .map_err(|m| message_err(&path, topic, index, m))?;
            }
        }

        let mut sources = BTreeMap::new();
        sources.insert("colour".to_string(), chosen.colour.clone());
        sources.insert("depth".to_string(), chosen.depth.clone());
        if let Some(t) = &chosen.camera_info {
            sources.insert("camera_info".into(), t.clone());
        }
        if !chosen.tf.is_empty() {
            sources.insert("tf".into(), chosen.tf.join(","));
        }
        if let Some(t) = &chosen.joints {
            sources.insert("joints".into(), t.clone());
        }
        let scan = Scan {
            colour_times: s.topics[&chosen.colour].stamps.clone(),
            depth_times: s.topics[&chosen.depth].stamps.clone(),
            colour_size: sizes[0],
            depth_size: sizes[1],
            intrinsics,
            depth_scale: pixels::MILLIMETRE,
            camera_pose,
            joints,
            sources,
            warnings,
        };
        self.chosen = Some(chosen);
        Ok(scan)
    }

    fn load(
        &mut self,
        frames: &[Pairing],
        emit: &mut dyn FnMut(usize, Frame) -> Result<()>,
    ) -> Result<()> {
        let chosen = self
            .chosen
            .clone()
            .ok_or_else(|| ImportError::Options("load before scan".into()))?;
        let path = self.source.path().to_owned();
        let colour_wanted: HashMap<usize, usize> = frames
            .iter()
            .enumerate()
            .map(|(k, p)| (p.colour, k))
            .collect();
        let depth_wanted: HashMap<usize, usize> = frames
            .iter()
            .enumerate()
            .map(|(k, p)| (p.depth, k))
            .collect();
        let mut pending: HashMap<usize, (Option<RgbImage>, Option<DepthImage>)> = HashMap::new();
        let mut seen = [0usize; 2];
        self.source.for_each(&mut |m| {
            let (role, wanted, slot) = if m.topic == chosen.colour {
                (Role::Colour, &colour_wanted, 0)
            } else if m.topic == chosen.depth {
                (Role::Depth, &depth_wanted, 1)
            } else {
                return Ok(());
            };
            let index = seen[slot];
            seen[slot] += 1;
            let Some(&k) = wanted.get(&index) else {
                return Ok(());
            };
            let w = wire_of(m.encoding)
                .ok_or_else(|| message_err(&path, m.topic, index, "not a ROS message"))?;
            let (img, _) = decode_image(
                &path,
                m.topic,
                index,
                Kind::of(m.message_type),
                w,
                role,
                m.data,
            )?;
            let entry = pending.entry(k).or_default();
            match img {
                Decoded::Colour(c) => entry.0 = Some(c),
                Decoded::Depth(d) => entry.1 = Some(d),
            }
            if entry.0.is_none() || entry.1.is_none() {
                return Ok(());
            }
            if let Some((Some(c), Some(d))) = pending.remove(&k) {
                let (cw, ch) = c.dimensions();
                let frame = Frame::new(c, d).map_err(|_| ImportError::NotRegistered {
                    path: path.clone(),
                    message: format!(
                        "frame {k}: colour is {cw}x{ch} but depth ({}) is another size",
                        chosen.depth
                    ),
                })?;
                emit(k, frame)?;
            }
            Ok(())
        })?;
        if let Some(k) = pending.keys().min() {
            return Err(ImportError::corrupt(
                &path,
                format!(
                    "frame {k}: its colour or depth image vanished between two reads of the file"
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_of_both_ros_versions() {
        assert_eq!(Kind::of("sensor_msgs/Image"), Kind::Image);
        assert_eq!(
            Kind::of("sensor_msgs/msg/CompressedImage"),
            Kind::CompressedImage
        );
        assert_eq!(Kind::of("tf/tfMessage"), Kind::Tf);
        assert_eq!(Kind::of("tf2_msgs/msg/TFMessage"), Kind::Tf);
        assert_eq!(Kind::of("std_msgs/String"), Kind::Other);
        assert_eq!(wire_of("json"), None);
    }

    #[test]
    fn unset_stamps_fall_back_to_log_time_and_info_is_matched_by_namespace() {
        assert_eq!(stamp_or_log(0, 7), 7);
        assert_eq!(stamp_or_log(5, 7), 5);
        assert_eq!(
            shared_prefix("/camera/color/image_raw", "/camera/color/camera_info"),
            3
        );
        assert_eq!(
            shared_prefix("/camera/depth/camera_info", "/camera/color/x"),
            2
        );
    }
}
