//! What every bench reports and how: latency percentiles of a series, and a
//! result printed as JSON or as the bench's table.

use anyhow::Result;
use serde::Serialize;

/// Prints `value` as pretty JSON, or as its `table`.
pub(crate) fn print_result<T: Serialize>(
    json: bool,
    value: &T,
    table: fn(&T) -> String,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(value)?);
    } else {
        print!("{}", table(value));
    }
    Ok(())
}

/// Latency percentiles of one series, µs.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub samples: usize,
}

impl Percentiles {
    pub fn of(samples_ns: &mut [u64]) -> Percentiles {
        samples_ns.sort_unstable();
        let at = |q: f64| -> f64 {
            if samples_ns.is_empty() {
                return f64::NAN;
            }
            let i = ((samples_ns.len() as f64 - 1.0) * q).round() as usize;
            samples_ns[i.min(samples_ns.len() - 1)] as f64 / 1000.0
        };
        Percentiles {
            p50: at(0.5),
            p99: at(0.99),
            p999: at(0.999),
            max: at(1.0),
            samples: samples_ns.len(),
        }
    }
}
