//! Which colour and depth images become which episode frames: association by timestamp, then
//! resampling to the episode's frame rate. Pure functions of the timestamps, so they are tested
//! on their own.

/// One episode frame: ordinals of its colour and depth images in their streams, and its time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pairing {
    pub colour: usize,
    pub depth: usize,
    /// The colour image's timestamp (nanoseconds); the frame is timed by its colour.
    pub time_ns: i64,
}

/// Pairs each colour image with the depth image nearest in time, at most `tolerance_ns` away,
/// each image used at most once. As in the TUM RGB-D benchmark's `associate.py`, candidate pairs
/// are taken closest first, so a depth image between two colour images goes to the nearer one.
/// The result is in colour order; colour images without a partner are left out.
pub fn associate(colour: &[i64], depth: &[i64], tolerance_ns: i64) -> Vec<Pairing> {
    let mut by_time: Vec<usize> = (0..depth.len()).collect();
    by_time.sort_by_key(|&j| depth[j]);
    let sorted: Vec<i64> = by_time.iter().map(|&j| depth[j]).collect();
    let mut candidates: Vec<(i64, usize, usize)> = Vec::new();
    for (i, &t) in colour.iter().enumerate() {
        let start = sorted.partition_point(|&d| d < t.saturating_sub(tolerance_ns));
        for (k, &d) in sorted.iter().enumerate().skip(start) {
            if d > t.saturating_add(tolerance_ns) {
                break;
            }
            candidates.push(((d - t).abs(), i, by_time[k]));
        }
    }
    candidates.sort();
    let mut colour_used = vec![false; colour.len()];
    let mut depth_used = vec![false; depth.len()];
    let mut pairs = Vec::new();
    for (_, i, j) in candidates {
        if !colour_used[i] && !depth_used[j] {
            colour_used[i] = true;
            depth_used[j] = true;
            pairs.push(Pairing {
                colour: i,
                depth: j,
                time_ns: colour[i],
            });
        }
    }
    pairs.sort_by_key(|p| (p.time_ns, p.colour));
    pairs
}

/// Keeps the frames nearest to the times `t0 + k / fps` (`t0` the first frame's time), each
/// at most once, so a 30 Hz recording becomes a 10 Hz episode by keeping every third frame and
/// a rate above the recording's keeps every frame. `frames` must be sorted by time.
pub fn resample(frames: &[Pairing], fps: f64) -> Vec<Pairing> {
    let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
        return Vec::new();
    };
    let period_ns = 1e9 / fps;
    let span = (last.time_ns - first.time_ns) as f64;
    let targets = (span / period_ns).round() as usize + 1;
    let mut kept: Vec<Pairing> = Vec::with_capacity(targets.min(frames.len()));
    for k in 0..targets {
        let target = first.time_ns + (k as f64 * period_ns).round() as i64;
        let after = frames.partition_point(|f| f.time_ns < target);
        let nearest = match (after.checked_sub(1), frames.get(after)) {
            (Some(b), Some(a)) if target - frames[b].time_ns <= a.time_ns - target => b,
            (Some(b), None) => b,
            (_, Some(_)) => after,
            (None, None) => continue,
        };
        if kept.last() != Some(&frames[nearest]) {
            kept.push(frames[nearest]);
        }
    }
    kept
}

/// Frames per second of frames timed `times_ns` (sorted): the mean over the recording, or
/// `None` for fewer than two frames or a zero span.
pub fn mean_rate(times_ns: &[i64]) -> Option<f64> {
    let (first, last) = (times_ns.first()?, times_ns.last()?);
    let span = (last - first) as f64 * 1e-9;
    (times_ns.len() > 1 && span > 0.0).then(|| (times_ns.len() - 1) as f64 / span)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn association_takes_nearest_first_and_respects_tolerance() {
        // Depth 1 (at 34 ms) is nearer colour 1 (33 ms) than colour 2 (66 ms would be 32 ms
        // away); colour 3 has nothing within 20 ms.
        let colour = [0, 33 * MS, 66 * MS, 200 * MS];
        let depth = [5 * MS, 34 * MS, 60 * MS, 150 * MS];
        let p = associate(&colour, &depth, 20 * MS);
        let got: Vec<(usize, usize)> = p.iter().map(|p| (p.colour, p.depth)).collect();
        assert_eq!(got, vec![(0, 0), (1, 1), (2, 2)]);
        assert_eq!(p[1].time_ns, 33 * MS);
    }

    #[test]
    fn one_depth_is_not_shared() {
        let p = associate(&[0, 10 * MS], &[6 * MS], 20 * MS);
        assert_eq!(p.len(), 1);
        assert_eq!((p[0].colour, p[0].depth), (1, 0));
    }

    #[test]
    fn unsorted_depth_stream() {
        let p = associate(&[0, 100 * MS], &[101 * MS, MS], 5 * MS);
        let got: Vec<(usize, usize)> = p.iter().map(|p| (p.colour, p.depth)).collect();
        assert_eq!(got, vec![(0, 1), (1, 0)]);
    }

    fn frames(n: usize, period_ms: i64) -> Vec<Pairing> {
        (0..n)
            .map(|i| Pairing {
                colour: i,
                depth: i,
                time_ns: i as i64 * period_ms * MS,
            })
            .collect()
    }

    #[test]
    fn resampling_30_to_10_hz_keeps_every_third() {
        let f = frames(31, 33);
        let kept: Vec<usize> = resample(&f, 10.0).iter().map(|p| p.colour).collect();
        assert_eq!(kept, vec![0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30]);
    }

    #[test]
    fn resampling_above_the_recorded_rate_keeps_each_frame_once() {
        let f = frames(5, 100);
        assert_eq!(resample(&f, 30.0), f);
        assert!(resample(&[], 10.0).is_empty());
    }

    #[test]
    fn mean_rate_of_a_10_hz_stream() {
        let t: Vec<i64> = (0..11).map(|i| i * 100 * MS).collect();
        assert!((mean_rate(&t).unwrap() - 10.0).abs() < 1e-9);
        assert_eq!(mean_rate(&[5]), None);
    }
}
