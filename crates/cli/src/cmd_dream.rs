//! `dreamitate dream`: write a synthetic COCO dataset dreamed from an object bank.

use anyhow::{Context, bail};
use dreamitate_core::io;
use dreamitate_dream::{DreamConfig, Dreamer, ObjectBank, load_backgrounds, write_dataset};
use std::path::PathBuf;
use std::time::Instant;

/// Dream a synthetic COCO dataset: bank crops pasted onto background images.
///
/// Each image gets 1..K bank objects, randomly scaled, rotated, flipped, shifted and
/// colour-jittered, pasted in random depth order; labels are the amodal box (`bbox`), the
/// visible mask (RLE `segmentation`), the visible box and the occluded fraction. Output:
/// `annotations.json`, `images/` (RGB PNG) and `depth/` (16-bit PNG, millimetres). The dataset
/// is byte-identical for a seed whatever the thread count, and appears only when complete; a
/// second run to the same --out fails while the first is writing.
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
    /// Worker threads, at most the machine's cores (default: all cores). The output does not
    /// depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Output dataset directory (refused if it exists, or if another run is writing it).
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing dataset at --out (only once the new one is complete).
    #[arg(long, visible_alias = "force")]
    overwrite: bool,
}

/// The worker threads for `--threads`: all cores by default, never more than the machine
/// has (more only adds scheduling overhead, and an absurd count exhausts the process).
pub fn worker_threads(requested: Option<usize>) -> anyhow::Result<usize> {
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    match requested {
        None => Ok(cores),
        Some(0) => bail!("--threads must be at least 1"),
        Some(t) if t > cores => {
            bail!("--threads {t} is more than this machine's {cores} cores (the limit)")
        }
        Some(t) => Ok(t),
    }
}

pub fn run(a: DreamArgs) -> anyhow::Result<()> {
    let threads = worker_threads(a.threads)?;
    let mut inputs = vec![a.bank.as_path()];
    inputs.extend(a.backgrounds.iter().map(PathBuf::as_path));
    inputs.extend(a.config.as_deref());
    io::check_output_apart(&a.out, &inputs)?;
    let config = match &a.config {
        Some(p) => DreamConfig::load(p)?,
        None => DreamConfig::default(),
    };
    let bank = ObjectBank::load(&a.bank)?;
    let backgrounds = load_backgrounds(&a.backgrounds, &a.background_frames, a.view, a.resize)?;
    let n_backgrounds = backgrounds.len();
    let dreamer = Dreamer::new(bank, backgrounds, config, a.seed)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;
    let bar = crate::progress::bar(a.count, "dreaming");
    let start = Instant::now();
    let summary = pool.install(|| {
        write_dataset(
            &a.out,
            &dreamer,
            a.count,
            io::Existing::replace_if(a.overwrite),
            &|done| bar.set_position(done),
        )
    })?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threads_default_to_the_cores_and_are_capped_by_them() {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        assert_eq!(worker_threads(None).unwrap(), cores);
        assert_eq!(worker_threads(Some(1)).unwrap(), 1);
        let err = worker_threads(Some(100_000)).unwrap_err().to_string();
        assert!(
            err.contains("--threads 100000 is more than this machine's"),
            "{err}"
        );
        assert!(worker_threads(Some(0)).is_err());
    }
}
