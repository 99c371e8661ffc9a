//! The tracked 3D centroids drawn over the frames they were measured in: per object a marker
//! at its centroid projected through the view's recorded camera and a trail of its recent
//! steps, and a band along the bottom of every frame where an object's estimate was coasted
//! or held (no detection accepted) or re-acquired after such a gap.
//!
//! Drawn from the run's own [`TrackLog`]s (the demonstration's, written with the run, and each
//! rendered rollout's, in its record), never from the simulator's truth: the page shows what
//! the method saw.

use crate::anim::{self, MAX_FRAMES};
use crate::html::{Img, Page};
use crate::{ReportError, Result};
use dreamitate_core::{Recording, RgbImage, io};
use dreamitate_detect::overlay::{draw_text, label_colours};
use dreamitate_imitate::agent::RolloutRecord;
use dreamitate_imitate::tracked::{TrackLog, TrackedStatus, TrackedStep};
use std::path::Path;

/// Steps of trail drawn behind each marker.
pub const TRAIL: usize = 8;
/// Height of the status band at the bottom of a frame, pixels.
pub const BAND: u32 = 8;
/// The band's colour where an object coasted or was held.
pub const COAST: [u8; 3] = [230, 140, 0];
/// The band's colour where an object was re-acquired (and none coasted).
pub const REACQUIRED: [u8; 3] = [0, 150, 60];

/// Pixel of world point `p` in `step`'s camera, in an image of `width` × `height` (the
/// intrinsics scaled when the image was resized); `None` behind the camera.
pub fn project(step: &TrackedStep, p: [f64; 3], width: u32, height: u32) -> Option<[f64; 2]> {
    let cam = &step.camera;
    let k = if (cam.intrinsics.width, cam.intrinsics.height) == (width, height) {
        cam.intrinsics
    } else {
        cam.intrinsics.scaled(width, height)
    };
    k.project(cam.pose.inverse().transform_point(p))
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

/// A line of `c` from `a` to `b` (one pixel per step along the longer axis).
fn line(img: &mut RgbImage, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
    let n = (b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil().max(1.0) as usize;
    for i in 0..=n.min(4096) {
        let t = i as f64 / n as f64;
        put(
            img,
            (a[0] + t * (b[0] - a[0])).floor() as i64,
            (a[1] + t * (b[1] - a[1])).floor() as i64,
            c,
        );
    }
}

/// A ring of radius 3 in `c` around a one-pixel black dot at `p`, edged in white and then
/// black so that it reads on the object it marks (a red ring on the red cube) and on any
/// background; the centre is in `c` (hollow) for an estimate not measured this step.
fn marker(img: &mut RgbImage, p: [f64; 2], c: [u8; 3], measured: bool) {
    let (x, y) = (p[0].floor() as i64, p[1].floor() as i64);
    for dy in -5i64..=5 {
        for dx in -5i64..=5 {
            let colour = match dx * dx + dy * dy {
                5..=12 => c,
                13..=20 => [255, 255, 255],
                21..=29 => [0, 0, 0],
                _ => continue,
            };
            put(img, x + dx, y + dy, colour);
        }
    }
    put(img, x, y, if measured { [0, 0, 0] } else { c });
}

/// What the band of `step` says: the objects coasted or held, else those re-acquired.
fn band_of(log: &TrackLog, step: &TrackedStep) -> Option<([u8; 3], String)> {
    let named = |want: &dyn Fn(TrackedStatus) -> bool| -> Vec<String> {
        log.labels
            .iter()
            .zip(&step.objects)
            .filter(|(_, o)| want(o.status))
            .map(|(l, o)| format!("{} {l}", o.status.name()))
            .collect()
    };
    let bridged = named(&|s| s.bridged());
    if !bridged.is_empty() {
        return Some((COAST, bridged.join(", ")));
    }
    let back = named(&|s| s == TrackedStatus::Reacquired);
    (!back.is_empty()).then(|| (REACQUIRED, back.join(", ")))
}

/// Draws step `k` of `log` on `img`: each object's trail over the [`TRAIL`] steps before it,
/// its marker, and the status band. Returns whether the frame got a band.
pub fn draw_step(img: &mut RgbImage, log: &TrackLog, k: usize) -> bool {
    let Some(step) = log.steps.get(k) else {
        return false;
    };
    let (w, h) = img.dimensions();
    let colours = label_colours(&log.labels);
    let from = k.saturating_sub(TRAIL);
    for (o, colour) in colours.iter().enumerate() {
        let mut last: Option<[f64; 2]> = None;
        for s in &log.steps[from..=k] {
            let p = s
                .objects
                .get(o)
                .and_then(|t| t.centroid)
                .and_then(|c| project(s, c, w, h));
            if let (Some(a), Some(b)) = (last, p) {
                line(img, a, b, *colour);
            }
            last = p.or(last);
        }
        if let Some(t) = step.objects.get(o)
            && let Some(p) = t.centroid.and_then(|c| project(step, c, w, h))
        {
            marker(img, p, *colour, !t.status.bridged());
        }
    }
    match band_of(log, step) {
        Some((colour, text)) => {
            let top = h.saturating_sub(BAND);
            for y in top..h {
                for x in 0..w {
                    img.put_pixel(x, y, image::Rgb(colour));
                }
            }
            draw_text(img, 2, i64::from(top) + 1, &text, [255, 255, 255]);
            true
        }
        None => false,
    }
}

/// What an animation of a track shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tracked {
    pub shown: usize,
    pub steps: usize,
    /// Shown frames with a band (coasted, held or re-acquired).
    pub banded: usize,
    pub width: u32,
}

/// Writes `frames` (one per step of `log`) with the track drawn as the animation `path`, at
/// at most `max_frames` of them spread over the steps, played at `delay_ms` per step (each
/// shown frame longer when steps are skipped).
pub fn write_animation(
    path: &Path,
    frames: &[RgbImage],
    log: &TrackLog,
    delay_ms: u16,
    max_frames: usize,
) -> Result<Tracked> {
    if frames.len() != log.steps.len() {
        return Err(ReportError::input(
            path,
            format!(
                "{} frames for a track of {} steps",
                frames.len(),
                log.steps.len()
            ),
        ));
    }
    let picks = anim::pick(frames.len(), max_frames);
    let mut banded = 0;
    let drawn: Vec<RgbImage> = picks
        .iter()
        .map(|&k| {
            let mut img = frames[k].clone();
            banded += usize::from(draw_step(&mut img, log, k));
            img
        })
        .collect();
    let per_shown = f64::from(delay_ms) * frames.len() as f64 / drawn.len().max(1) as f64;
    io::write_apng(path, &drawn, per_shown.round().clamp(1.0, 2000.0) as u16)?;
    Ok(Tracked {
        shown: drawn.len(),
        steps: log.steps.len(),
        banded,
        width: drawn.first().map_or(0, RgbImage::width),
    })
}

/// A rendered rollout of a run folder (its frames `rollouts/heldout-<i>.apng` and its record
/// `rollouts/heldout-<i>.json` with the tracked state, as
/// [`dreamitate_imitate::run::save_rendered_rollout`] writes them) as an animation with the
/// track drawn, `files/name`, at `delay_ms` per step and at most `max_frames` frames. `None`
/// where the run has no frames or no record with a track for it (a run from before rollouts
/// kept theirs: the page shows its contact sheet), or the frames are not the track's steps.
pub fn rollout_animation(
    run_dir: &Path,
    i: usize,
    files: &Path,
    name: &str,
    delay_ms: u16,
    max_frames: usize,
) -> Result<Option<(Tracked, RolloutRecord)>> {
    use dreamitate_imitate::run::{ROLLOUTS_DIR, rendered_frames_file, rendered_record_file};
    let dir = run_dir.join(ROLLOUTS_DIR);
    let (frames, record) = (
        dir.join(rendered_frames_file(i)),
        dir.join(rendered_record_file(i)),
    );
    if !(frames.is_file() && record.is_file()) {
        return Ok(None);
    }
    let r: RolloutRecord = crate::read(&record)?;
    let Some(log) = r.track.as_ref() else {
        return Ok(None);
    };
    let (frames, _) = io::read_apng(&frames)?;
    if frames.len() != log.steps.len() {
        return Ok(None);
    }
    let t = write_animation(&files.join(name), &frames, log, delay_ms, max_frames)?;
    Ok(Some((t, r)))
}

/// The view of `rec` whose recorded camera the track's first step was seen through.
fn view_of(rec: &Recording, log: &TrackLog) -> Option<usize> {
    let first = log.steps.first()?;
    (0..rec.num_views()).find(|&v| rec.camera(v).is_ok_and(|c| *c == first.camera))
}

/// The track drawn over an animation already written (a quickstart's rollout, one frame per
/// step or [`anim::pick`]ed from them), written as `files/name`; returns `name`, or `None`
/// where the animation's frames are not those of the track's steps.
pub fn over_animation(
    animation: &Path,
    log: &TrackLog,
    files: &Path,
    name: &str,
) -> Result<Option<String>> {
    let (mut frames, delay) = io::read_apng(animation)?;
    let picks = anim::pick(log.steps.len(), MAX_FRAMES);
    if picks.len() != frames.len() {
        return Ok(None);
    }
    for (img, &k) in frames.iter_mut().zip(&picks) {
        draw_step(img, log, k);
    }
    io::write_apng(&files.join(name), &frames, delay)?;
    Ok(Some(name.to_string()))
}

/// Caption text shared by every tracked animation.
pub const LEGEND: &str = "a ring per object at its tracked centroid projected through the \
     view's recorded camera (black centre: measured this step; hollow: coasted), its trail \
     over the last 8 steps; orange band: no detection accepted (coast, held), green band: \
     re-acquired after a gap";

/// The demonstration as φ's tracker followed it (the run's [`DEMO_TRACK_FILE`] in `run_dir`),
/// drawn over the view it was measured in, as `files/name`. Notes instead where the run has
/// no such file (a run from before it was written) or the view is not found.
///
/// [`DEMO_TRACK_FILE`]: dreamitate_imitate::run::DEMO_TRACK_FILE
pub fn demonstration_section(
    page: &mut Page,
    demo: &Recording,
    run_dir: &Path,
    files: &Path,
    prefix: &str,
    name: &str,
) -> Result<()> {
    let path = run_dir.join(dreamitate_imitate::run::DEMO_TRACK_FILE);
    if !path.is_file() {
        page.note(
            "(no tracked centroids: the learning run did not record the demonstration's track)",
        );
        return Ok(());
    }
    let log = TrackLog::load(&path).map_err(|e| ReportError::input(&path, e.to_string()))?;
    let Some(view) = view_of(demo, &log) else {
        page.note(
            "(the demonstration's track was seen through a camera the episode does not record)",
        );
        return Ok(());
    };
    let frames = log
        .steps
        .iter()
        .map(|s| demo.frame(view, s.frame).map(|f| f.into_parts().0))
        .collect::<dreamitate_core::Result<Vec<_>>>()?;
    let delay = crate::episode::delay_ms(crate::episode::span_s(demo), frames.len());
    let t = write_animation(&files.join(name), &frames, &log, delay, MAX_FRAMES)?;
    page.figures(&[Img {
        src: format!("{prefix}{name}"),
        alt: "tracked centroids along the demonstration".into(),
        width: Some(t.width * 3),
        caption: format!(
            "φ's tracker along the demonstration (view {view}, the {} control-step frames the \
             learner measured): {LEGEND}; {} of {} shown frames banded",
            t.steps, t.banded, t.shown
        ),
        link: None,
    }]);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Camera, Intrinsics, Pose};
    use dreamitate_imitate::tracked::TrackedObject;

    fn camera() -> Camera {
        Camera {
            intrinsics: Intrinsics::from_fov_y(160, 120, 60.0),
            pose: Pose::look_at([0.5, -0.4, 0.8], [0.1, 0.05, 0.0], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        }
    }

    fn log(statuses: &[TrackedStatus]) -> TrackLog {
        TrackLog {
            labels: vec!["red_cube".into()],
            steps: statuses
                .iter()
                .enumerate()
                .map(|(i, s)| TrackedStep {
                    frame: i,
                    camera: camera(),
                    objects: vec![TrackedObject {
                        status: *s,
                        centroid: Some([0.1, 0.05, 0.0]),
                    }],
                })
                .collect(),
        }
    }

    #[test]
    fn a_centroid_on_the_optical_axis_lands_on_the_principal_point() {
        let l = log(&[TrackedStatus::Detected]);
        // The camera looks at the centroid: it projects to the image centre (80, 60), and to
        // (160, 120) in the same view enlarged twice.
        let p = project(&l.steps[0], [0.1, 0.05, 0.0], 160, 120).unwrap();
        assert!(
            (p[0] - 80.0).abs() < 1e-9 && (p[1] - 60.0).abs() < 1e-9,
            "{p:?}"
        );
        let q = project(&l.steps[0], [0.1, 0.05, 0.0], 320, 240).unwrap();
        assert!(
            (q[0] - 160.0).abs() < 1e-9 && (q[1] - 120.0).abs() < 1e-9,
            "{q:?}"
        );
        // Drawn: black centre at (80, 60), the object's colour on the ring 2-3 px out.
        let mut img = RgbImage::from_pixel(160, 120, image::Rgb([128, 128, 128]));
        assert!(!draw_step(&mut img, &l, 0));
        let red = label_colours(&l.labels)[0];
        assert_eq!(img.get_pixel(80, 60).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(83, 60).0, red);
        assert_eq!(img.get_pixel(80, 57).0, red);
        assert_eq!(img.get_pixel(84, 60).0, [255, 255, 255]);
        assert_eq!(img.get_pixel(85, 60).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(90, 60).0, [128, 128, 128]);
        // Nothing in the band where the object was detected.
        assert_eq!(img.get_pixel(150, 119).0, [128, 128, 128]);
    }

    #[test]
    fn coasted_and_reacquired_frames_are_banded_where_the_tracker_coasted() {
        use TrackedStatus::*;
        let statuses = [Detected, Coasted, Coasted, Held, Reacquired, Detected];
        let l = log(&statuses);
        let dir = tempfile::tempdir().unwrap();
        let frames = vec![RgbImage::from_pixel(160, 120, image::Rgb([128, 128, 128])); 6];
        let path = dir.path().join("t.png");
        let t = write_animation(&path, &frames, &l, 100, MAX_FRAMES).unwrap();
        assert_eq!((t.shown, t.steps, t.banded), (6, 6, 4));
        let (drawn, delay) = io::read_apng(&path).unwrap();
        assert_eq!((drawn.len(), delay), (6, 100));
        // Sample the band's right end, past the label text.
        let band: Vec<[u8; 3]> = drawn.iter().map(|f| f.get_pixel(158, 118).0).collect();
        let grey = [128, 128, 128];
        assert_eq!(band, [grey, COAST, COAST, COAST, REACQUIRED, grey]);
        // A coasted marker is hollow: its centre in the object's colour.
        let red = label_colours(&l.labels)[0];
        assert_eq!(drawn[1].get_pixel(80, 60).0, red);
        assert_eq!(drawn[5].get_pixel(80, 60).0, [0, 0, 0]);
        // Frames and track must agree.
        assert!(write_animation(&path, &frames[..5], &l, 100, MAX_FRAMES).is_err());
        // At most 3 of the 6 steps shown: each frame stands for two steps' time.
        let t = write_animation(&path, &frames, &l, 100, 3).unwrap();
        assert_eq!(
            (t.shown, t.banded),
            (3, 1),
            "steps 0, 2 and 5 shown: step 2 coasted"
        );
        assert_eq!(io::read_apng(&path).unwrap().1, 200);
    }
}
