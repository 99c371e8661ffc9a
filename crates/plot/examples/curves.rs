//! Writes a sample plot (two reward curves, one with a ±band) to look at the rendering:
//! `cargo run --release -p dreamitate-plot --example curves -- curves.png`.

use dreamitate_plot::{LinePlot, Series};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "curves.png".into());
    let steps: Vec<f64> = (0..40).map(f64::from).collect();
    let correct: Vec<f64> = steps.iter().map(|x| -(-x / 8.0).exp()).collect();
    let wrong: Vec<f64> = steps
        .iter()
        .map(|x| -0.5 - 0.3 * (x / 5.0).sin().abs())
        .collect();
    let plot = LinePlot::new(
        "Reward per step: demo vs trials (φ, σ ± 1)",
        "step",
        "reward",
    )
    .series(Series::new("correct execution", correct).with_spread(vec![0.05; 40]))
    .series(Series::new("wrong: cube beside", wrong));
    let path = std::path::Path::new(&out);
    plot.write_png(path)?;
    plot.write_svg(&path.with_extension("svg"))?;
    println!("wrote {} and its .svg", path.display());
    Ok(())
}
