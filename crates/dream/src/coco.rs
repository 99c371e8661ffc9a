//! Dreamed datasets on disk in the COCO format, and COCO compressed RLE.
//!
//! ```text
//! DATASET/annotations.json   COCO: images, categories = bank labels (ids 1..), annotations
//! DATASET/images/NNNNNN.png  8-bit RGB
//! DATASET/depth/NNNNNN.png   16-bit depth, units of info.depth_scale metres (0 = no reading)
//! ```
//!
//! Per annotation: `bbox` = the amodal box (what the detector learns), `segmentation` = the
//! visible mask as compressed RLE, `area` = visible area, plus `amodal_bbox`, `visible_bbox`
//! and `occluded_fraction`. The dataset is built in a staging folder beside `DATASET` and renamed
//! into place when complete ([`io::StagedDir`]), so a failed or killed run never leaves a
//! half-written dataset and two runs to one folder cannot mix their images.

use crate::dreamer::{DreamedObject, DreamedSample, Dreamer};
use crate::error::DreamError;
use dreamitate_core::{BBox, Frame, Mask, io};
use image::{ImageBuffer, Luma};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

const ANNOTATIONS: &str = "annotations.json";
/// Dreamed depth is written in millimetres, like episode depth.
pub const DATASET_DEPTH_SCALE: f64 = 0.001;

/// COCO compressed RLE `counts` of a mask (column-major runs, LEB128-like string), computed by
/// `hotcoco`, whose codec matches pycocotools' `maskApi.c`.
pub fn rle_encode(mask: &Mask) -> String {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let raw = mask.as_raw();
    let mut col_major = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            col_major[x * h + y] = raw[y * w + x];
        }
    }
    let rle = hotcoco::mask::encode(&col_major, mask.height(), mask.width())
        .expect("mask buffer length equals its width times height");
    hotcoco::mask::rle_to_string(&rle)
}

/// Decodes COCO compressed RLE `counts` into a `width × height` mask. Runs that stop short of
/// the last pixel leave it background, as pycocotools reads them; runs past it are an error.
pub fn rle_decode(counts: &str, width: u32, height: u32) -> Result<Mask, DreamError> {
    if !counts.is_ascii() {
        return Err(DreamError::Rle("counts must be ASCII".into()));
    }
    let rle = hotcoco::mask::rle_from_string(counts, height, width)
        .map_err(|e| DreamError::Rle(e.to_string()))?;
    let col_major = hotcoco::mask::decode(&rle);
    let (w, h) = (width as usize, height as usize);
    let mut raw = vec![0u8; w * h];
    for x in 0..w {
        for y in 0..h {
            raw[y * w + x] = col_major[x * h + y];
        }
    }
    Ok(Mask::from_raw(width, height, raw)?)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoRle {
    /// `[height, width]`, as COCO has it.
    size: [u32; 2],
    counts: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoAnnotation {
    id: u64,
    image_id: u64,
    category_id: u64,
    bbox: BBox,
    area: f64,
    segmentation: CocoRle,
    iscrowd: u8,
    amodal_bbox: BBox,
    visible_bbox: BBox,
    occluded_fraction: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoImage {
    id: u64,
    /// Relative to `images/`, as COCO tools expect an image root.
    file_name: String,
    /// Relative to the dataset directory.
    depth_file: String,
    width: u32,
    height: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoCategory {
    id: u64,
    name: String,
    supercategory: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoInfo {
    description: String,
    seed: u64,
    depth_scale: f64,
    config: crate::config::DreamConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CocoFile {
    info: CocoInfo,
    images: Vec<CocoImage>,
    categories: Vec<CocoCategory>,
    annotations: Vec<CocoAnnotation>,
}

/// Encodes and writes one PNG inside the staging directory. Unlike `core::io`'s writers it
/// does not fsync each file: the dataset only becomes visible by renaming the finished staging
/// directory, which already makes the whole write atomic, and a per-file fsync more than
/// halved the PNG + COCO throughput here.
fn write_png<P>(path: &Path, img: &ImageBuffer<P, Vec<P::Subpixel>>) -> Result<(), DreamError>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|source| dreamitate_core::CoreError::Image {
            path: path.to_owned(),
            source,
        })?;
    fs::write(path, buf.into_inner()).map_err(|e| DreamError::io(path, e))
}

/// What [`write_dataset`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    pub dir: PathBuf,
    pub images: u64,
    pub annotations: u64,
    /// Pasted objects whose label was dropped for being hidden beyond `max_occlusion`.
    pub dropped_occluded: u64,
    pub labels: Vec<String>,
    pub width: u32,
    pub height: u32,
}

fn annotation(o: &DreamedObject, image_id: u64) -> CocoAnnotation {
    CocoAnnotation {
        id: 0,
        image_id,
        category_id: o.category as u64 + 1,
        bbox: o.amodal_bbox,
        area: o.visible_mask.area() as f64,
        segmentation: CocoRle {
            size: [o.visible_mask.height(), o.visible_mask.width()],
            counts: rle_encode(&o.visible_mask),
        },
        iscrowd: 0,
        amodal_bbox: o.amodal_bbox,
        visible_bbox: o.visible_bbox,
        occluded_fraction: o.occluded_fraction,
    }
}

/// Dreams images `0..count` in parallel on the current rayon pool and writes them as a COCO
/// dataset at `dir`. The dataset is built under the output policy of [`io::StagedDir`]: a
/// second writer to `dir` fails at once, an existing dataset is refused unless `existing` is
/// `Replace` (and then replaced only once the new one is complete). The output is
/// byte-identical for a seed whatever the number of threads. `progress` is called after each
/// image with the number of images finished so far.
pub fn write_dataset(
    dir: &Path,
    dreamer: &Dreamer,
    count: u64,
    existing: io::Existing,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<DatasetSummary, DreamError> {
    if count == 0 {
        return Err(DreamError::Invalid(
            "a dataset needs at least one image".into(),
        ));
    }
    let staged = io::StagedDir::create(dir, existing)?;
    let mut summary = write_into(staged.path(), dreamer, count, progress)?;
    staged.commit()?;
    summary.dir = dir.to_owned();
    Ok(summary)
}

fn write_into(
    root: &Path,
    dreamer: &Dreamer,
    count: u64,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<DatasetSummary, DreamError> {
    for sub in ["images", "depth"] {
        let d = root.join(sub);
        fs::create_dir_all(&d).map_err(|e| DreamError::io(&d, e))?;
    }
    let done = AtomicU64::new(0);
    let (w, h) = dreamer.image_size();
    let per_image: Vec<(CocoImage, Vec<CocoAnnotation>, usize)> = (0..count)
        .into_par_iter()
        .map(|i| {
            let (s, dropped) = dreamer.dream(i);
            let name = format!("{i:06}.png");
            write_png(&root.join("images").join(&name), s.frame.rgb())?;
            let depth_file = format!("depth/{name}");
            let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
                ImageBuffer::from_raw(w, h, s.frame.depth().to_u16(DATASET_DEPTH_SCALE))
                    .expect("depth has the image's size");
            write_png(&root.join(&depth_file), &depth)?;
            let id = i + 1;
            let anns = s.objects.iter().map(|o| annotation(o, id)).collect();
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            Ok((
                CocoImage {
                    id,
                    file_name: name,
                    depth_file,
                    width: w,
                    height: h,
                },
                anns,
                dropped,
            ))
        })
        .collect::<Result<_, DreamError>>()?;
    let mut images = Vec::with_capacity(per_image.len());
    let mut annotations = Vec::new();
    let mut dropped = 0u64;
    for (img, anns, d) in per_image {
        images.push(img);
        dropped += d as u64;
        for mut a in anns {
            a.id = annotations.len() as u64 + 1;
            annotations.push(a);
        }
    }
    let file = CocoFile {
        info: CocoInfo {
            description: "dreamitate dreamed dataset".into(),
            seed: dreamer.seed(),
            depth_scale: DATASET_DEPTH_SCALE,
            config: dreamer.config().clone(),
        },
        images,
        categories: dreamer
            .labels()
            .iter()
            .enumerate()
            .map(|(i, l)| CocoCategory {
                id: i as u64 + 1,
                name: l.clone(),
                supercategory: "object".into(),
            })
            .collect(),
        annotations,
    };
    let path = root.join(ANNOTATIONS);
    // Compact JSON: RLE strings make pretty-printing large without making it more readable.
    let bytes = serde_json::to_vec(&file).map_err(|source| dreamitate_core::CoreError::Json {
        path: path.clone(),
        source,
    })?;
    io::write_atomic(&path, &bytes)?;
    Ok(DatasetSummary {
        dir: root.to_owned(),
        images: count,
        annotations: file.annotations.len() as u64,
        dropped_occluded: dropped,
        labels: dreamer.labels().to_vec(),
        width: w,
        height: h,
    })
}

/// A dreamed dataset opened for reading; images are read on demand.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    labels: Vec<String>,
    depth_scale: f64,
    images: Vec<CocoImage>,
    /// Per image (same order as `images`) its annotations.
    annotations: Vec<Vec<CocoAnnotation>>,
}

impl Dataset {
    /// Reads and checks `dir/annotations.json` (categories, image references, RLE sizes).
    pub fn open(dir: &Path) -> Result<Self, DreamError> {
        let path = dir.join(ANNOTATIONS);
        if !path.exists() {
            return Err(DreamError::Dataset {
                path: dir.to_owned(),
                message: "not a dreamed dataset (no annotations.json)".into(),
            });
        }
        let file: CocoFile = io::read_json(&path)?;
        let bad = |message: String| DreamError::Dataset {
            path: path.clone(),
            message,
        };
        let mut labels = Vec::new();
        for (i, c) in file.categories.iter().enumerate() {
            if c.id != i as u64 + 1 {
                return Err(bad(format!(
                    "category '{}' has id {}, expected {} (ids must be 1, 2, … in order)",
                    c.name,
                    c.id,
                    i + 1
                )));
            }
            labels.push(c.name.clone());
        }
        if !(file.info.depth_scale.is_finite() && file.info.depth_scale > 0.0) {
            return Err(bad("info.depth_scale must be positive".into()));
        }
        let mut images = file.images;
        images.sort_by_key(|im| im.id);
        for im in &images {
            for name in [&im.file_name, &im.depth_file] {
                if Path::new(name).is_absolute() || name.contains("..") {
                    return Err(bad(format!(
                        "image {}: {name} is outside the dataset",
                        im.id
                    )));
                }
            }
        }
        if let Some(pair) = images.windows(2).find(|p| p[0].id == p[1].id) {
            return Err(bad(format!("image id {} appears twice", pair[0].id)));
        }
        let mut annotations = vec![Vec::new(); images.len()];
        for a in file.annotations {
            let k = images
                .binary_search_by_key(&a.image_id, |im| im.id)
                .map_err(|_| {
                    bad(format!(
                        "annotation {} refers to unknown image {}",
                        a.id, a.image_id
                    ))
                })?;
            if a.category_id == 0 || a.category_id as usize > labels.len() {
                return Err(bad(format!(
                    "annotation {} has category {} but there are {} categories",
                    a.id,
                    a.category_id,
                    labels.len()
                )));
            }
            let im = &images[k];
            if a.segmentation.size != [im.height, im.width] {
                return Err(bad(format!(
                    "annotation {}: mask size {:?} differs from its image's [{}, {}]",
                    a.id, a.segmentation.size, im.height, im.width
                )));
            }
            annotations[k].push(a);
        }
        Ok(Self {
            dir: dir.to_owned(),
            labels,
            depth_scale: file.info.depth_scale,
            images,
            annotations,
        })
    }

    pub fn len(&self) -> usize {
        self.images.len()
    }

    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// Category names; COCO category id `k` is `labels()[k - 1]`.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Image `i` (in image-id order) with its labels decoded; `index` is the image id − 1.
    pub fn get(&self, i: usize) -> Result<DreamedSample, DreamError> {
        let im = self.images.get(i).ok_or_else(|| {
            DreamError::Invalid(format!("image {i} does not exist ({} images)", self.len()))
        })?;
        let rgb_path = self.dir.join("images").join(&im.file_name);
        let rgb = io::read_rgb_png(&rgb_path)?;
        let depth = io::read_depth_png(&self.dir.join(&im.depth_file), self.depth_scale)?;
        if rgb.dimensions() != (im.width, im.height) {
            return Err(DreamError::Dataset {
                path: rgb_path,
                message: format!(
                    "image is {}x{} but annotations.json says {}x{}",
                    rgb.width(),
                    rgb.height(),
                    im.width,
                    im.height
                ),
            });
        }
        let frame = Frame::new(rgb, depth)?;
        let objects = self.annotations[i]
            .iter()
            .map(|a| {
                let category = a.category_id as usize - 1;
                Ok(DreamedObject {
                    label: self.labels[category].clone(),
                    category,
                    amodal_bbox: a.amodal_bbox,
                    visible_bbox: a.visible_bbox,
                    visible_mask: rle_decode(&a.segmentation.counts, im.width, im.height).map_err(
                        |e| DreamError::Dataset {
                            path: self.dir.join(ANNOTATIONS),
                            message: format!("annotation {}: {e}", a.id),
                        },
                    )?,
                    occluded_fraction: a.occluded_fraction,
                })
            })
            .collect::<Result<_, DreamError>>()?;
        Ok(DreamedSample {
            index: im.id.saturating_sub(1),
            frame,
            objects,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;

    /// Expected strings produced once by pycocotools 2.0 (`pycocotools.mask.encode` on a
    /// Fortran-ordered uint8 array of the same masks), so the codec is checked against the
    /// reference C implementation rather than against itself.
    #[test]
    fn rle_matches_pycocotools() {
        // 5 rows × 7 columns.
        let rows = ["1000000", "0011100", "1111100", "0011100", "0000001"];
        let m = Mask::from_fn(7, 5, |x, y| rows[y as usize].as_bytes()[x as usize] == b'1');
        assert_eq!(rle_encode(&m), "011030O2O0008N");
        assert_eq!(rle_decode("011030O2O0008N", 7, 5).unwrap(), m);
        // 40 × 60 with a hole and a corner block: long runs and negative deltas.
        let big = Mask::from_fn(60, 40, |x, y| {
            let outer = (3..30).contains(&y) && (5..50).contains(&x);
            let hole = (10..20).contains(&y) && (20..30).contains(&x);
            (outer && !hole) || ((35..40).contains(&y) && (55..60).contains(&x))
        });
        let want = "[6k0=0000000000000000000000000000\\OM33MM33MM33MM33MM33MM33MM33MM33MM33MM33\
                    a000000000000000000000000000000000000000X7ZO^I0000000";
        assert_eq!(rle_encode(&big), want);
        assert_eq!(rle_decode(want, 60, 40).unwrap(), big);
    }

    #[test]
    fn rle_round_trips_random_masks() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let (w, h) = (rng.random_range(1..40), rng.random_range(1..40));
            let p = rng.random_range(0.0..1.0);
            let m = Mask::from_raw(
                w,
                h,
                (0..w * h).map(|_| u8::from(rng.random_bool(p))).collect(),
            )
            .unwrap();
            let s = rle_encode(&m);
            assert_eq!(rle_decode(&s, w, h).unwrap(), m, "{w}x{h} {s}");
        }
        assert_eq!(rle_decode("", 3, 2).unwrap(), Mask::new(3, 2));
        assert!(
            rle_decode("7", 3, 2).is_err(),
            "runs past the mask are refused"
        );
        assert!(rle_decode("é", 3, 2).is_err());
    }

    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for sub in ["", "images", "depth"] {
            let d = dir.join(sub);
            let mut names: Vec<_> = fs::read_dir(&d)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.is_file())
                .collect();
            names.sort();
            for p in names {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    fs::read(&p).unwrap(),
                ));
            }
        }
        out
    }

    fn dreamer() -> Dreamer {
        let (bank, bg) = crate::bench::demo_bank(96, 72).unwrap();
        Dreamer::new(bank, vec![bg], crate::DreamConfig::default(), 42).unwrap()
    }

    #[test]
    fn same_seed_gives_identical_bytes_with_one_and_two_threads() {
        let d = dreamer();
        let tmp = tempfile::tempdir().unwrap();
        let mut trees = Vec::new();
        for threads in [1, 2] {
            let dir = tmp.path().join(format!("t{threads}"));
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let calls = AtomicU64::new(0);
            let s = pool
                .install(|| {
                    write_dataset(&dir, &d, 12, io::Existing::Refuse, &|_| {
                        calls.fetch_add(1, Ordering::Relaxed);
                    })
                })
                .unwrap();
            assert_eq!((s.images, calls.into_inner()), (12, 12));
            assert!(io::leftovers(&dir).unwrap().is_empty());
            trees.push(files(&dir));
        }
        assert_eq!(trees[0].len(), 1 + 12 + 12);
        assert!(
            trees[0] == trees[1],
            "datasets differ between 1 and 2 threads"
        );
    }

    #[test]
    fn dataset_loads_back_intact() {
        let d = dreamer();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        let summary = write_dataset(&dir, &d, 8, io::Existing::Refuse, &|_| {}).unwrap();
        let ds = Dataset::open(&dir).unwrap();
        assert_eq!(ds.len(), 8);
        assert_eq!(ds.labels(), d.labels());
        let mut total = 0;
        for i in 0..ds.len() {
            let got = ds.get(i).unwrap();
            let want = d.sample(i as u64);
            assert_eq!(got.index, want.index);
            assert_eq!(got.objects, want.objects, "image {i}");
            assert_eq!(got.frame.rgb(), want.frame.rgb());
            for (a, b) in got
                .frame
                .depth()
                .as_raw()
                .iter()
                .zip(want.frame.depth().as_raw())
            {
                assert!((a - b).abs() <= 5e-4);
            }
            total += got.objects.len();
        }
        assert_eq!(total as u64, summary.annotations);
        // An independent COCO reader agrees on annotations, areas and amodal boxes.
        let coco = hotcoco::COCO::new(&dir.join(ANNOTATIONS)).unwrap();
        assert_eq!(coco.dataset.annotations.len(), total);
        assert_eq!(coco.dataset.categories.len(), 3);
        for a in &coco.dataset.annotations {
            let ours = &ds.get(a.image_id as usize - 1).unwrap().objects;
            let o = ours
                .iter()
                .find(|o| o.category as u64 + 1 == a.category_id)
                .unwrap();
            assert_eq!(a.area, Some(o.visible_mask.area() as f64));
            let b = o.amodal_bbox;
            assert_eq!(
                a.bbox,
                Some([b.x as f64, b.y as f64, b.w as f64, b.h as f64])
            );
        }
    }

    #[test]
    fn failed_writes_leave_nothing_behind() {
        let d = dreamer();
        let tmp = tempfile::tempdir().unwrap();
        let blocker = tmp.path().join("file");
        fs::write(&blocker, b"x").unwrap();
        let dir = blocker.join("ds");
        assert!(write_dataset(&dir, &d, 2, io::Existing::Refuse, &|_| {}).is_err());
        let empty = write_dataset(&tmp.path().join("ds"), &d, 0, io::Existing::Refuse, &|_| {});
        assert!(empty.is_err());
        let names: Vec<_> = fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "only the blocking file remains");
        let err = Dataset::open(tmp.path()).unwrap_err();
        assert!(err.to_string().contains("annotations.json"), "{err}");
    }

    #[test]
    fn a_bad_mask_names_the_file_and_the_annotation() {
        let d = dreamer();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        write_dataset(&dir, &d, 1, io::Existing::Refuse, &|_| {}).unwrap();
        let path = dir.join(ANNOTATIONS);
        let mut v: serde_json::Value = io::read_json(&path).unwrap();
        v["annotations"][0]["segmentation"]["counts"] = serde_json::json!("é");
        io::write_json(&path, &v).unwrap();
        let err = Dataset::open(&dir)
            .unwrap()
            .get(0)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("annotations.json") && err.contains("annotation 1"),
            "{err}"
        );
    }

    /// Two dreams to one folder, the second started while the first is writing: the second
    /// fails at once and the first's dataset is whole (every listed image on disk).
    #[test]
    fn a_second_dream_to_one_folder_fails_and_the_first_is_whole() {
        let d = dreamer();
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        let started = std::sync::Barrier::new(2);
        let (first, second) = std::thread::scope(|s| {
            let first = s.spawn(|| {
                write_dataset(&dir, &d, 24, io::Existing::Refuse, &|done| {
                    if done == 1 {
                        started.wait();
                    }
                    if done == 2 {
                        // Keep writing while the second run tries.
                        std::thread::sleep(std::time::Duration::from_millis(300));
                    }
                })
            });
            started.wait();
            let second = write_dataset(&dir, &d, 24, io::Existing::Replace, &|_| {});
            (first.join().unwrap(), second)
        });
        first.unwrap();
        let err = second.unwrap_err();
        assert!(err.to_string().contains("another process"), "{err}");
        let ds = Dataset::open(&dir).unwrap();
        assert_eq!(ds.len(), 24);
        for i in 0..ds.len() {
            ds.get(i).unwrap();
        }
        assert!(io::leftovers(&dir).unwrap().is_empty());
        let again = write_dataset(&dir, &d, 2, io::Existing::Refuse, &|_| {}).unwrap_err();
        assert!(again.to_string().contains("already exists"), "{again}");
    }
}
