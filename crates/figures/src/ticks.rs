//! Axis ticks and their labels: "nice" linear steps (1, 2, 5 × 10^k) with
//! labels that carry exactly the digits the step needs (no `-0`, no
//! `20.0` repeated), and logarithmic axes with decade ticks labelled 10^k.

/// Ticks of one axis: positions in the plotted coordinate (log10 of the
/// value on a log axis), their labels, and light (minor) positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Ticks {
    pub positions: Vec<f64>,
    pub labels: Vec<String>,
    pub minor: Vec<f64>,
}

impl Ticks {
    /// The label of the tick nearest `v` (plotters asks by position).
    pub fn label_at(&self, v: f64) -> String {
        self.positions
            .iter()
            .zip(&self.labels)
            .min_by(|a, b| (a.0 - v).abs().total_cmp(&(b.0 - v).abs()))
            .map(|(_, l)| l.clone())
            .unwrap_or_default()
    }
}

/// The nice step (1, 2 or 5 × 10^k) that puts about `target` ticks on a
/// span.
pub fn nice_step(span: f64, target: usize) -> f64 {
    let raw = (span / target.max(1) as f64).abs();
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    let m = raw / mag;
    let f = if m <= 1.0 + 1e-9 {
        1.0
    } else if m <= 2.0 + 1e-9 {
        2.0
    } else if m <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    f * mag
}

/// Linear ticks on [lo, hi]: multiples of a nice step, labelled with the
/// decimals the step needs (integers without decimals), scientific notation
/// when the values are very large or small.
pub fn linear(lo: f64, hi: f64, target: usize) -> Ticks {
    let step = nice_step(hi - lo, target);
    let k0 = (lo / step - 1e-9).ceil() as i64;
    let k1 = (hi / step + 1e-9).floor() as i64;
    let positions: Vec<f64> = (k0..=k1).map(|k| k as f64 * step).collect();
    let labels = positions.iter().map(|&v| format_tick(v, step)).collect();
    // Minor ticks at a fifth (or half, for a 2-step) of the step.
    let sub = if (step / 10f64.powf(step.log10().floor()) - 2.0).abs() < 1e-9 {
        2
    } else {
        5
    };
    let ms = step / sub as f64;
    let m0 = (lo / ms - 1e-9).ceil() as i64;
    let m1 = (hi / ms + 1e-9).floor() as i64;
    let minor = (m0..=m1)
        .filter(|m| m.rem_euclid(sub) != 0)
        .map(|m| m as f64 * ms)
        .collect();
    Ticks {
        positions,
        labels,
        minor,
    }
}

/// A tick value written with the digits its step resolves: `step` = 0.05
/// gives two decimals, `step` = 5 none; beyond 1e5 or below 1e-3 in
/// magnitude, scientific notation with the mantissa digits the step needs.
/// Never `-0`.
pub fn format_tick(v: f64, step: f64) -> String {
    let v = if v.abs() < 1e-9 * step.abs() { 0.0 } else { v };
    if v == 0.0 {
        return "0".into();
    }
    let mag = v.abs().log10().floor();
    let step_mag = step.abs().log10().floor();
    let s = if !(-3.0..5.0).contains(&mag) {
        // Mantissa digits: as many as the step resolves at this magnitude.
        let d = ((mag - step_mag).max(0.0) as usize).min(12);
        let s = format!("{v:.d$e}");
        // Rust writes 1.5e-5; keep it, it is what every plotting tool reads.
        s
    } else {
        let d = (-step_mag).max(0.0) as usize;
        // A step of 2.5 × 10^k needs one digit more than 10^k.
        let m = step / 10f64.powf(step_mag);
        let d = if (m - m.round()).abs() > 1e-6 {
            d + 1
        } else {
            d
        };
        format!("{v:.d$}")
    };
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Unicode superscript of an integer exponent.
fn superscript(e: i64) -> String {
    const DIGITS: [char; 10] = ['⁰', '¹', '²', '³', '⁴', '⁵', '⁶', '⁷', '⁸', '⁹'];
    let mut s = String::new();
    if e < 0 {
        s.push('⁻');
    }
    for c in e.unsigned_abs().to_string().chars() {
        s.push(DIGITS[c as usize - '0' as usize]);
    }
    s
}

/// Ticks of a logarithmic axis over log10 values [lo, hi]: decades labelled
/// 10^k (every second or fifth decade when there are many), minor ticks at
/// 2-9 × 10^k; a range narrower than about one decade gets 1-2-5 ticks
/// labelled with their values instead.
pub fn logarithmic(lo: f64, hi: f64) -> Ticks {
    let d0 = (lo - 1e-9).ceil() as i64;
    let d1 = (hi + 1e-9).floor() as i64;
    let mut minor = Vec::new();
    let decades = (d1 - d0 + 1).max(0);
    if decades >= 2 {
        let every = if decades > 24 {
            5
        } else if decades > 10 {
            2
        } else {
            1
        };
        let ds: Vec<i64> = (d0..=d1).filter(|d| d.rem_euclid(every) == 0).collect();
        if decades <= 12 {
            for d in (d0 - 1)..=d1 {
                for m in 2..=9 {
                    let p = d as f64 + (m as f64).log10();
                    if p >= lo && p <= hi {
                        minor.push(p);
                    }
                }
            }
        }
        return Ticks {
            positions: ds.iter().map(|&d| d as f64).collect(),
            labels: ds
                .iter()
                .map(|&d| format!("10{}", superscript(d)))
                .collect(),
            minor,
        };
    }
    // Less than two decades: 1, 2, 5 (or every mantissa) within the range.
    let mut positions = Vec::new();
    let mut labels = Vec::new();
    let mants: &[f64] = if hi - lo > 0.5 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    };
    for d in (lo.floor() as i64)..=(hi.ceil() as i64) {
        for &m in mants {
            let v = m * 10f64.powi(d as i32);
            let p = v.log10();
            if p >= lo - 1e-9 && p <= hi + 1e-9 {
                positions.push(p);
                labels.push(format_tick(v, v / m * if m == 1.5 { 0.5 } else { 1.0 }));
            }
        }
    }
    if positions.len() < 2 {
        // Narrower still: linear ticks on the values, placed at their logs.
        let t = linear(10f64.powf(lo), 10f64.powf(hi), 4);
        return Ticks {
            positions: t.positions.iter().map(|v| v.log10()).collect(),
            labels: t.labels,
            minor: vec![],
        };
    }
    Ticks {
        positions,
        labels,
        minor,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distinct(t: &Ticks) -> bool {
        let mut l = t.labels.clone();
        l.sort();
        l.dedup();
        l.len() == t.labels.len()
    }

    #[test]
    fn linear_ticks_carry_the_digits_of_their_step() {
        let t = linear(0.0, 1.0, 5);
        assert_eq!(t.labels, ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        let t = linear(-2.0, 18.0, 5);
        assert_eq!(t.labels, ["0", "5", "10", "15"]);
        // Integers: no decimals. A range about zero never shows "-0".
        let t = linear(-0.3, 0.3, 6);
        assert!(t.labels.iter().all(|l| l != "-0" && l != "-0.0"));
        assert!(t.labels.contains(&"0".to_string()));
        let t = linear(0.0, 300.0, 6);
        assert!(t.labels.iter().all(|l| !l.contains('.')), "{:?}", t.labels);
    }

    #[test]
    fn small_and_large_values_take_scientific_labels_that_stay_distinct() {
        let t = linear(1.2e-6, 1.9e-6, 6);
        assert!(distinct(&t) && t.labels.len() >= 3, "{:?}", t.labels);
        assert!(t.labels.iter().all(|l| l.contains('e')));
        let t = linear(19.9999999997, 20.0000000003, 6);
        assert!(distinct(&t), "{:?}", t.labels);
        let t = linear(0.0, 4e6, 5);
        assert!(distinct(&t) && t.labels[1].contains('e'), "{:?}", t.labels);
    }

    #[test]
    fn log_axes_have_decade_ticks() {
        let t = logarithmic(-8.3, -4.2);
        assert_eq!(t.labels, ["10⁻⁸", "10⁻⁷", "10⁻⁶", "10⁻⁵"]);
        assert_eq!(t.positions, [-8.0, -7.0, -6.0, -5.0]);
        assert!(
            t.minor
                .iter()
                .any(|&m| (m - (2e-8f64).log10()).abs() < 1e-12)
        );
        let t = logarithmic(0.0, 30.0);
        assert!(t.positions.len() <= 7, "{:?}", t.labels);
        // Within one decade: values, not exponents.
        let t = logarithmic((2.0f64).log10(), (9.0f64).log10());
        assert!(distinct(&t) && t.labels.len() >= 2, "{:?}", t.labels);
        assert!(t.labels.contains(&"5".to_string()), "{:?}", t.labels);
    }
}
