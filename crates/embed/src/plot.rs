//! Reward curves as plots, drawn by the workspace's plotting crate (`dreamitate-plot`): this
//! module only says what a reward plot shows; it draws nothing itself.

use dreamitate_plot::LinePlot;

/// One curve: its legend name and one value per step.
pub struct Series<'a> {
    pub name: &'a str,
    pub values: &'a [f64],
}

/// A line plot of the series against the step index, ready for `write_png` or `write_svg`.
pub fn reward_plot(title: &str, x_label: &str, y_label: &str, series: &[Series<'_>]) -> LinePlot {
    series
        .iter()
        .fold(LinePlot::new(title, x_label, y_label), |p, s| {
            p.series(dreamitate_plot::Series::new(s.name, s.values.to_vec()))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_every_series_and_survives_nan_data() {
        let a = [0.0, -1.0, -2.0];
        let b = [f64::NAN, -0.5, -0.5];
        let series = [
            Series {
                name: "correct",
                values: &a,
            },
            Series {
                name: "wrong",
                values: &b,
            },
        ];
        let (w, h) = dreamitate_plot::DEFAULT_SIZE;
        let svg = reward_plot("reward", "step", "reward", &series)
            .to_svg(w, h)
            .unwrap();
        assert!(svg.contains("correct") && svg.contains("wrong"), "{svg}");
        assert!(!svg.contains("NaN"));
        let img = reward_plot("reward", "step", "reward", &series)
            .to_image(320, 200)
            .unwrap();
        assert_eq!(img.dimensions(), (320, 200));
        // Something other than the background was drawn.
        let first = *img.get_pixel(0, 0);
        assert!(img.pixels().any(|p| *p != first));
    }
}
