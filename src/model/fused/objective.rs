//! The losses of `model::loss` computed point by point on the host, with their gradients with
//! respect to the two logits.
//!
//! The same log-space forms as the burn path: `log σ` through a softplus, and for the products
//! o_F = σ(c)·σ(b), o_R = σ(c)·σ(−b) `log(1 − σ(x)σ(y)) = LSE(−x, −y, −x−y) + log σ(x) + log σ(y)`.
//! Its derivative `d log(1 − p)/dx = −σ(−x)·e^(−LSE)` is formed as `−exp(log σ(−x) − LSE)`,
//! whose exponent is never positive, so nothing overflows for any logits. Point terms are
//! evaluated in f64 and summed in point order.

use serde::{Deserialize, Serialize};

use crate::model::loss::{FitLossWeights, TTT_NON_EMPTY_WEIGHT};

/// Smallest mean probability fed to a `−log` (the burn path's floor).
const LOG_FLOOR: f64 = 1e-12;

/// What a backward pass minimises; labels are 0/1 values, one per point unless stated.
#[derive(Debug, Clone, Copy)]
pub enum Objective<'a> {
    /// METHOD §3 ([`crate::model::loss::training_loss`]): every shape's points come in four
    /// segments of `segment` points, targets C, F, R, B; each label slice is `[shapes, segment]`.
    Train {
        /// Points per target segment (each shape has `4·segment` points).
        segment: usize,
        /// C labels of the C segments.
        complete: &'a [f32],
        /// F labels of the F segments.
        fractured: &'a [f32],
        /// R labels of the R segments.
        restoration: &'a [f32],
        /// B labels of the B segments.
        break_: &'a [f32],
        /// Weight of the code regulariser (`code_regulariser_weight(epoch)`).
        code_weight: f32,
    },
    /// METHOD §5 ([`crate::model::loss::ttt_loss`]) over all points.
    Ttt {
        /// F labels.
        fractured: &'a [f32],
        /// Pseudo-restoration labels R̂.
        pseudo_restoration: &'a [f32],
        /// Weight α of the pseudo-label term.
        alpha: f32,
    },
    /// METHOD §4 ([`crate::model::loss::fit_loss`]) over all points.
    Fit {
        /// F labels.
        fractured: &'a [f32],
        /// The term weights.
        weights: FitLossWeights,
    },
}

/// The value of an objective and its terms (zero where the objective has no such term), each
/// the unweighted term as `model::loss` reports it, except `code`, which is the weighted one for
/// [`Objective::Train`] (as `TrainingLoss::code`) and the unweighted one for
/// [`Objective::Fit`] (as `FitLoss::code`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LossReport {
    /// What is minimised.
    pub total: f32,
    /// BCE(c, C).
    pub complete: f32,
    /// BCE(b, B).
    pub break_: f32,
    /// BCE(ô_F, F).
    pub fractured: f32,
    /// BCE(ô_R, R) or BCE(ô_R, R̂).
    pub restoration: f32,
    /// `−log mean ô_R`.
    pub non_empty: f32,
    /// `−log(1 − mean((o_C − F)²))`.
    pub closeness: f32,
    /// The code regulariser.
    pub code: f32,
}

fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn log_sigmoid(x: f64) -> f64 {
    -softplus(-x)
}

fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// BCE of one logit against target t, and its derivative.
fn logit_bce(x: f64, t: f64) -> (f64, f64) {
    let loss = -(t * log_sigmoid(x) + (1.0 - t) * log_sigmoid(-x));
    (loss, sigmoid(x) - t)
}

/// Log-probabilities of p = σ(x)·σ(y) with the pieces their derivatives need.
struct Product {
    log_p: f64,
    log_not_p: f64,
    /// `d log p / dx`, `d log p / dy`.
    dlog_p: [f64; 2],
    /// `d log(1 − p) / dx`, `d log(1 − p) / dy`.
    dlog_not_p: [f64; 2],
}

fn product(x: f64, y: f64) -> Product {
    let (lsx, lsy) = (log_sigmoid(x), log_sigmoid(y));
    let (nx, ny) = (-x, -y);
    let nxy = nx + ny;
    let max = nx.max(ny).max(nxy);
    let lse = ((nx - max).exp() + (ny - max).exp() + (nxy - max).exp()).ln() + max;
    let (lsnx, lsny) = (log_sigmoid(-x), log_sigmoid(-y));
    Product {
        log_p: lsx + lsy,
        log_not_p: lse + lsx + lsy,
        dlog_p: [lsnx.exp(), lsny.exp()],
        dlog_not_p: [-(lsnx - lse).exp(), -(lsny - lse).exp()],
    }
}

/// BCE of a product probability against t, and its derivatives in x and y.
fn product_bce(p: &Product, t: f64) -> (f64, [f64; 2]) {
    let loss = -(t * p.log_p + (1.0 - t) * p.log_not_p);
    let grad = [0, 1].map(|i| -(t * p.dlog_p[i] + (1.0 - t) * p.dlog_not_p[i]));
    (loss, grad)
}

/// Evaluates `objective` at logits `c`, `b` (`[shapes, points]` each, shape-major) and codes,
/// writing `d total / d c`, `d total / d b` and the gradients of the codes
/// (`[shapes, latent_dim]` each, overwritten).
#[allow(clippy::too_many_arguments)]
pub(super) fn evaluate(
    objective: &Objective<'_>,
    shapes: usize,
    points: usize,
    c: &[f32],
    b: &[f32],
    complete_codes: &[f32],
    break_codes: &[f32],
    dc: &mut [f32],
    db: &mut [f32],
    complete_code_grad: &mut [f32],
    break_code_grad: &mut [f32],
) -> LossReport {
    let n = shapes * points;
    let mut report = LossReport::default();
    complete_code_grad.fill(0.0);
    break_code_grad.fill(0.0);
    match *objective {
        Objective::Train {
            segment,
            complete,
            fractured,
            restoration,
            break_,
            code_weight,
        } => {
            let count = (shapes * segment) as f64;
            let mut sums = [0.0f64; 4];
            for s in 0..shapes {
                for p in 0..points {
                    let r = s * points + p;
                    let (target, local) = (p / segment, p % segment);
                    let label = s * segment + local;
                    let (x, y) = (f64::from(c[r]), f64::from(b[r]));
                    let (loss, gx, gy) = match target {
                        0 => {
                            let (l, g) = logit_bce(x, f64::from(complete[label]));
                            (l, g, 0.0)
                        }
                        1 => {
                            let (l, [gx, gy]) =
                                product_bce(&product(x, y), f64::from(fractured[label]));
                            (l, gx, gy)
                        }
                        2 => {
                            let (l, [gx, gy]) =
                                product_bce(&product(x, -y), f64::from(restoration[label]));
                            (l, gx, -gy)
                        }
                        _ => {
                            let (l, g) = logit_bce(y, f64::from(break_[label]));
                            (l, 0.0, g)
                        }
                    };
                    sums[target] += loss;
                    dc[r] = (gx / count) as f32;
                    db[r] = (gy / count) as f32;
                }
            }
            let [lc, lf, lr, lb] = sums.map(|s| (s / count) as f32);
            let squared_norms = |codes: &[f32], grad: &mut [f32]| -> f64 {
                let mut sum = 0.0f64;
                for (z, g) in codes.iter().zip(grad.iter_mut()) {
                    sum += f64::from(*z) * f64::from(*z);
                    *g = (2.0 * f64::from(code_weight) * f64::from(*z) / shapes as f64) as f32;
                }
                sum / shapes as f64
            };
            let codes = squared_norms(complete_codes, complete_code_grad)
                + squared_norms(break_codes, break_code_grad);
            report.complete = lc;
            report.fractured = lf;
            report.restoration = lr;
            report.break_ = lb;
            report.code = (codes * f64::from(code_weight)) as f32;
            report.total = report.complete
                + report.break_
                + report.fractured
                + report.restoration
                + report.code;
        }
        Objective::Ttt {
            fractured,
            pseudo_restoration,
            alpha,
        } => {
            let alpha = f64::from(alpha);
            let count = n as f64;
            let (mut f_sum, mut r_sum, mut r_mass) = (0.0f64, 0.0f64, 0.0f64);
            // The non-empty term needs mean ô_R before its gradient is known: keep each point's
            // ô_R·σ(−c) and ô_R·σ(b) and add that part afterwards.
            let mut mass_grad = Vec::with_capacity(n);
            for r in 0..n {
                let (x, y) = (f64::from(c[r]), f64::from(b[r]));
                let (lf, [fx, fy]) = product_bce(&product(x, y), f64::from(fractured[r]));
                let restoration = product(x, -y);
                let (lr, [rx, ry]) = product_bce(&restoration, f64::from(pseudo_restoration[r]));
                f_sum += lf;
                r_sum += lr;
                let mass = restoration.log_p.exp();
                r_mass += mass;
                mass_grad.push([mass * restoration.dlog_p[0], -mass * restoration.dlog_p[1]]);
                dc[r] = ((fx + alpha * rx) / count) as f32;
                db[r] = ((fy - alpha * ry) / count) as f32;
            }
            let mean_mass = r_mass / count;
            let non_empty = -mean_mass.max(LOG_FLOOR).ln();
            let weight = f64::from(TTT_NON_EMPTY_WEIGHT);
            if mean_mass >= LOG_FLOOR {
                let factor = -weight / (mean_mass * count);
                for (r, [mx, my]) in mass_grad.iter().enumerate() {
                    dc[r] = (f64::from(dc[r]) + factor * mx) as f32;
                    db[r] = (f64::from(db[r]) + factor * my) as f32;
                }
            }
            report.fractured = (f_sum / count) as f32;
            report.restoration = (r_sum / count) as f32;
            report.non_empty = non_empty as f32;
            report.total = (f_sum / count + alpha * r_sum / count + weight * non_empty) as f32;
        }
        Objective::Fit { fractured, weights } => {
            let count = n as f64;
            let w_data = f64::from(weights.data);
            let (mut f_sum, mut r_mass, mut gap_sum) = (0.0f64, 0.0f64, 0.0f64);
            let mut mass_grad = Vec::with_capacity(n);
            let mut gap_grad = Vec::with_capacity(n);
            for r in 0..n {
                let (x, y) = (f64::from(c[r]), f64::from(b[r]));
                let t = f64::from(fractured[r]);
                let (lf, [fx, fy]) = product_bce(&product(x, y), t);
                f_sum += lf;
                let restoration = product(x, -y);
                let mass = restoration.log_p.exp();
                r_mass += mass;
                mass_grad.push([mass * restoration.dlog_p[0], -mass * restoration.dlog_p[1]]);
                let o_c = log_sigmoid(x).exp();
                gap_sum += (o_c - t) * (o_c - t);
                // d(o_C − t)²/dc = 2(o_C − t)·o_C·σ(−c).
                gap_grad.push(2.0 * (o_c - t) * o_c * log_sigmoid(-x).exp());
                dc[r] = (w_data * fx / count) as f32;
                db[r] = (w_data * fy / count) as f32;
            }
            let mean_mass = r_mass / count;
            let non_empty = -mean_mass.max(LOG_FLOOR).ln();
            if mean_mass >= LOG_FLOOR {
                let factor = -f64::from(weights.non_empty) / (mean_mass * count);
                for (r, [mx, my]) in mass_grad.iter().enumerate() {
                    dc[r] = (f64::from(dc[r]) + factor * mx) as f32;
                    db[r] = (f64::from(db[r]) + factor * my) as f32;
                }
            }
            let gap = gap_sum / count;
            let closeness = -(1.0 - gap).max(LOG_FLOOR).ln();
            if 1.0 - gap >= LOG_FLOOR {
                let factor = f64::from(weights.closeness) / ((1.0 - gap) * count);
                for (r, g) in gap_grad.iter().enumerate() {
                    dc[r] = (f64::from(dc[r]) + factor * g) as f32;
                }
            }
            let element_means = |codes: &[f32], grad: &mut [f32]| -> f64 {
                if codes.is_empty() {
                    return 0.0;
                }
                let len = codes.len() as f64;
                let mut sum = 0.0f64;
                for (z, g) in codes.iter().zip(grad.iter_mut()) {
                    sum += f64::from(*z) * f64::from(*z);
                    *g = (f64::from(weights.code) * 2.0 * f64::from(*z) / len) as f32;
                }
                sum / len
            };
            let code = element_means(complete_codes, complete_code_grad)
                + element_means(break_codes, break_code_grad);
            report.fractured = (f_sum / count) as f32;
            report.non_empty = non_empty as f32;
            report.closeness = closeness as f32;
            report.code = code as f32;
            report.total = (w_data * f_sum / count
                + f64::from(weights.non_empty) * non_empty
                + f64::from(weights.closeness) * closeness
                + f64::from(weights.code) * code) as f32;
        }
    }
    report
}

/// Checks the label lengths of `objective` for `shapes × points` points; a message on failure.
pub(super) fn check(objective: &Objective<'_>, shapes: usize, points: usize) -> Result<(), String> {
    let n = shapes * points;
    let labels_ok = |name: &str, labels: &[f32], expected: usize| {
        if labels.len() != expected {
            return Err(format!(
                "{name}: {} labels for {expected} points",
                labels.len()
            ));
        }
        if labels.iter().any(|l| !(0.0..=1.0).contains(l)) {
            return Err(format!("{name}: labels must lie in [0, 1]"));
        }
        Ok(())
    };
    match *objective {
        Objective::Train {
            segment,
            complete,
            fractured,
            restoration,
            break_,
            code_weight,
        } => {
            if segment == 0 || points != 4 * segment {
                return Err(format!(
                    "a training batch needs 4 segments per shape: {points} points, segment {segment}"
                ));
            }
            if !code_weight.is_finite() {
                return Err("code_weight is not finite".into());
            }
            let expected = shapes * segment;
            labels_ok("complete", complete, expected)?;
            labels_ok("fractured", fractured, expected)?;
            labels_ok("restoration", restoration, expected)?;
            labels_ok("break", break_, expected)
        }
        Objective::Ttt {
            fractured,
            pseudo_restoration,
            alpha,
        } => {
            if !alpha.is_finite() {
                return Err("alpha is not finite".into());
            }
            labels_ok("fractured", fractured, n)?;
            labels_ok("pseudo_restoration", pseudo_restoration, n)
        }
        Objective::Fit { fractured, .. } => labels_ok("fractured", fractured, n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every derivative against a central difference of the loss itself, at saturating and
    /// moderate logits alike.
    #[test]
    fn point_gradients_match_finite_differences() {
        let xs = [-30.0f64, -4.0, -0.5, 0.0, 0.7, 3.0, 25.0];
        let ys = [2.0f64, -20.0, 0.3, 0.0, -1.5, 6.0, 30.0];
        let h = 1e-5;
        for (&x, &y) in xs.iter().zip(&ys) {
            for t in [0.0, 1.0, 0.3] {
                let (_, [gx, gy]) = product_bce(&product(x, y), t);
                let f = |x: f64, y: f64| product_bce(&product(x, y), t).0;
                let nx = (f(x + h, y) - f(x - h, y)) / (2.0 * h);
                let ny = (f(x, y + h) - f(x, y - h)) / (2.0 * h);
                assert!(
                    (gx - nx).abs() < 1e-6 * nx.abs().max(1.0),
                    "{x} {y} {t}: {gx} {nx}"
                );
                assert!(
                    (gy - ny).abs() < 1e-6 * ny.abs().max(1.0),
                    "{x} {y} {t}: {gy} {ny}"
                );
                let (_, g) = logit_bce(x, t);
                let n = (logit_bce(x + h, t).0 - logit_bce(x - h, t).0) / (2.0 * h);
                assert!((g - n).abs() < 1e-6);
            }
        }
        // The saturated corner where a naive p/(1 − p) overflows stays finite.
        let (loss, grad) = product_bce(&product(100.0, 100.0), 0.0);
        assert!(loss.is_finite() && grad.iter().all(|g| g.is_finite()));
    }
}
