//! The losses of training (METHOD §3), latent fitting (§4) and test-time training (§5).
//!
//! Every binary cross-entropy is computed from logits in log space, including those of the
//! products o_F = σ(c)·σ(b) and o_R = σ(c)·σ(−b): `log o_F = log σ(c) + log σ(b)` and
//! `log(1 − σ(x)·σ(y)) = log(e^−x + e^−y + e^−x−y) + log σ(x) + log σ(y)`, the first term a
//! log-sum-exp with the maximum taken out. So no probability is ever clamped, saturated networks
//! still get gradients, and nothing overflows. (The reference clamps ô_F, ô_R to [1e-6, 1 − 1e-6].)
//!
//! All point means are plain means over the points given; callers choose which points.

use burn::tensor::{Tensor, activation};

use super::decoder::Logits;

/// Weight of the code regulariser at full strength (§3): `1e-4 · mean ‖z‖²`.
pub const CODE_REGULARISER: f32 = 1e-4;

/// Epochs over which the code regulariser ramps up linearly from 0 (§3: `min(1, epoch/100)`).
pub const CODE_REGULARISER_RAMP_EPOCHS: f32 = 100.0;

/// Weight of the "restoration must not be empty" term of test-time training (§5).
pub const TTT_NON_EMPTY_WEIGHT: f32 = 1e-10;

/// `log σ(x)` and `log(1 − σ(x))` of one logit tensor.
#[derive(Debug, Clone)]
pub struct LogProbability {
    /// `log p`.
    pub log_p: Tensor<2>,
    /// `log(1 − p)`.
    pub log_not_p: Tensor<2>,
}

impl LogProbability {
    /// From a logit: `log σ(x)` and `log σ(−x)`.
    pub fn from_logit(logit: Tensor<2>) -> Self {
        Self {
            log_p: activation::log_sigmoid(logit.clone()),
            log_not_p: activation::log_sigmoid(logit.neg()),
        }
    }

    /// `p = σ(x)·σ(y)` for logits x and y, computed in log space.
    pub fn product(x: Tensor<2>, y: Tensor<2>) -> Self {
        let log_sx = activation::log_sigmoid(x.clone());
        let log_sy = activation::log_sigmoid(y.clone());
        let (nx, ny) = (x.neg(), y.neg());
        let nxy = nx.clone() + ny.clone();
        // The log-sum-exp does not depend on the subtracted maximum, so it is detached: the
        // gradient is exact and the max needs no backward pass of its own.
        let max = nx
            .clone()
            .max_pair(ny.clone())
            .max_pair(nxy.clone())
            .detach();
        let sum = (nx - max.clone()).exp() + (ny - max.clone()).exp() + (nxy - max.clone()).exp();
        let log_sum_exp = sum.log() + max;
        Self {
            log_p: log_sx.clone() + log_sy.clone(),
            log_not_p: log_sum_exp + log_sx + log_sy,
        }
    }

    /// The probability itself.
    pub fn probability(&self) -> Tensor<2> {
        self.log_p.clone().exp()
    }

    /// Mean binary cross-entropy against 0/1 `targets` of the same shape:
    /// `−mean(t·log p + (1 − t)·log(1 − p))`.
    pub fn bce(&self, targets: Tensor<2>) -> Tensor<1> {
        let not_targets = targets.clone().neg().add_scalar(1.0);
        (targets * self.log_p.clone() + not_targets * self.log_not_p.clone())
            .mean()
            .neg()
    }

    /// The points along dimension 1 from `start`, `length` of them.
    pub fn narrow(&self, start: usize, length: usize) -> Self {
        Self {
            log_p: self.log_p.clone().narrow(1, start, length),
            log_not_p: self.log_not_p.clone().narrow(1, start, length),
        }
    }
}

/// Log-probabilities of the four sets from the two logits (b may be absent: then o_B ≡ 1, so
/// o_F = o_C, and there is no restoration).
#[derive(Debug, Clone)]
pub struct PartLogProbabilities {
    /// C.
    pub complete: LogProbability,
    /// B (`None` without a break network).
    pub break_: Option<LogProbability>,
    /// F = C ∩ B (equal to C without a break network).
    pub fractured: LogProbability,
    /// R = C \ B (`None` without a break network).
    pub restoration: Option<LogProbability>,
}

impl PartLogProbabilities {
    /// From a network output.
    pub fn from_logits(logits: &Logits) -> Self {
        let complete = LogProbability::from_logit(logits.complete.clone());
        match &logits.break_ {
            Some(b) => Self {
                break_: Some(LogProbability::from_logit(b.clone())),
                fractured: LogProbability::product(logits.complete.clone(), b.clone()),
                restoration: Some(LogProbability::product(
                    logits.complete.clone(),
                    b.clone().neg(),
                )),
                complete,
            },
            None => Self {
                fractured: complete.clone(),
                complete,
                break_: None,
                restoration: None,
            },
        }
    }
}

/// Sum of squares of each code row, averaged over rows: `mean ‖z‖²`.
pub fn mean_squared_norm(codes: Tensor<2>) -> Tensor<1> {
    codes.square().sum_dim(1).mean()
}

/// Strength of the training code regulariser at a (1-based) epoch: `1e-4 · min(1, epoch/100)`.
pub fn code_regulariser_weight(epoch: usize) -> f32 {
    CODE_REGULARISER * (epoch as f32 / CODE_REGULARISER_RAMP_EPOCHS).min(1.0)
}

/// Labels of a training batch. The points of each shape come in consecutive segments, one per
/// target in the order C, F, R, B, each drawn balanced (half inside, half outside) for its own
/// target; each target's cross-entropy is taken over its own segment only. A model without a
/// break network is trained on the C segment alone.
#[derive(Debug, Clone)]
pub struct SegmentLabels {
    /// Points per segment (the batch has `4·segment` points per shape, or `segment` without B).
    pub segment: usize,
    /// C labels on the C segment, `[S, segment]`.
    pub complete: Tensor<2>,
    /// F labels on the F segment (`None` without a break network).
    pub fractured: Option<Tensor<2>>,
    /// R labels on the R segment.
    pub restoration: Option<Tensor<2>>,
    /// B labels on the B segment.
    pub break_: Option<Tensor<2>>,
}

/// The training loss and its terms (each a one-element tensor).
#[derive(Debug, Clone)]
pub struct TrainingLoss {
    /// What is minimised: the sum of the terms below.
    pub total: Tensor<1>,
    /// BCE(c, C).
    pub complete: Tensor<1>,
    /// BCE(b, B) (zero without a break network).
    pub break_: Tensor<1>,
    /// BCE(ô_F, F).
    pub fractured: Tensor<1>,
    /// BCE(ô_R, R).
    pub restoration: Tensor<1>,
    /// The weighted code regulariser.
    pub code: Tensor<1>,
}

/// METHOD §3: `BCE(c, C) + BCE(b, B) + BCE(ô_F, F) + BCE(ô_R, R)` (weights 1, each a mean over
/// its segment) `+ code_weight · (mean ‖z_C‖² + mean ‖z_B‖²)` over the batch's codes.
pub fn training_loss(
    logits: &Logits,
    labels: &SegmentLabels,
    complete_codes: Tensor<2>,
    break_codes: Option<Tensor<2>>,
    code_weight: f32,
) -> TrainingLoss {
    let q = labels.segment;
    let parts = PartLogProbabilities::from_logits(logits);
    let complete = parts.complete.narrow(0, q).bce(labels.complete.clone());
    let zero = complete.zeros_like();
    let term = |part: &Option<LogProbability>, target: &Option<Tensor<2>>, segment: usize| match (
        part, target,
    ) {
        (Some(part), Some(target)) => part.narrow(segment * q, q).bce(target.clone()),
        _ => zero.clone(),
    };
    let fractured = match &labels.fractured {
        Some(target) if parts.break_.is_some() => parts.fractured.narrow(q, q).bce(target.clone()),
        _ => zero.clone(),
    };
    let restoration = term(&parts.restoration, &labels.restoration, 2);
    let break_ = term(&parts.break_, &labels.break_, 3);
    let mut codes = mean_squared_norm(complete_codes);
    if let Some(break_codes) = break_codes {
        codes = codes + mean_squared_norm(break_codes);
    }
    let code = codes.mul_scalar(code_weight);
    let total =
        complete.clone() + break_.clone() + fractured.clone() + restoration.clone() + code.clone();
    TrainingLoss {
        total,
        complete,
        break_,
        fractured,
        restoration,
        code,
    }
}

/// Weights of the latent-fit loss (METHOD §4).
///
/// The reference divides its data term, already a mean, once more by the number of points per
/// iteration (8000). Adam is invariant to the overall scale of the loss (up to its ε), so only
/// the ratios between the terms matter; we keep the reference ratios by default, as the fixed
/// weight 1/8000 on the mean BCE, independent of how many points an iteration actually draws,
/// so that changing the draw size does not silently rebalance the terms.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitLossWeights {
    /// Weight of the mean `BCE(ô_F, F)`; the reference's `1/8000`.
    pub data: f32,
    /// Weight of `−log mean ô_R` (the restoration must not be empty); `1e-5`.
    pub non_empty: f32,
    /// Weight of `−log(1 − mean((o_C − F)²))` (the completion stays close to F); `0.005`.
    pub closeness: f32,
    /// Weight of `mean z_C² + mean z_B²`; `1e-4`.
    pub code: f32,
}

impl Default for FitLossWeights {
    fn default() -> Self {
        Self {
            data: 1.0 / 8000.0,
            non_empty: 1e-5,
            closeness: 0.005,
            code: 1e-4,
        }
    }
}

/// The latent-fit loss and its unweighted terms.
#[derive(Debug, Clone)]
pub struct FitLoss {
    /// The weighted sum that is minimised.
    pub total: Tensor<1>,
    /// Mean BCE(ô_F, F) (BCE(o_C, F) without a break network).
    pub data: Tensor<1>,
    /// `−log mean ô_R` (zero without a break network).
    pub non_empty: Tensor<1>,
    /// `−log(1 − mean((o_C − F)²))`.
    pub closeness: Tensor<1>,
    /// `mean z_C² + mean z_B²` (element means).
    pub code: Tensor<1>,
}

/// Smallest mean probability fed to a `−log`: keeps the terms finite when a set is empty.
const LOG_FLOOR: f32 = 1e-12;

/// METHOD §4 for one shape: `fractured` holds the 0/1 F labels of the points `[1, N]`.
pub fn fit_loss(
    logits: &Logits,
    fractured: Tensor<2>,
    complete_code: Tensor<2>,
    break_code: Option<Tensor<2>>,
    weights: &FitLossWeights,
) -> FitLoss {
    let parts = PartLogProbabilities::from_logits(logits);
    let data = parts.fractured.bce(fractured.clone());
    let zero = data.zeros_like();
    let non_empty = match &parts.restoration {
        Some(r) => r.probability().mean().clamp_min(LOG_FLOOR).log().neg(),
        None => zero.clone(),
    };
    let squared_gap = (parts.complete.probability() - fractured).square().mean();
    let closeness = squared_gap
        .neg()
        .add_scalar(1.0)
        .clamp_min(LOG_FLOOR)
        .log()
        .neg();
    let mut code = complete_code.square().mean();
    if let Some(break_code) = break_code {
        code = code + break_code.square().mean();
    }
    let total = data.clone().mul_scalar(weights.data)
        + non_empty.clone().mul_scalar(weights.non_empty)
        + closeness.clone().mul_scalar(weights.closeness)
        + code.clone().mul_scalar(weights.code);
    FitLoss {
        total,
        data,
        non_empty,
        closeness,
        code,
    }
}

/// The test-time-training loss and its terms.
#[derive(Debug, Clone)]
pub struct TttLoss {
    /// `BCE(ô_F, F) + α·BCE(ô_R, R̂) + 1e-10·(−log mean ô_R)`.
    pub total: Tensor<1>,
    /// Mean BCE(ô_F, F).
    pub fractured: Tensor<1>,
    /// Mean BCE(ô_R, R̂).
    pub restoration: Tensor<1>,
    /// `−log mean ô_R`.
    pub non_empty: Tensor<1>,
}

/// METHOD §5: `fractured` and `pseudo_restoration` hold 0/1 labels `[1, N]`; `alpha` weighs the
/// pseudo-label term (0.1 in the paper). `None` when the model has no break network.
pub fn ttt_loss(
    logits: &Logits,
    fractured: Tensor<2>,
    pseudo_restoration: Tensor<2>,
    alpha: f32,
) -> Option<TttLoss> {
    let parts = PartLogProbabilities::from_logits(logits);
    let restoration_part = parts.restoration?;
    let fractured = parts.fractured.bce(fractured);
    let restoration = restoration_part.bce(pseudo_restoration);
    let non_empty = restoration_part
        .probability()
        .mean()
        .clamp_min(LOG_FLOOR)
        .log()
        .neg();
    let total = fractured.clone()
        + restoration.clone().mul_scalar(alpha)
        + non_empty.clone().mul_scalar(TTT_NON_EMPTY_WEIGHT);
    Some(TttLoss {
        total,
        fractured,
        restoration,
        non_empty,
    })
}

/// The value of a one-element tensor.
pub fn scalar(tensor: &Tensor<1>) -> f32 {
    tensor.clone().into_scalar::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::decoder::tensor_values;
    use burn::tensor::{Device, TensorData};

    fn tensor(values: &[f32]) -> Tensor<2> {
        Tensor::<2>::from_data(
            TensorData::new(values.to_vec(), [1, values.len()]),
            &Device::flex(),
        )
    }

    fn sigmoid(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    #[test]
    fn product_log_probabilities_match_direct_formulas() {
        let xs = [-30.0f32, -4.0, -0.5, 0.0, 0.7, 3.0, 25.0];
        let ys = [2.0f32, -20.0, 0.3, 0.0, -1.5, 6.0, 30.0];
        let product = LogProbability::product(tensor(&xs), tensor(&ys));
        let log_p = tensor_values(product.log_p);
        let log_not_p = tensor_values(product.log_not_p);
        for i in 0..xs.len() {
            let p = sigmoid(f64::from(xs[i])) * sigmoid(f64::from(ys[i]));
            assert!((f64::from(log_p[i]) - p.ln()).abs() < 1e-4 * p.ln().abs().max(1.0));
            let expected = (1.0 - p).ln();
            // (1 − p) loses precision in f64 only where p is within 1e-12 of 1.
            if 1.0 - p > 1e-9 {
                assert!(
                    (f64::from(log_not_p[i]) - expected).abs() < 1e-4 * expected.abs().max(1.0),
                    "{i}: {} vs {expected}",
                    log_not_p[i]
                );
            }
            assert!(log_not_p[i].is_finite() && log_p[i].is_finite());
        }
    }

    #[test]
    fn bce_matches_the_clamped_probability_formula_away_from_saturation() {
        let logits = [-2.0f32, -0.3, 0.0, 0.9, 2.5];
        let targets = [0.0f32, 1.0, 1.0, 0.0, 1.0];
        let got = scalar(&LogProbability::from_logit(tensor(&logits)).bce(tensor(&targets)));
        let expected: f64 = logits
            .iter()
            .zip(&targets)
            .map(|(x, t)| {
                let p = sigmoid(f64::from(*x));
                -(f64::from(*t) * p.ln() + (1.0 - f64::from(*t)) * (1.0 - p).ln())
            })
            .sum::<f64>()
            / logits.len() as f64;
        assert!((f64::from(got) - expected).abs() < 1e-5);
    }

    #[test]
    fn code_regulariser_ramps_up_over_a_hundred_epochs() {
        assert_eq!(code_regulariser_weight(0), 0.0);
        assert!((code_regulariser_weight(50) - 5e-5).abs() < 1e-12);
        assert_eq!(code_regulariser_weight(100), 1e-4);
        assert_eq!(code_regulariser_weight(2000), 1e-4);
    }

    #[test]
    fn fit_and_ttt_losses_have_the_reference_terms() {
        let c = [3.0f32, 3.0, -3.0, 2.0];
        let b = [3.0f32, -3.0, 0.0, 4.0];
        let f = [1.0f32, 0.0, 0.0, 1.0];
        let logits = Logits {
            complete: tensor(&c),
            break_: Some(tensor(&b)),
        };
        let zc = tensor(&[0.1, -0.2]);
        let zb = tensor(&[0.3]);
        let weights = FitLossWeights::default();
        let loss = fit_loss(&logits, tensor(&f), zc, Some(zb), &weights);
        let o_c: Vec<f64> = c.iter().map(|x| sigmoid(f64::from(*x))).collect();
        let o_b: Vec<f64> = b.iter().map(|x| sigmoid(f64::from(*x))).collect();
        let o_r_mean: f64 = (0..4).map(|i| o_c[i] * (1.0 - o_b[i])).sum::<f64>() / 4.0;
        let gap: f64 = (0..4)
            .map(|i| (o_c[i] - f64::from(f[i])).powi(2))
            .sum::<f64>()
            / 4.0;
        let code = (0.01 + 0.04) / 2.0 + 0.09;
        assert!((f64::from(scalar(&loss.non_empty)) + o_r_mean.ln()).abs() < 1e-5);
        assert!((f64::from(scalar(&loss.closeness)) + (1.0 - gap).ln()).abs() < 1e-5);
        assert!((f64::from(scalar(&loss.code)) - code).abs() < 1e-6);
        let total = f64::from(scalar(&loss.data)) / 8000.0
            + 1e-5 * f64::from(scalar(&loss.non_empty))
            + 0.005 * f64::from(scalar(&loss.closeness))
            + 1e-4 * code;
        assert!((f64::from(scalar(&loss.total)) - total).abs() < 1e-7);

        let r_hat = [0.0f32, 1.0, 0.0, 0.0];
        let ttt = ttt_loss(&logits, tensor(&f), tensor(&r_hat), 0.1).unwrap();
        let total = f64::from(scalar(&ttt.fractured))
            + 0.1 * f64::from(scalar(&ttt.restoration))
            + 1e-10 * f64::from(scalar(&ttt.non_empty));
        assert!((f64::from(scalar(&ttt.total)) - total).abs() < 1e-6);
        let baseline = Logits {
            complete: tensor(&c),
            break_: None,
        };
        assert!(ttt_loss(&baseline, tensor(&f), tensor(&r_hat), 0.1).is_none());
    }

    #[test]
    fn training_loss_reads_each_target_on_its_own_segment() {
        // Two points per segment; logits are confident and right on every segment except R.
        let c = [5.0f32, -5.0, 5.0, 5.0, 5.0, 5.0, 5.0, -5.0];
        let b = [0.0f32, 0.0, 5.0, -5.0, -5.0, -5.0, 5.0, -5.0];
        let logits = Logits {
            complete: tensor(&c),
            break_: Some(tensor(&b)),
        };
        let labels = SegmentLabels {
            segment: 2,
            complete: tensor(&[1.0, 0.0]),
            fractured: Some(tensor(&[1.0, 0.0])),
            restoration: Some(tensor(&[0.0, 0.0])),
            break_: Some(tensor(&[1.0, 0.0])),
        };
        let loss = training_loss(&logits, &labels, tensor(&[0.0, 0.0]), None, 1e-4);
        assert!(scalar(&loss.complete) < 0.01);
        assert!(scalar(&loss.fractured) < 0.02);
        assert!(scalar(&loss.break_) < 0.01);
        assert!(scalar(&loss.restoration) > 4.0);
        assert_eq!(scalar(&loss.code), 0.0);
    }
}
