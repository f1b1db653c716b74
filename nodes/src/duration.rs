//! Durations from user input (node parameters, command-line flags), checked against a range
//! before they become a [`Duration`]: `Duration::from_secs_f64` panics on NaN, on negatives and
//! on anything past `u64::MAX` seconds (`1e300`), so every bad value gets an error that names the
//! parameter and its range instead.

use std::ops::RangeInclusive;
use std::time::Duration;

/// Node parameters in milliseconds (`action_timeout_ms`, `subgoal_timeout_ms`, ...): up to one
/// hour, far beyond any sensible step timeout, far below an overflow.
pub const PARAM_MS: RangeInclusive<f64> = 0.0..=3_600_000.0;
/// Timeouts of tools and the launcher in seconds: up to 10^7 s (about 115 days), so soak runs
/// fit and the arithmetic on deadlines cannot overflow.
pub const FLAG_SECONDS: RangeInclusive<f64> = 0.0..=1e7;

/// A duration outside its range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{name} = {value:?} is out of range: expected {unit} in {lo}..={hi}", lo = .range.start(), hi = .range.end())]
pub struct DurationError {
    /// The parameter or flag, as the user wrote it (`--timeout`, `parameter subgoal_timeout_ms`).
    pub name: String,
    pub value: f64,
    pub unit: &'static str,
    pub range: RangeInclusive<f64>,
}

fn checked(
    name: &str,
    value: f64,
    unit: &'static str,
    range: RangeInclusive<f64>,
    seconds_per_unit: f64,
) -> Result<Duration, DurationError> {
    // NaN fails `contains`, so it is refused with the rest.
    if !range.contains(&value) || !range.end().is_finite() {
        return Err(DurationError {
            name: name.to_string(),
            value,
            unit,
            range,
        });
    }
    Ok(Duration::from_secs_f64(value * seconds_per_unit))
}

/// `value` seconds, if in `range`.
pub fn from_secs(
    name: &str,
    value: f64,
    range: RangeInclusive<f64>,
) -> Result<Duration, DurationError> {
    checked(name, value, "seconds", range, 1.0)
}

/// `value` milliseconds, if in `range`.
pub fn from_millis(
    name: &str,
    value: f64,
    range: RangeInclusive<f64>,
) -> Result<Duration, DurationError> {
    checked(name, value, "milliseconds", range, 1e-3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absurd_values_are_errors_naming_the_parameter() {
        for bad in [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            1e300,
            -1.0,
            3_600_000.5,
        ] {
            let e = from_millis("parameter `subgoal_timeout_ms`", bad, PARAM_MS)
                .expect_err("out of range");
            let text = e.to_string();
            assert!(text.contains("subgoal_timeout_ms"), "{text}");
            assert!(text.contains("0..=3600000"), "{text}");
        }
        let e = from_secs("--timeout", 1e300, FLAG_SECONDS).expect_err("out of range");
        assert_eq!(
            e.to_string(),
            "--timeout = 1e300 is out of range: expected seconds in 0..=10000000"
        );
    }

    #[test]
    fn the_ends_of_the_range_are_accepted() {
        assert_eq!(from_millis("x", 0.0, PARAM_MS).expect("0"), Duration::ZERO);
        assert_eq!(
            from_millis("x", 3_600_000.0, PARAM_MS).expect("1 h"),
            Duration::from_secs(3600)
        );
        assert_eq!(
            from_millis("x", 12.5, PARAM_MS).expect("12.5 ms"),
            Duration::from_micros(12_500)
        );
        assert_eq!(
            from_secs("x", 1e7, FLAG_SECONDS).expect("max"),
            Duration::from_secs(10_000_000)
        );
    }
}
