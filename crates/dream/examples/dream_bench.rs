//! Prints the `dream` benchmark figures without building the whole CLI:
//! `cargo run --release -p dreamitate-dream --example dream_bench`.

fn main() -> Result<(), dreamitate_dream::DreamError> {
    for f in dreamitate_dream::bench::figures()? {
        println!(
            "{:<78} {:>9.1} {:>9.1} {:>9.1} {:>3}  {}",
            f.name, f.median, f.min, f.max, f.runs, f.unit
        );
    }
    Ok(())
}
