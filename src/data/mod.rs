//! Data sets: synthetic scenes ([`synth`]), an independent degradation of any mesh ([`degrade`]), views as EXR files ([`exr_io`]), PNG previews.

pub mod dataset;
pub mod degrade;
pub mod exr_io;
pub mod preview;
pub mod scene;
pub mod synth;

/// A field's allowed values: (name, value, lowest, lowest allowed?, highest).
pub(crate) type Range<'a> = (&'a str, f64, f64, bool, f64);

/// Checks each finite value against its range; the message names the first one out of
/// it: `{what} `name`: expected a number in (0, 1], got 0`.
pub(crate) fn check_ranges(what: &str, ranges: &[Range<'_>]) -> std::result::Result<(), String> {
    for &(name, v, lo, closed, hi) in ranges {
        let above = if closed { v >= lo } else { v > lo };
        if !(v.is_finite() && above && v <= hi) {
            let range = match (closed, hi.is_finite()) {
                (false, false) if lo == 0.0 => "a positive number".to_string(),
                (false, false) => format!("a number > {lo}"),
                (false, true) => format!("a number in ({lo}, {hi}]"),
                (true, false) => format!("a number ≥ {lo}"),
                (true, true) => format!("a number in [{lo}, {hi}]"),
            };
            return Err(format!("{what} `{name}`: expected {range}, got {v}"));
        }
    }
    Ok(())
}
