//! The relative dead zone on the network's output: where the network would change a
//! pixel's inverse depth by less than τ of it, the low-quality value is kept. The
//! shipped weights repair gross errors but add small noise to pixels that were already
//! right (docs/weights.md, "Generalisation"); this leaves those alone. Holes of the
//! low-quality mesh (d_lq = 0) keep d*: no change there is small relative to 0.

/// The largest dead zone accepted: τ is a fraction of the inverse depth.
pub const MAX_DEAD_ZONE: f64 = 1.0;

/// Checks a dead zone τ (0: off); the message says what is expected.
pub fn validate(tau: f64) -> std::result::Result<(), String> {
    if tau.is_finite() && (0.0..MAX_DEAD_ZONE).contains(&tau) {
        Ok(())
    } else {
        Err(format!("dead zone: expected a fraction of the inverse depth in [0, {MAX_DEAD_ZONE}) (0: off), got {tau}"))
    }
}

/// Keeps `d_lq` wherever `|d* − d_lq| < τ · d_lq` (d_lq > 0), in place; `d_star` and
/// `d_lq` are the same pixels. τ = 0 changes nothing.
pub fn apply(d_star: &mut [f32], d_lq: &[f32], tau: f64) {
    debug_assert_eq!(d_star.len(), d_lq.len());
    if tau == 0.0 {
        return;
    }
    for (d, &lq) in d_star.iter_mut().zip(d_lq) {
        if lq > 0.0 && f64::from((*d - lq).abs()) < tau * f64::from(lq) {
            *d = lq;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_relative_changes_are_undone_large_ones_and_holes_kept() {
        let lq = [0.5, 0.5, 0.5, 0.1, 0.1, 0.0];
        let mut d = [0.51, 0.49, 0.6, 0.103, 0.2, 0.3];
        apply(&mut d, &lq, 0.05);
        // 2% and 3% changes go; 20% and 100% stay; a hole's fill stays.
        assert_eq!(d, [0.5, 0.5, 0.6, 0.1, 0.2, 0.3]);
        let mut same = [0.51, 0.0];
        apply(&mut same, &[0.5, 0.5], 0.0);
        assert_eq!(same, [0.51, 0.0], "τ = 0 is off");
        assert!(validate(0.0).is_ok() && validate(0.2).is_ok());
        for bad in [-0.1, 1.0, f64::NAN] {
            assert!(validate(bad).unwrap_err().contains("dead zone: expected a fraction"), "{bad}");
        }
    }
}
