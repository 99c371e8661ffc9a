//! An episode as a person watches it: every view side by side in one animation, at the
//! episode's own pace, and a page of its own for `dreamitate view EPISODE`.

use crate::anim::{self, MAX_FRAMES};
use crate::html::{Img, Page};
use crate::{Result, write_page};
use dreamitate_core::Recording;
use std::path::{Path, PathBuf};

/// Enlargement of low-resolution frames in the page.
pub const ZOOM: u32 = 2;

/// What an episode animation shows.
#[derive(Debug, Clone)]
pub struct EpisodeAnimation {
    /// Path relative to the page.
    pub src: String,
    pub frames_shown: usize,
    pub frames: usize,
    pub views: usize,
    /// Width of one view, pixels.
    pub view_width: u32,
    pub seconds: f64,
}

impl EpisodeAnimation {
    /// The animation as a page image, each view shown [`ZOOM`] times enlarged (one view
    /// `max_view_width` pixels wide at most).
    pub fn img(&self, caption: &str, max_view_width: u32) -> Img {
        let zoom = (max_view_width / self.view_width.max(1)).clamp(1, ZOOM);
        let width = (self.view_width * zoom + 4 * zoom) * self.views as u32 - 4 * zoom;
        Img {
            src: self.src.clone(),
            alt: caption.to_string(),
            width: Some(width),
            caption: format!(
                "{caption}: {} view{}, {} of {} frames, {:.1} s",
                self.views,
                if self.views == 1 { "" } else { "s" },
                self.frames_shown,
                self.frames,
                self.seconds
            ),
            link: None,
        }
    }
}

/// Seconds the recording spans (its frame times), or the frame count at its frame rate.
pub fn span_s(rec: &Recording) -> f64 {
    let m = rec.meta();
    match (m.frames.first(), m.frames.last()) {
        (Some(a), Some(b)) if b.time > a.time => b.time - a.time,
        _ => rec.num_frames() as f64 / m.frame_rate_hz.max(1.0),
    }
}

/// The delay per shown frame that plays `shown` frames over `seconds`, 40 ms at least.
pub fn delay_ms(seconds: f64, shown: usize) -> u16 {
    let d = 1000.0 * seconds / shown.max(1) as f64;
    d.clamp(40.0, 2000.0).round() as u16
}

/// Writes every view of `rec` side by side as one animation `files/name`, returning what it
/// shows (`src` is `prefix` + `name`, the path from the page).
pub fn write_animation(
    rec: &Recording,
    files: &Path,
    prefix: &str,
    name: &str,
) -> Result<EpisodeAnimation> {
    let picks = anim::pick(rec.num_frames(), MAX_FRAMES);
    let mut frames = Vec::with_capacity(picks.len());
    let mut view_width = 0;
    for &i in &picks {
        let views = (0..rec.num_views())
            .map(|v| rec.frame(v, i).map(|f| f.into_parts().0))
            .collect::<dreamitate_core::Result<Vec<_>>>()?;
        view_width = views.first().map_or(0, |v| v.width());
        let refs: Vec<_> = views.iter().collect();
        frames.push(anim::side_by_side(&refs, 4));
    }
    let seconds = span_s(rec);
    dreamitate_core::io::write_apng(&files.join(name), &frames, delay_ms(seconds, picks.len()))?;
    Ok(EpisodeAnimation {
        src: format!("{prefix}{name}"),
        frames_shown: picks.len(),
        frames: rec.num_frames(),
        views: rec.num_views(),
        view_width,
        seconds,
    })
}

/// The page of an episode folder: its animation and what it holds. Writes `report.html` and
/// its files into the folder and returns the page's path.
pub fn write_episode_page(dir: &Path) -> Result<PathBuf> {
    let rec = Recording::open(dir)?;
    write_page(dir, |files| {
        let a = write_animation(&rec, files, &format!("{}/", crate::FILES), "episode.png")?;
        let m = rec.meta();
        let mut page = Page::new(format!("Episode: {} ({})", m.task, dir.display()));
        page.text(&format!(
            "{} frames × {} views at {:.1} frames/s, {} control steps at {:.1} Hz; objects: {}.",
            rec.num_frames(),
            rec.num_views(),
            m.frame_rate_hz,
            m.steps.len(),
            m.control_rate_hz,
            m.labels.join(", ")
        ));
        page.figures(&[a.img("the episode", 320)]);
        Ok(page.finish())
    })
}
