//! `dreamitate dream`: write a synthetic COCO dataset dreamed from an object bank.

use anyhow::{Context, bail};
use dreamitate_dream::{DreamConfig, Dreamer, ObjectBank, load_backgrounds, write_dataset};
use std::path::PathBuf;
use std::time::Instant;

/// Dream a synthetic COCO dataset: bank crops pasted onto background images.
///
/// Each image gets 1..K bank objects, randomly scaled, rotated, flipped, shifted and
/// colour-jittered, pasted in random depth order; labels are the amodal box (`bbox`), the
/// visible mask (RLE `segmentation`), the visible box and the occluded fraction. Output:
/// `annotations.json`, `images/` (RGB PNG) and `depth/` (16-bit PNG, millimetres). The dataset
/// is byte-identical for a seed whatever the thread count, and appears only when complete.
#[derive(Debug, clap::Args)]
pub struct DreamArgs {
    /// Object bank directory (from `dreamitate bank create`).
    #[arg(long)]
    bank: PathBuf,
    /// Base images: an episode directory, a folder of PNG images or a PNG file (repeatable).
    /// Plain images have no depth. All must have one size (see --resize).
    #[arg(long, required = true)]
    backgrounds: Vec<PathBuf>,
    /// Frames taken from each episode given to --backgrounds (default: frame 0, the empty
    /// scene of a background episode).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    background_frames: Vec<usize>,
    /// Camera view taken from episodes.
    #[arg(long, default_value_t = 0)]
    view: usize,
    /// Resize backgrounds to the first one's size instead of refusing different sizes.
    #[arg(long)]
    resize: bool,
    /// Number of images.
    #[arg(long)]
    count: u64,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML file overriding augmentation ranges (see the `DreamConfig` fields; omitted keys
    /// keep the defaults tuned for the simulator's view, not the paper's ranges).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Output dataset directory.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing dataset at --out (only once the new one is complete).
    #[arg(long)]
    overwrite: bool,
}

pub fn run(a: DreamArgs) -> anyhow::Result<()> {
    if a.out.exists() && !a.overwrite {
        bail!(
            "{} already exists (pass --overwrite to replace it)",
            a.out.display()
        );
    }
    let config = match &a.config {
        Some(p) => DreamConfig::load(p)?,
        None => DreamConfig::default(),
    };
    let bank = ObjectBank::load(&a.bank)?;
    let backgrounds = load_backgrounds(&a.backgrounds, &a.background_frames, a.view, a.resize)?;
    let n_backgrounds = backgrounds.len();
    let dreamer = Dreamer::new(bank, backgrounds, config, a.seed)?;
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = a.threads {
        if t == 0 {
            bail!("--threads must be at least 1");
        }
        builder = builder.num_threads(t);
    }
    let pool = builder.build().context("cannot start the worker threads")?;
    let bar = crate::progress::bar(a.count, "dreaming");
    let start = Instant::now();
    let summary =
        pool.install(|| write_dataset(&a.out, &dreamer, a.count, &|done| bar.set_position(done)))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "dataset {}: {} images ({}x{}) from {} background(s), {} annotations of {} labels \
         ({} hidden objects dropped) in {:.2} s ({:.1} images/s on {} thread(s))",
        summary.dir.display(),
        summary.images,
        summary.width,
        summary.height,
        n_backgrounds,
        summary.annotations,
        summary.labels.len(),
        summary.dropped_occluded,
        secs,
        summary.images as f64 / secs,
        pool.current_num_threads()
    );
    Ok(())
}
