//! Command-line helpers shared by the programs that serve worlds (the swarm's
//! `swarm serve` lives in the `swarm` crate, where the swarm and the simulator
//! meet; this library does not depend on the swarm).

use crate::config::ConfigError;

/// Parses `--obstacles`: `M` or an inclusive range `A..B` (also written `A..=B`; the count is drawn
/// per episode and world). Returns `(min, max)`.
pub fn parse_obstacles(s: &str) -> Result<(usize, usize), ConfigError> {
    let bad = || ConfigError::new("obstacles", format!("expected a count M or a range A..B, got {s:?}"));
    let (a, b) = match s.split_once("..") {
        Some((a, b)) => {
            (a.trim().parse().map_err(|_| bad())?, b.trim_start_matches('=').trim().parse().map_err(|_| bad())?)
        }
        None => {
            let m = s.trim().parse().map_err(|_| bad())?;
            (m, m)
        }
    };
    if a > b {
        return Err(ConfigError::new("obstacles", format!("range {a}..{b} is empty")));
    }
    Ok((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obstacle_counts_and_ranges_parse() {
        assert_eq!(parse_obstacles("3").unwrap(), (3, 3));
        assert_eq!(parse_obstacles("0..10").unwrap(), (0, 10));
        for bad in ["", "x", "3..", "5..2", "-1"] {
            assert_eq!(parse_obstacles(bad).unwrap_err().field, "obstacles", "{bad}");
        }
    }
}
