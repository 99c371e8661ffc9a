//! The page of a detector evaluation (`dreamitate detector eval --report DIR`): box and mask
//! AP per class and overall, precision-recall curves, and the evaluated frames with the
//! detections drawn, misses and false positives marked, worst frames first; `report.md` beside
//! it with the same tables.
//!
//! The AP figures are the evaluation's own (COCO's 101-point AP over IoU 0.5:0.95 and at 0.5).
//! The curves are drawn here from the same detections and ground truth at IoU ≥ 0.5, each
//! detection matched greedily in score order to an unmatched object of its label, objects
//! with fewer than `MIN_VISIBLE_PIXELS` visible pixels ignored as the evaluation ignores them;
//! the area under a curve (all points) is shown beside COCO's AP50 and differs from it only by
//! the interpolation.

use crate::anim;
use crate::html::{Cell, Img, Page, num};
use crate::{FILES, ReportError, Result, write_page};
use dreamitate_core::{Episode, RgbImage};
use dreamitate_detect::Detection;
use dreamitate_detect::data::MIN_VISIBLE_PIXELS;
use dreamitate_detect::eval::{ApRow, EvalReport, EvalSet, GtObject};
use dreamitate_detect::overlay::{draw, draw_text};
use dreamitate_plot::{LinePlot, Series};
use std::path::{Path, PathBuf};

/// The IoU at which a detection finds an object, for the curves and the frame marks.
pub const IOU: f64 = 0.5;
/// Detections scoring at least this count as claims in the frame grid (a false positive when
/// they find nothing; an object is missed when no such detection finds it): the overlay's
/// "confident" score, drawn with a solid box.
pub const SCORE: f32 = 0.5;
/// Frames shown in the grid (worst first).
pub const GRID: usize = 24;

/// The precision-recall curve of one label (or all) at [`IOU`].
#[derive(Debug, Clone, PartialEq)]
pub struct PrCurve {
    pub label: String,
    /// Counted ground-truth objects.
    pub objects: usize,
    pub recall: Vec<f64>,
    pub precision: Vec<f64>,
    /// Area under the precision envelope (all-point interpolation).
    pub ap: f64,
}

/// Whether `g` counts (enough of it visible) or is an ignore region.
fn counted(g: &GtObject) -> bool {
    g.mask.area() >= MIN_VISIBLE_PIXELS
}

/// The box or mask IoU of a detection with an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overlap {
    /// The detection's box with the object's amodal box.
    Box,
    /// The detection's mask with the object's visible mask (0 where the sizes differ).
    Mask,
}

impl Overlap {
    pub fn iou(self, d: &Detection, g: &GtObject) -> f64 {
        match self {
            Overlap::Box => f64::from(d.bbox.iou(&g.bbox)),
            Overlap::Mask => d.mask.iou(&g.mask).unwrap_or(0.0),
        }
    }
}

/// The curve of `label` (an index into `set.labels`; `None`: every label, matched within its
/// own label).
pub fn pr_curve(set: &EvalSet, label: Option<usize>, overlap: Overlap) -> PrCurve {
    let wanted = |l: usize| label.is_none_or(|k| k == l);
    let objects = set
        .gt
        .iter()
        .filter(|g| wanted(g.label) && counted(g))
        .count();
    // (score, image, detection) of every detection of a wanted label, best first.
    let mut dets: Vec<(f32, usize, &Detection, usize)> = Vec::new();
    for (i, list) in set.detections.iter().enumerate() {
        for d in list {
            if let Some(l) = set.labels.iter().position(|x| *x == d.label)
                && wanted(l)
            {
                dets.push((d.score, i, d, l));
            }
        }
    }
    dets.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut taken = vec![false; set.gt.len()];
    let (mut tp, mut fp) = (0usize, 0usize);
    let (mut recall, mut precision) = (Vec::new(), Vec::new());
    for (_, image, d, l) in dets {
        let best = set
            .gt
            .iter()
            .enumerate()
            .filter(|(j, g)| g.image == image && g.label == l && !taken[*j])
            .map(|(j, g)| (j, overlap.iou(d, g), counted(g)))
            .filter(|m| m.1 >= IOU)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((j, _, true)) => {
                taken[j] = true;
                tp += 1;
            }
            // A detection of an ignored object is neither right nor wrong.
            Some((_, _, false)) => continue,
            None => fp += 1,
        }
        recall.push(if objects == 0 {
            0.0
        } else {
            tp as f64 / objects as f64
        });
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    // All-point AP: the precision envelope (best precision at this recall or beyond).
    let mut envelope = precision.clone();
    for k in (0..envelope.len().saturating_sub(1)).rev() {
        envelope[k] = envelope[k].max(envelope[k + 1]);
    }
    let mut ap = 0.0;
    let mut last_r = 0.0;
    for (r, p) in recall.iter().zip(&envelope) {
        ap += (r - last_r) * p;
        last_r = *r;
    }
    PrCurve {
        label: label.map_or("all".into(), |k| set.labels[k].clone()),
        objects,
        recall,
        precision,
        ap: if objects == 0 { f64::NAN } else { ap },
    }
}

/// What went wrong in one evaluated frame, at [`IOU`] and [`SCORE`].
#[derive(Debug, Clone, PartialEq)]
pub struct FrameJudgement {
    pub image: usize,
    /// Counted objects no confident detection of their label found.
    pub missed: Vec<usize>,
    /// Confident detections (indices into the frame's list) that found no object.
    pub false_positives: Vec<usize>,
    /// Mean box IoU of each counted object with its label's best detection (1 when none).
    pub mean_iou: f64,
}

impl FrameJudgement {
    pub fn errors(&self) -> usize {
        self.missed.len() + self.false_positives.len()
    }
}

/// Every frame of `set` judged, worst first (most misses and false positives, then the
/// lowest mean IoU, then frame order).
pub fn judge(set: &EvalSet) -> Vec<FrameJudgement> {
    let mut out: Vec<FrameJudgement> = (0..set.images.len())
        .map(|image| {
            let gts: Vec<(usize, &GtObject)> = set
                .gt
                .iter()
                .enumerate()
                .filter(|(_, g)| g.image == image)
                .collect();
            let dets = &set.detections[image];
            let finds = |d: &Detection, g: &GtObject| {
                d.score >= SCORE
                    && set.labels.get(g.label) == Some(&d.label)
                    && Overlap::Box.iou(d, g) >= IOU
            };
            let missed: Vec<usize> = gts
                .iter()
                .filter(|(_, g)| counted(g) && !dets.iter().any(|d| finds(d, g)))
                .map(|(j, _)| *j)
                .collect();
            let false_positives: Vec<usize> = dets
                .iter()
                .enumerate()
                .filter(|(_, d)| d.score >= SCORE && !gts.iter().any(|(_, g)| finds(d, g)))
                .map(|(k, _)| k)
                .collect();
            let ious: Vec<f64> = gts
                .iter()
                .filter(|(_, g)| counted(g))
                .map(|(_, g)| {
                    dets.iter()
                        .filter(|d| set.labels.get(g.label) == Some(&d.label))
                        .map(|d| Overlap::Box.iou(d, g))
                        .fold(0.0, f64::max)
                })
                .collect();
            FrameJudgement {
                image,
                missed,
                false_positives,
                mean_iou: if ious.is_empty() {
                    1.0
                } else {
                    ious.iter().sum::<f64>() / ious.len() as f64
                },
            }
        })
        .collect();
    out.sort_by(|a, b| {
        b.errors()
            .cmp(&a.errors())
            .then(a.mean_iou.total_cmp(&b.mean_iou))
            .then(a.image.cmp(&b.image))
    });
    out
}

/// Where each evaluated image came from: `(episode, view, frame)` in the order
/// [`dreamitate_detect::eval::from_episodes`] evaluates them (every frame of every view with
/// an instance image).
pub fn frame_sources(episodes: &[&Path]) -> Result<Vec<(PathBuf, usize, usize)>> {
    let mut out = Vec::new();
    for dir in episodes {
        let ep = Episode::open(dir)?;
        for view in 0..ep.num_views() {
            for i in 0..ep.num_frames() {
                if ep.instance(view, i)?.is_some() {
                    out.push((dir.to_path_buf(), view, i));
                }
            }
        }
    }
    Ok(out)
}

const MISS: [u8; 3] = [230, 0, 0];
const FALSE: [u8; 3] = [255, 0, 255];

fn outline(img: &mut RgbImage, b: &dreamitate_core::BBox, c: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let x0 = (b.x.round() as i64).clamp(0, w - 1);
    let y0 = (b.y.round() as i64).clamp(0, h - 1);
    let x1 = ((b.x + b.w).round() as i64 - 1).clamp(x0, w - 1);
    let y1 = ((b.y + b.h).round() as i64 - 1).clamp(y0, h - 1);
    for x in x0..=x1 {
        for y in [y0, y1] {
            img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }
    for y in y0..=y1 {
        for x in [x0, x1] {
            img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }
}

/// The frame with its detections drawn, each missed object's true box outlined red and
/// labelled MISS, each false positive's box outlined magenta and labelled FP, and a header
/// line naming the frame and its errors.
pub fn draw_judged(frame: &RgbImage, set: &EvalSet, j: &FrameJudgement, name: &str) -> RgbImage {
    let dets = &set.detections[j.image];
    let mut img = draw(frame, dets, &set.labels);
    for &g in &j.missed {
        let gt = &set.gt[g];
        outline(&mut img, &gt.bbox, MISS);
        draw_text(
            &mut img,
            gt.bbox.x.max(0.0) as i64,
            (gt.bbox.y + gt.bbox.h) as i64 + 1,
            &format!("MISS {}", set.labels[gt.label]),
            MISS,
        );
    }
    for &k in &j.false_positives {
        let d = &dets[k];
        outline(&mut img, &d.bbox, FALSE);
        draw_text(
            &mut img,
            d.bbox.x.max(0.0) as i64,
            (d.bbox.y + d.bbox.h) as i64 + 1,
            "FP",
            FALSE,
        );
    }
    let head = if j.errors() == 0 {
        format!("{name}: ok")
    } else {
        format!(
            "{name}: {} miss, {} FP",
            j.missed.len(),
            j.false_positives.len()
        )
    };
    draw_text(
        &mut img,
        1,
        1,
        &head,
        if j.errors() == 0 {
            [255, 255, 255]
        } else {
            [255, 120, 120]
        },
    );
    img
}

fn ap_rows(report: &EvalReport) -> Vec<&ApRow> {
    report
        .per_label
        .iter()
        .chain(std::iter::once(&report.overall))
        .collect()
}

const AP_HEADER: [&str; 7] = [
    "class",
    "objects",
    "box AP",
    "box AP50",
    "mask AP",
    "mask AP50",
    "amodal IoU (≤ half hidden)",
];

fn ap_cells(r: &ApRow) -> [String; 7] {
    let f = |v: f64| num(v.is_finite().then_some(v), 3, "");
    [
        r.label.clone(),
        r.objects.to_string(),
        f(r.box_ap),
        f(r.box_ap50),
        f(r.mask_ap),
        f(r.mask_ap50),
        f(r.amodal_iou_half_occluded),
    ]
}

/// `report.md`: the AP table and the curves' areas, in Markdown.
pub fn markdown(report: &EvalReport, curves: &[(PrCurve, PrCurve)], model: &Path) -> String {
    let mut s = format!(
        "# Detector evaluation\n\nModel `{}`, {} frames with ground truth. AP is COCO's \
         (IoU 0.5:0.95), AP50 at IoU 0.5.\n\n| {} |\n|{}\n",
        model.display(),
        report.images,
        AP_HEADER.join(" | "),
        "---|".repeat(AP_HEADER.len())
    );
    for r in ap_rows(report) {
        s.push_str(&format!("| {} |\n", ap_cells(r).join(" | ")));
    }
    s.push_str(
        "\nArea under the precision-recall curve at IoU 0.5 (all points; `report.html` \
         draws the curves):\n\n| class | box | mask |\n|---|---|---|\n",
    );
    for (b, m) in curves {
        let f = |v: f64| num(v.is_finite().then_some(v), 3, "");
        s.push_str(&format!("| {} | {} | {} |\n", b.label, f(b.ap), f(m.ap)));
    }
    s
}

fn curve_plot(title: &str, curves: &[PrCurve]) -> LinePlot {
    let mut plot = LinePlot::new(title, "recall (0-1)", "precision (0-1)").y_range(0.0, 1.0);
    for c in curves {
        // From recall 0 at the first precision to the last recall reached, then precision 0
        // up to recall 1 (recall the detector never reaches has no precision): every curve
        // spans the whole axis, and a detector that finds nothing reads as a line along 0.
        let (mut x, mut y) = (vec![0.0], vec![c.precision.first().copied().unwrap_or(0.0)]);
        x.extend(&c.recall);
        y.extend(&c.precision);
        let last = c.recall.last().copied().unwrap_or(0.0);
        x.extend([last, 1.0]);
        y.extend([0.0, 0.0]);
        plot = plot.series(Series::xy(
            format!(
                "{} (area {})",
                c.label,
                num(c.ap.is_finite().then_some(c.ap), 3, "")
            ),
            x,
            y,
        ));
    }
    plot
}

/// Writes `dir/report.html` (with `dir/report-files/`) and `dir/report.md` for the evaluation
/// `report` of `set`, whose images came from `episodes` (as [`frame_sources`] lists them).
/// Returns the page's path.
pub fn write(
    dir: &Path,
    model: &Path,
    episodes: &[&Path],
    set: &EvalSet,
    report: &EvalReport,
) -> Result<PathBuf> {
    let sources = frame_sources(episodes)?;
    if sources.len() != set.images.len() {
        return Err(ReportError::input(
            dir,
            format!(
                "the episodes hold {} frames with ground truth, the evaluation {}",
                sources.len(),
                set.images.len()
            ),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| ReportError::input(dir, e.to_string()))?;
    let curves: Vec<(PrCurve, PrCurve)> = (0..set.labels.len())
        .map(Some)
        .chain(std::iter::once(None))
        .map(|l| {
            (
                pr_curve(set, l, Overlap::Box),
                pr_curve(set, l, Overlap::Mask),
            )
        })
        .collect();
    let judged = judge(set);
    let page = write_page(dir, |files| {
        let mut page = Page::new("dreamitate detector evaluation");
        page.text(&format!(
            "Model {}; {} frames with ground truth from {} episode{}.",
            model.display(),
            report.images,
            episodes.len(),
            if episodes.len() == 1 { "" } else { "s" }
        ));
        page.section("Average precision");
        let rows: Vec<Vec<Cell>> = ap_rows(report)
            .into_iter()
            .map(|r| ap_cells(r).into_iter().map(Cell::Text).collect())
            .collect();
        page.table(&AP_HEADER, &rows);
        page.note(
            "AP: COCO's, averaged over IoU 0.5:0.95; AP50: at IoU 0.5. Boxes are compared with \
             the amodal (whole-object) box, masks with the visible mask.",
        );
        page.section("Precision-recall at IoU 0.5");
        let boxes: Vec<PrCurve> = curves.iter().map(|c| c.0.clone()).collect();
        let masks: Vec<PrCurve> = curves.iter().map(|c| c.1.clone()).collect();
        page.plot(&curve_plot("box precision-recall at IoU 0.5", &boxes))?;
        page.plot(&curve_plot("mask precision-recall at IoU 0.5", &masks))?;
        page.section("The evaluated frames, worst first");
        let bad = judged.iter().filter(|j| j.errors() > 0).count();
        let mut open: Option<(PathBuf, Episode)> = None;
        let mut tiles = Vec::new();
        for j in judged.iter().take(GRID) {
            let (ep_dir, view, index) = &sources[j.image];
            if open.as_ref().is_none_or(|(d, _)| d != ep_dir) {
                open = Some((ep_dir.clone(), Episode::open(ep_dir)?));
            }
            let Some((_, ep)) = open.as_ref() else {
                continue;
            };
            let frame = ep.frame(*view, *index)?.into_parts().0;
            let name = format!(
                "{} v{view} f{index}",
                ep_dir
                    .file_name()
                    .map_or("".into(), |n| n.to_string_lossy())
            );
            tiles.push(draw_judged(&frame, set, j, &name));
        }
        if tiles.is_empty() {
            page.text("No frames were evaluated.");
        } else {
            io_png(&files.join("frames.png"), &anim::grid(&tiles, 4, 4))?;
            let w = tiles[0].width();
            page.figures(&[Img {
                src: format!("{FILES}/frames.png"),
                alt: "evaluated frames, worst first".into(),
                width: Some((w + 4) * 4 * 3 / 2),
                caption: format!(
                    "{} of {} frames, worst first ({bad} with a miss or a false positive): \
                     detections drawn (mask tinted, box dashed below a score of {SCORE}); a \
                     red box MISS: an object no detection scoring ≥ {SCORE} finds at IoU ≥ \
                     {IOU}; a magenta box FP: a detection scoring ≥ {SCORE} that finds none",
                    tiles.len(),
                    judged.len()
                ),
                link: None,
            }]);
        }
        page.linked(&[
            ("The text report: ", None),
            ("report.md", Some("report.md")),
        ]);
        Ok(page.finish())
    })?;
    dreamitate_core::io::write_atomic(
        &dir.join("report.md"),
        markdown(report, &curves, model).as_bytes(),
    )?;
    Ok(page)
}

fn io_png(path: &Path, img: &RgbImage) -> Result<()> {
    Ok(dreamitate_core::io::write_rgb_png(path, img)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{BBox, Mask};

    fn square(x: f32, y: f32) -> (BBox, Mask) {
        let b = BBox {
            x,
            y,
            w: 10.0,
            h: 10.0,
        };
        let mut m = Mask::new(40, 40);
        for yy in y as u32..y as u32 + 10 {
            for xx in x as u32..x as u32 + 10 {
                m.set(xx, yy, true);
            }
        }
        (b, m)
    }

    fn det(x: f32, y: f32, score: f32) -> Detection {
        let (bbox, mask) = square(x, y);
        Detection {
            label: "cube".into(),
            score,
            bbox,
            mask,
        }
    }

    /// Three frames of one cube: found (0.9), missed with a false detection elsewhere (0.8),
    /// found with a weak detection (0.3).
    fn set() -> EvalSet {
        let gt = |image| {
            let (bbox, mask) = square(5.0, 5.0);
            GtObject {
                image,
                label: 0,
                bbox,
                mask,
                occluded_fraction: 0.0,
            }
        };
        EvalSet {
            labels: vec!["cube".into()],
            images: vec![(40, 40); 3],
            gt: vec![gt(0), gt(1), gt(2)],
            detections: vec![
                vec![det(5.0, 5.0, 0.9)],
                vec![det(25.0, 25.0, 0.8)],
                vec![det(5.0, 5.0, 0.3)],
            ],
        }
    }

    #[test]
    fn the_curve_counts_hits_and_false_detections_in_score_order() {
        let c = pr_curve(&set(), None, Overlap::Box);
        assert_eq!(c.objects, 3);
        // 0.9 hit, 0.8 false, 0.3 hit.
        assert_eq!(c.recall, vec![1.0 / 3.0, 1.0 / 3.0, 2.0 / 3.0]);
        assert_eq!(c.precision, vec![1.0, 0.5, 2.0 / 3.0]);
        // Envelope: 1 up to recall 1/3, then 2/3 up to 2/3.
        assert!(
            (c.ap - (1.0 / 3.0 + (1.0 / 3.0) * (2.0 / 3.0))).abs() < 1e-12,
            "{}",
            c.ap
        );
        assert_eq!(pr_curve(&set(), Some(0), Overlap::Mask).recall, c.recall);
    }

    #[test]
    fn frames_with_misses_and_false_positives_come_first_and_are_marked() {
        let s = set();
        let j = judge(&s);
        // Frame 1: a miss and a false positive; frame 2: the weak detection is a miss; 0 ok.
        assert_eq!(j.iter().map(|j| j.image).collect::<Vec<_>>(), [1, 2, 0]);
        assert_eq!(
            (j[0].missed.clone(), j[0].false_positives.clone()),
            (vec![1], vec![0])
        );
        assert_eq!((j[1].missed.len(), j[1].false_positives.len()), (1, 0));
        assert_eq!(j[2].errors(), 0);
        let frame = RgbImage::from_pixel(40, 40, image::Rgb([100, 100, 100]));
        let img = draw_judged(&frame, &s, &j[0], "f1");
        // The missed cube's true box is outlined red, the false detection's magenta.
        assert_eq!(img.get_pixel(5, 10).0, MISS);
        assert_eq!(img.get_pixel(34, 30).0, FALSE);
    }
}
