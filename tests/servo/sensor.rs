//! The synthetic tracker's gross errors: outliers at their set rate and radius.

use crate::common;
use servo::world::{Frame, Sensor, SyntheticTracker};

/// With `outlier_rate = p`, the share of measurements replaced by an outlier is `p` within
/// its binomial 99% interval, and every outlier lies in the disc of `outlier_radius_px` about
/// the true pixel, uniformly (mean squared distance `R^2 / 2`, within 4 standard errors).
#[test]
fn outliers_come_at_their_rate_within_their_radius() {
    let (p, radius) = (0.1, 15.0);
    let s = common::parse(&common::scene_text("position = [0.1, 0.0, -0.3]", "")).with(&format!(
        "[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\noutlier_rate = {p}\noutlier_radius_px = {radius}"
    ))
    .unwrap();
    let world = s.world();
    let mut sensor = SyntheticTracker::new(s.noise(), world.features().len());
    let mut frame = Frame::with_features(world.features().len());
    let (mut n, mut outliers, mut r2) = (0usize, 0usize, Vec::new());
    for _ in 0..400 {
        sensor.measure(&world, s.world_from_start(), &mut frame);
        for (m, t) in frame.measured.px.iter().zip(&frame.true_px) {
            let (Some(m), Some(t)) = (m, t) else { continue };
            n += 1;
            let d = (*m - *t).norm();
            assert!(d <= radius, "an outlier {d} px away");
            if d > 0.0 {
                outliers += 1;
                r2.push(d * d);
            }
        }
    }
    let half_width = 2.576 * (n as f64 * p * (1.0 - p)).sqrt();
    assert!(
        (outliers as f64 - n as f64 * p).abs() <= half_width,
        "{outliers} outliers of {n} measurements (expected {} +- {half_width:.0})",
        n as f64 * p
    );
    let mean = r2.iter().sum::<f64>() / r2.len() as f64;
    let se = radius * radius / 12f64.sqrt() / (r2.len() as f64).sqrt();
    assert!(
        (mean - radius * radius / 2.0).abs() < 4.0 * se,
        "mean squared distance {mean} against {}",
        radius * radius / 2.0
    );
}

/// Without outliers (the default) no draw is made for them: the measurements are those of
/// a scene that does not name the field.
#[test]
fn a_zero_outlier_rate_changes_nothing() {
    let base = common::parse(&common::scene_text("position = [0.1, 0.0, -0.3]", ""))
        .with("[noise]\npixel_sigma = 0.5\ndrift_sigma = 0.02")
        .unwrap();
    let zero = base.with("[noise]\noutlier_rate = 0.0").unwrap();
    let world = base.world();
    let measure = |s: &servo::scene::Scene| {
        let mut sensor = SyntheticTracker::new(s.noise(), world.features().len());
        let mut frame = Frame::with_features(world.features().len());
        let mut all = Vec::new();
        for _ in 0..20 {
            sensor.measure(&world, s.world_from_start(), &mut frame);
            all.extend(frame.measured.px.iter().copied());
        }
        all
    };
    assert_eq!(measure(&base), measure(&zero));
}

#[test]
fn a_broken_outlier_field_gives_its_located_error() {
    let base = common::scene_text("position = [0.1, 0.0, -0.3]", "");
    for (table, want) in [
        (
            "outlier_rate = 1.5",
            "noise.outlier_rate: a probability, at most 1, got 1.5",
        ),
        (
            "outlier_rate = -0.1",
            "noise.outlier_rate: must be zero or positive, got -0.1",
        ),
        (
            "outlier_radius_px = 0.0",
            "noise.outlier_radius_px: must be positive, got 0",
        ),
        (
            "stuck_rate = 2.0",
            "noise.stuck_rate: a probability, at most 1, got 2",
        ),
        (
            "swap_rate = -0.5",
            "noise.swap_rate: must be zero or positive, got -0.5",
        ),
    ] {
        let text = format!("{base}\n[noise]\n{table}\n");
        let err = common::refusal(&text);
        assert!(err.contains(want), "{table}: {err}");
    }
}

/// With `stuck_rate = p`, each step a track not yet stuck starts, with probability `p`, to
/// follow a wrong point for good: its measurement then keeps one offset from the truth (noise
/// off), within `outlier_radius_px`. The onsets over the steps tracks were exposed match `p`
/// within their binomial 99% interval.
#[test]
fn stuck_tracks_start_at_their_rate_and_keep_their_wrong_point() {
    let (p, radius) = (0.01, 12.0);
    let s = common::parse(&common::scene_text("position = [0.1, 0.0, -0.3]", ""))
        .with(&format!(
            "[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\nstuck_rate = {p}\noutlier_radius_px = {radius}"
        ))
        .unwrap();
    let world = s.world();
    let n = world.features().len();
    let mut sensor = SyntheticTracker::new(s.noise(), n);
    let mut frame = Frame::with_features(n);
    let mut offset: Vec<Option<nalgebra::Vector2<f64>>> = vec![None; n];
    let (mut exposed, mut onsets) = (0usize, 0usize);
    for _ in 0..300 {
        sensor.measure(&world, s.world_from_start(), &mut frame);
        let seen = frame.measured.px.iter().zip(&frame.true_px);
        for (f, (held, (m, t))) in offset.iter_mut().zip(seen).enumerate() {
            let (Some(m), Some(t)) = (m, t) else {
                continue;
            };
            let d = *m - *t;
            match held {
                Some(o) => assert_eq!(d, *o, "feature {f}: a stuck track moved off its point"),
                None => {
                    exposed += 1;
                    if d.norm() > 0.0 {
                        assert!(d.norm() <= radius);
                        *held = Some(d);
                        onsets += 1;
                    }
                }
            }
        }
    }
    let half_width = 2.576 * (exposed as f64 * p * (1.0 - p)).sqrt();
    assert!(
        (onsets as f64 - exposed as f64 * p).abs() <= half_width,
        "{onsets} onsets in {exposed} exposures (expected {} +- {half_width:.1})",
        exposed as f64 * p
    );
    assert!(onsets >= 10, "{onsets}");
}

/// With `swap_rate = p`, each step a measured track not yet swapped draws a swap with
/// probability `p`; the pair then report each other's points (noise off: exactly) for good,
/// the partner the nearest track in the image. Onsets over exposures match `p` within their
/// binomial 99% interval (a draw voided because its track was taken as another's partner the
/// same step is of order `p^2`, far inside it).
#[test]
fn tracks_swap_with_their_nearest_neighbour_at_their_rate() {
    let p = 0.01;
    let s = common::parse(&common::scene_text("position = [0.1, 0.0, -0.3]", ""))
        .with(&format!(
            "[noise]\npixel_sigma = 0.0\ndrift_sigma = 0.0\nswap_rate = {p}"
        ))
        .unwrap();
    let world = s.world();
    let n = world.features().len();
    let mut sensor = SyntheticTracker::new(s.noise(), n);
    let mut frame = Frame::with_features(n);
    let mut partner: Vec<Option<usize>> = vec![None; n];
    let (mut exposed, mut onsets) = (0usize, 0usize);
    for _ in 0..400 {
        sensor.measure(&world, s.world_from_start(), &mut frame);
        let now: Vec<Option<usize>> = (0..n)
            .map(|f| {
                let m = frame.measured.px[f]?;
                let g = (0..n).find(|&g| frame.true_px[g] == Some(m))?;
                (g != f).then_some(g)
            })
            .collect();
        for f in 0..n {
            if frame.measured.px[f].is_none() {
                continue;
            }
            match (partner[f], now[f]) {
                (Some(g), got) => assert_eq!(got, Some(g), "feature {f}: a swap undone"),
                (None, None) => exposed += 1,
                (None, Some(g)) => {
                    assert_eq!(now[g], Some(f), "a swap is mutual");
                    // One of the pair (the one that drew) has the other as its nearest track
                    // in the image of those free then (all not swapped before or after).
                    let free = |h: usize| partner[h].is_none() && now[h].is_none();
                    let nearest = |a: usize, b: usize| {
                        let at = frame.true_px[a].unwrap();
                        let d = (frame.true_px[b].unwrap() - at).norm();
                        (0..n)
                            .filter(|&h| h != a && free(h))
                            .all(|h| frame.true_px[h].is_none_or(|q| (q - at).norm() >= d - 1e-12))
                    };
                    assert!(
                        nearest(f, g) || nearest(g, f),
                        "{f} and {g} are not neighbours"
                    );
                    if f < g {
                        exposed += 2;
                        onsets += 1;
                    }
                }
            }
        }
        partner = now;
    }
    let draws = exposed as f64;
    let half_width = 2.576 * (draws * p * (1.0 - p)).sqrt();
    assert!(
        (onsets as f64 - draws * p).abs() <= half_width + 1.0,
        "{onsets} onsets in {exposed} draws (expected {} +- {half_width:.1})",
        draws * p
    );
    assert!(onsets >= 5, "{onsets}");
}
