//! The fused kernel against the burn path (autodiff): logits, every gradient and Adam.

use burn::module::{Module, ParamId};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::model::decoder::{Decoder, DropoutMode, LatentCodes, Logits, SkipStyle, tensor_values};
use crate::model::loss::{
    FitLossWeights, SegmentLabels, fit_loss, scalar, training_loss, ttt_loss,
};

/// The configurations every comparison runs on: the `tiny` preset and a small random layout of
/// each skip style (one with the output LeakyReLU and a Fourier-encoded f, one without weight
/// norm and with a Fourier-encoded g).
fn configs() -> Vec<(&'static str, ShapeDecoderConfig)> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut random = |style: SkipStyle| {
        let latent = rng.random_range(3..9);
        let width = rng.random_range(latent + 8..latent + 24);
        let layers = rng.random_range(3..6);
        let skip = rng.random_range(1..layers);
        let complete = DecoderConfig::plain(latent, width, layers)
            .with_skip(skip, style)
            .with_dropout(0.2);
        let break_ = DecoderConfig::plain(rng.random_range(2..7), rng.random_range(8..20), 3)
            .with_dropout(0.15);
        (complete, break_)
    };
    let (mut complete, mut break_) = random(SkipStyle::Replace);
    break_.leaky_output = true;
    complete.fourier_octaves = 2;
    let replace = ShapeDecoderConfig {
        complete,
        break_: Some(break_),
    };
    let (mut complete, mut break_) = random(SkipStyle::Concat);
    break_.fourier_octaves = 3;
    complete.weight_norm = false;
    complete.leaky_output = true;
    let concat = ShapeDecoderConfig {
        complete,
        break_: Some(break_),
    };
    vec![
        ("tiny", ShapeDecoderConfig::tiny()),
        ("random-replace", replace),
        ("random-concat", concat),
    ]
}

/// A burn model on the autodiff device whose gains differ from the column norms (at
/// initialisation they are equal, which would hide errors in the gain gradient).
fn burn_model(config: &ShapeDecoderConfig, seed: u64) -> ShapeDecoder {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let plain = config.init(&device, &mut rng).unwrap();
    let mut tensors = plain.named_tensors();
    for tensor in &mut tensors {
        if tensor.name.ends_with(".gain") {
            for g in &mut tensor.values {
                *g *= rng.random_range(0.5..1.5);
            }
        }
        if tensor.name.ends_with(".bias") {
            for b in &mut tensor.values {
                *b += rng.random_range(-0.2..0.2);
            }
        }
    }
    ShapeDecoder::from_named_tensors(config, &tensors, None, &device.autodiff()).unwrap()
}

struct Inputs {
    shapes: usize,
    points: usize,
    xyz: Vec<f32>,
    zc: Vec<f32>,
    zb: Vec<f32>,
    labels: [Vec<f32>; 4],
}

fn inputs(config: &ShapeDecoderConfig, shapes: usize, points: usize, seed: u64) -> Inputs {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let xyz = (0..shapes * points * 3)
        .map(|_| rng.random_range(-0.55f32..0.55))
        .collect();
    let mut code = |dim: usize| -> Vec<f32> {
        (0..shapes * dim)
            .map(|_| rng.random_range(-0.6f32..0.6))
            .collect()
    };
    let zc = code(config.complete.latent_dim);
    let zb = code(config.break_latent_dim());
    let mut labels = || -> Vec<f32> {
        (0..shapes * points)
            .map(|_| f32::from(u8::from(rng.random_bool(0.5))))
            .collect()
    };
    let labels = [labels(), labels(), labels(), labels()];
    Inputs {
        shapes,
        points,
        xyz,
        zc,
        zb,
        labels,
    }
}

impl Inputs {
    fn batch(&self) -> Batch<'_> {
        Batch {
            shapes: self.shapes,
            points_per_shape: self.points,
            xyz: &self.xyz,
            complete_latents: &self.zc,
            break_latents: &self.zb,
        }
    }

    fn xyz_tensor(&self, device: &Device) -> Tensor<3> {
        Tensor::<3>::from_data(
            TensorData::new(self.xyz.clone(), [self.shapes, self.points, 3]),
            device,
        )
    }

    fn rows(&self, config: &ShapeDecoderConfig) -> Vec<Latents> {
        let (dc, db) = (config.complete.latent_dim, config.break_latent_dim());
        (0..self.shapes)
            .map(|s| Latents {
                complete: self.zc[s * dc..(s + 1) * dc].to_vec(),
                break_: self.zb[s * db..(s + 1) * db].to_vec(),
            })
            .collect()
    }

    fn label_tensor(&self, index: usize, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
        Tensor::<2>::from_data(
            TensorData::new(self.labels[index][..rows * cols].to_vec(), [rows, cols]),
            device,
        )
    }
}

/// Which loss a comparison runs.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Train,
    Ttt,
    Fit,
}

const CODE_WEIGHT: f32 = 0.3;
const ALPHA: f32 = 0.1;

fn fit_weights() -> FitLossWeights {
    // The reference ratios with the data term at full weight, so every term moves the codes.
    FitLossWeights {
        data: 1.0,
        non_empty: 0.05,
        closeness: 0.5,
        code: 0.01,
    }
}

fn objective(mode: Mode, inputs: &Inputs) -> Objective<'_> {
    let segment = inputs.points / 4;
    let q = inputs.shapes * segment;
    match mode {
        Mode::Train => Objective::Train {
            segment,
            complete: &inputs.labels[0][..q],
            fractured: &inputs.labels[1][..q],
            restoration: &inputs.labels[2][..q],
            break_: &inputs.labels[3][..q],
            code_weight: CODE_WEIGHT,
        },
        Mode::Ttt => Objective::Ttt {
            fractured: &inputs.labels[1],
            pseudo_restoration: &inputs.labels[2],
            alpha: ALPHA,
        },
        Mode::Fit => Objective::Fit {
            fractured: &inputs.labels[1],
            weights: fit_weights(),
        },
    }
}

/// The burn path's loss of `mode`.
fn burn_loss(
    mode: Mode,
    logits: &Logits,
    inputs: &Inputs,
    zc: Tensor<2>,
    zb: Tensor<2>,
    device: &Device,
) -> Tensor<1> {
    let (s, p) = (inputs.shapes, inputs.points);
    match mode {
        Mode::Train => {
            let q = p / 4;
            let labels = SegmentLabels {
                segment: q,
                complete: inputs.label_tensor(0, s, q, device),
                fractured: Some(inputs.label_tensor(1, s, q, device)),
                restoration: Some(inputs.label_tensor(2, s, q, device)),
                break_: Some(inputs.label_tensor(3, s, q, device)),
            };
            training_loss(logits, &labels, zc, Some(zb), CODE_WEIGHT).total
        }
        Mode::Ttt => {
            ttt_loss(
                logits,
                inputs.label_tensor(1, s, p, device),
                inputs.label_tensor(2, s, p, device),
                ALPHA,
            )
            .unwrap()
            .total
        }
        Mode::Fit => {
            fit_loss(
                logits,
                inputs.label_tensor(1, s, p, device),
                zc,
                Some(zb),
                &fit_weights(),
            )
            .total
        }
    }
}

fn layer_params(network: &Decoder) -> Vec<ParamId> {
    let mut ids = Vec::new();
    for layer in network
        .hidden
        .iter()
        .chain(std::iter::once(&network.output))
    {
        ids.push(layer.weight.id);
        if let Some(gain) = &layer.gain {
            ids.push(gain.id);
        }
        ids.push(layer.bias.id);
    }
    ids
}

/// Parameter ids with their ranks, in the order of `named_tensors`.
fn ordered_params(model: &ShapeDecoder) -> Vec<(ParamId, usize)> {
    let mut out = Vec::new();
    for network in std::iter::once(&model.complete).chain(model.break_.as_ref()) {
        let ids = layer_params(network);
        let mut index = 0;
        for layer in network
            .hidden
            .iter()
            .chain(std::iter::once(&network.output))
        {
            out.push((ids[index], 2));
            index += 1;
            if layer.gain.is_some() {
                out.push((ids[index], 1));
                index += 1;
            }
            out.push((ids[index], 1));
            index += 1;
        }
    }
    out
}

/// Flat gradient of every parameter in `named_tensors` order.
fn burn_param_grads(model: &ShapeDecoder, grads: &GradientsParams) -> Vec<f32> {
    let mut out = Vec::new();
    for (id, rank) in ordered_params(model) {
        let values = if rank == 2 {
            tensor_values(grads.get::<2>(id).expect("every weight has a gradient"))
        } else {
            tensor_values(grads.get::<1>(id).expect("every vector has a gradient"))
        };
        out.extend(values);
    }
    out
}

thread_local! {
    /// Largest absolute difference seen by `assert_close` on this thread since the last reset.
    static MAX_ABS_DIFF: std::cell::Cell<f32> = const { std::cell::Cell::new(0.0) };
}

/// Returns and resets the largest absolute difference seen on this thread.
fn take_max_abs_diff() -> f32 {
    MAX_ABS_DIFF.with(|m| m.replace(0.0))
}

/// Largest absolute difference and the largest reference magnitude.
fn compare(got: &[f32], expected: &[f32]) -> (f32, f32) {
    assert_eq!(got.len(), expected.len());
    let diff = got
        .iter()
        .zip(expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let scale = expected.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
    (diff, scale)
}

/// Asserts agreement to `relative` of the tensor's largest magnitude; returns the relative error
/// (and records the absolute one in `MAX_ABS_DIFF` for the printed summary).
fn assert_close(what: &str, got: &[f32], expected: &[f32], relative: f32) -> f32 {
    assert_close_above(what, got, expected, relative, 0.0)
}

/// [`assert_close`] with the magnitude taken as at least `floor`.
fn assert_close_above(what: &str, got: &[f32], expected: &[f32], relative: f32, floor: f32) -> f32 {
    let (diff, scale) = compare(got, expected);
    let scale = scale.max(floor);
    MAX_ABS_DIFF.with(|m| m.set(m.get().max(diff)));
    let error = diff / scale.max(1e-12);
    assert!(
        diff <= relative * scale.max(1e-12),
        "{what}: max abs diff {diff:e} at magnitude {scale:e} (relative {error:e})"
    );
    error
}

#[test]
fn logits_match_the_burn_path_with_and_without_dropout() {
    for (name, config) in configs() {
        let model = burn_model(&config, 3);
        let pair = FusedDecoderPair::from_decoder(&model).unwrap();
        let mut workspace = FusedWorkspace::new(2);
        let inputs = inputs(&config, 2, 40, 5);
        let device = Device::flex();
        let rows = inputs.rows(&config);
        let codes = LatentCodes::from_rows(&rows, None, &device);
        let (zc, zb) = codes.tensors();
        for dropout in [false, true] {
            let mut burn_rng = ChaCha8Rng::seed_from_u64(21);
            let mut fused_rng = ChaCha8Rng::seed_from_u64(21);
            let mut mode = if dropout {
                DropoutMode::On(&mut burn_rng)
            } else {
                DropoutMode::Off
            };
            let logits = model.valid().forward_with(
                zc.clone(),
                zb.clone(),
                inputs.xyz_tensor(&device),
                &mut mode,
            );
            let expected_c = tensor_values(logits.complete);
            let expected_b = tensor_values(logits.break_.unwrap());
            let (c, b) = pair
                .forward(
                    &mut workspace,
                    &inputs.batch(),
                    dropout.then_some(&mut fused_rng),
                )
                .unwrap();
            // A leaky output scales a negative logit by 0.01, so its rounding error is that of
            // the output layer's sum, whose terms are of order 1e-2 and more: logits are compared
            // at that magnitude at least (the order of the sum is the kernel's own).
            let ec = assert_close_above(&format!("{name} c"), c, &expected_c, 1e-5, 1e-2);
            let eb = assert_close_above(&format!("{name} b"), b, &expected_b, 1e-5, 1e-2);
            println!(
                "{name} dropout {dropout}: logits max abs diff {:e}, relative c {ec:e}, b {eb:e}",
                take_max_abs_diff()
            );
            // The generators advanced alike: the same number of masks was drawn.
            assert_eq!(burn_rng.random::<u64>(), fused_rng.random::<u64>());
        }
    }
}

#[test]
fn every_gradient_matches_burn_autodiff() {
    for (name, config) in configs() {
        for mode in [Mode::Train, Mode::Ttt, Mode::Fit] {
            for dropout in [false, true] {
                if mode == Mode::Fit && dropout {
                    continue;
                }
                let shapes = if mode == Mode::Train { 3 } else { 1 };
                let inputs = inputs(&config, shapes, 48, 7);
                let model = burn_model(&config, 9);
                let pair = FusedDecoderPair::from_decoder(&model).unwrap();
                let device = Device::flex().autodiff();
                let codes = LatentCodes::from_rows(&inputs.rows(&config), None, &device);
                let (zc, zb) = codes.tensors();
                let zb = zb.unwrap();
                let mut burn_rng = ChaCha8Rng::seed_from_u64(33);
                let mut fused_rng = ChaCha8Rng::seed_from_u64(33);
                let mut dropout_mode = if dropout {
                    DropoutMode::On(&mut burn_rng)
                } else {
                    DropoutMode::Off
                };
                let logits = model.forward_with(
                    zc.clone(),
                    Some(zb.clone()),
                    inputs.xyz_tensor(&device),
                    &mut dropout_mode,
                );
                let loss = burn_loss(mode, &logits, &inputs, zc, zb, &device);
                let expected_loss = scalar(&loss);
                let mut grads = loss.backward();
                let network_grads = GradientsParams::from_module(&mut grads, &model);
                let code_grads = GradientsParams::from_module(&mut grads, &codes);
                let expected_params = burn_param_grads(&model, &network_grads);
                let expected_zc = tensor_values(code_grads.get::<2>(codes.complete.id).unwrap());
                let expected_zb = tensor_values(
                    code_grads
                        .get::<2>(codes.break_.as_ref().unwrap().id)
                        .unwrap(),
                );

                let mut workspace = FusedWorkspace::new(2);
                let scope = if mode == Mode::Fit {
                    GradientScope::LatentsOnly
                } else {
                    GradientScope::All
                };
                let report = pair
                    .loss_and_gradients(
                        &mut workspace,
                        &inputs.batch(),
                        &objective(mode, &inputs),
                        scope,
                        dropout.then_some(&mut fused_rng),
                    )
                    .unwrap();
                let what = format!("{name} {mode:?} dropout {dropout}");
                assert!(
                    (report.total - expected_loss).abs() <= 1e-5 * expected_loss.abs().max(1.0),
                    "{what}: loss {} vs {expected_loss}",
                    report.total
                );
                let gradients = workspace.gradients();
                let mut worst = 0.0f32;
                if scope == GradientScope::All {
                    let mut offset = 0;
                    for tensor in pair.named_tensors() {
                        let len = tensor.values.len();
                        let error = assert_close(
                            &format!("{what} {}", tensor.name),
                            &gradients.params[offset..offset + len],
                            &expected_params[offset..offset + len],
                            1e-4,
                        );
                        worst = worst.max(error);
                        offset += len;
                    }
                } else {
                    assert!(gradients.params.iter().all(|g| *g == 0.0));
                }
                let ec = assert_close(
                    &format!("{what} z_C"),
                    &gradients.complete_latents,
                    &expected_zc,
                    1e-4,
                );
                let eb = assert_close(
                    &format!("{what} z_B"),
                    &gradients.break_latents,
                    &expected_zb,
                    1e-4,
                );
                println!(
                    "{what}: loss {} vs {expected_loss}; max abs diff of all gradients {:e}; \
                     worst relative diff of weight gradients {worst:e}, z_C {ec:e}, z_B {eb:e}",
                    report.total,
                    take_max_abs_diff()
                );
            }
        }
    }
}

#[test]
fn adam_steps_match_burn_adam() {
    let config = ShapeDecoderConfig::tiny();
    let mut model = burn_model(&config, 4);
    let mut pair = FusedDecoderPair::from_decoder(&model).unwrap();
    let mut optimizer = AdamConfig::new().with_epsilon(1e-8).init();
    let mut adam = Adam::new(1e-8);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let device = Device::flex().autodiff();
    for step in 0..3 {
        // The same gradient into both optimizers, so only the update rule is compared.
        let grads: Vec<f32> = (0..pair.parameter_count())
            .map(|_| rng.random_range(-1.0f32..1.0) * 10f32.powi(-(step % 3)))
            .collect();
        let mut params = GradientsParams::new();
        let mut offset = 0;
        for ((id, rank), tensor) in ordered_params(&model).into_iter().zip(pair.named_tensors()) {
            let values = grads[offset..offset + tensor.values.len()].to_vec();
            offset += tensor.values.len();
            if rank == 2 {
                let shape = [tensor.shape[0], tensor.shape[1]];
                params.register(
                    id,
                    Tensor::<2>::from_data(
                        TensorData::new(values, shape),
                        &device.clone().without_autodiff(),
                    ),
                );
            } else {
                let shape = [tensor.shape[0]];
                params.register(
                    id,
                    Tensor::<1>::from_data(
                        TensorData::new(values, shape),
                        &device.clone().without_autodiff(),
                    ),
                );
            }
        }
        let lr = 1e-3 * f64::from(step + 1);
        model = optimizer.step(lr, model, params);
        pair.adam_step(&mut adam, &grads, lr).unwrap();
        let expected: Vec<f32> = model
            .named_tensors()
            .into_iter()
            .flat_map(|t| t.values)
            .collect();
        let (diff, _) = compare(pair.params(), &expected);
        println!(
            "Adam step {}: max abs diff of the weights {diff:e}",
            step + 1
        );
        assert!(diff < 1e-6, "step {step}: {diff}");
    }
    assert!(pair.adam_step(&mut adam, &[0.0; 3], 1e-3).is_err());
}

#[test]
fn training_steps_follow_the_burn_training_step() {
    // Three full steps (forward with dropout, loss, backward, Adam) on both paths.
    let config = ShapeDecoderConfig::tiny();
    let mut model = burn_model(&config, 12);
    let mut pair = FusedDecoderPair::from_decoder(&model).unwrap();
    let inputs = inputs(&config, 2, 64, 13);
    let device = Device::flex().autodiff();
    let codes = LatentCodes::from_rows(&inputs.rows(&config), None, &device);
    let mut optimizer = AdamConfig::new().with_epsilon(1e-8).init();
    let mut adam = Adam::new(1e-8);
    let mut workspace = FusedWorkspace::new(2);
    let mut burn_rng = ChaCha8Rng::seed_from_u64(2);
    let mut fused_rng = ChaCha8Rng::seed_from_u64(2);
    for step in 0..3 {
        let (zc, zb) = codes.tensors();
        let zb = zb.unwrap();
        let logits = model.forward_train(
            zc.clone(),
            Some(zb.clone()),
            inputs.xyz_tensor(&device),
            &mut burn_rng,
        );
        let loss = burn_loss(Mode::Train, &logits, &inputs, zc, zb, &device);
        let expected = scalar(&loss);
        let mut grads = loss.backward();
        let network_grads = GradientsParams::from_module(&mut grads, &model);
        model = optimizer.step(1e-3, model, network_grads);
        let report = pair
            .train_step(
                &mut workspace,
                &inputs.batch(),
                &objective(Mode::Train, &inputs),
                Some(&mut fused_rng),
                &mut adam,
                1e-3,
            )
            .unwrap();
        println!("step {step}: loss {} vs burn {expected}", report.total);
        assert!((report.total - expected).abs() < 1e-4 * expected.abs().max(1.0));
    }
    let expected: Vec<f32> = model
        .named_tensors()
        .into_iter()
        .flat_map(|t| t.values)
        .collect();
    let (diff, _) = compare(pair.params(), &expected);
    // Adam moves every weight by about lr per step whatever the gradient's size, so weights whose
    // gradient is at rounding level may differ by up to 2·lr·steps; the bulk agrees far closer.
    let close = pair
        .params()
        .iter()
        .zip(&expected)
        .filter(|(a, b)| (*a - *b).abs() < 1e-5)
        .count();
    println!(
        "after 3 steps: max abs diff {diff:e}, {close} of {} within 1e-5",
        expected.len()
    );
    assert!(diff < 6e-3 + 1e-6);
    assert!(close as f64 >= 0.99 * expected.len() as f64);
}

#[test]
fn occupancy_and_written_back_models_match_the_burn_path() {
    let config = ShapeDecoderConfig::tiny();
    let model = burn_model(&config, 6).valid();
    let pair = FusedDecoderPair::from_decoder(&model).unwrap();
    let mut workspace = FusedWorkspace::new(1);
    let latents = Latents {
        complete: (0..8).map(|i| (i as f32 * 0.3).sin()).collect(),
        break_: (0..8).map(|i| (i as f32 * 0.7).cos()).collect(),
    };
    let points: Vec<Vec3> = (0..300)
        .map(|i| {
            Vec3::new(
                (i as f32 * 0.37).sin() * 0.5,
                (i as f32 * 0.11).cos() * 0.5,
                i as f32 / 600.0,
            )
        })
        .collect();
    for part in [
        Part::Complete,
        Part::Break,
        Part::Fractured,
        Part::Restoration,
    ] {
        let got = pair
            .occupancy(&mut workspace, &latents, &points, part)
            .unwrap();
        let expected = model.occupancy(&latents, &points, part).unwrap();
        assert_close(&format!("{part:?}"), &got, &expected, 1e-5);
    }
    let back = pair
        .to_decoder(&Device::flex(), Some(&model.param_ids()))
        .unwrap();
    assert_eq!(back.named_tensors(), model.named_tensors());
    assert_eq!(back.param_ids(), model.param_ids());
    assert_eq!(pair.parameter_count(), config.parameter_count());
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let config = ShapeDecoderConfig::tiny();
    let model = burn_model(&config, 1);
    let pair = FusedDecoderPair::from_decoder(&model).unwrap();
    // One block of the backward pass per shape, then blocks of three shapes each.
    for (shapes, points) in [(3, 700), (5, 300)] {
        let inputs = inputs(&config, shapes, points, 2);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut workspace = FusedWorkspace::new(threads);
                let mut rng = ChaCha8Rng::seed_from_u64(4);
                let report = pair
                    .loss_and_gradients(
                        &mut workspace,
                        &inputs.batch(),
                        &objective(Mode::Train, &inputs),
                        GradientScope::All,
                        Some(&mut rng),
                    )
                    .unwrap();
                (report, workspace.gradients().clone())
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }
}

#[test]
fn invalid_requests_are_refused() {
    let config = ShapeDecoderConfig::tiny();
    let model = burn_model(&config, 1);
    let pair = FusedDecoderPair::from_decoder(&model).unwrap();
    let inputs = inputs(&config, 1, 8, 2);
    let mut workspace = FusedWorkspace::new(1);
    let mut batch = inputs.batch();
    batch.points_per_shape = 9;
    assert!(matches!(
        pair.forward(&mut workspace, &batch, None),
        Err(FusedError::InvalidBatch(_))
    ));
    let mut bad = inputs.xyz.clone();
    bad[4] = f32::NAN;
    let batch = Batch {
        xyz: &bad,
        ..inputs.batch()
    };
    assert!(pair.forward(&mut workspace, &batch, None).is_err());
    let short = Objective::Ttt {
        fractured: &inputs.labels[0][..3],
        pseudo_restoration: &inputs.labels[1],
        alpha: 0.1,
    };
    assert!(
        pair.loss_and_gradients(
            &mut workspace,
            &inputs.batch(),
            &short,
            GradientScope::All,
            None
        )
        .is_err()
    );
    let odd = Objective::Train {
        segment: 3,
        complete: &inputs.labels[0][..3],
        fractured: &inputs.labels[1][..3],
        restoration: &inputs.labels[2][..3],
        break_: &inputs.labels[3][..3],
        code_weight: 0.0,
    };
    assert!(
        pair.loss_and_gradients(
            &mut workspace,
            &inputs.batch(),
            &odd,
            GradientScope::All,
            None
        )
        .is_err()
    );
    let baseline = ShapeDecoderConfig::tiny().without_break();
    let only_f = baseline
        .init(&Device::flex(), &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(
        FusedDecoderPair::from_decoder(&only_f).unwrap_err(),
        FusedError::NoBreakNetwork
    );
    let mut tensors = model.named_tensors();
    tensors[2].values[0] = f32::INFINITY;
    assert!(FusedDecoderPair::from_named_tensors(&config, &tensors).is_err());
}

/// Runs `work` on a rayon pool of one worker, then of two (the thread count handed to it).
fn on_one_and_two_threads(mut work: impl FnMut(usize) + Send) {
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| work(threads));
    }
}

/// User + system CPU seconds of this process so far (from /proc; 0 where it cannot be read), for
/// the measurements below.
fn process_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Where the time of a step goes at the shipped `cpu` layout: a bare GEMM of one hidden layer's
/// size against the fused forward and backward. A measurement, run by hand:
/// `cargo test --release --lib profile_a_step -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement, run by hand"]
fn profile_a_step() {
    const WIDTH: usize = 128;
    use std::time::Instant;
    let points = 16_384;
    let config = ShapeDecoderConfig::cpu();
    let pair = FusedDecoderPair::from_decoder(&burn_model(&config, 1)).unwrap();
    let inputs = inputs(&config, 1, points, 3);
    on_one_and_two_threads(|threads| {
        let a = vec![0.5f32; points * WIDTH];
        let w = vec![0.25f32; WIDTH * WIDTH];
        let mut out = vec![0.0f32; points * WIDTH];
        // Seconds of CPU time per call as well (the machine is shared, so wall time says
        // little about the kernel).
        let time = |f: &mut dyn FnMut()| {
            f();
            let start = Instant::now();
            let cpu = process_cpu_seconds();
            for _ in 0..5 {
                f();
            }
            let wall = start.elapsed().as_secs_f64() / 5.0;
            let cpu = (process_cpu_seconds() - cpu) / 5.0;
            println!("  wall {:.1} ms, cpu {:.1} ms", wall * 1e3, cpu * 1e3);
            cpu
        };
        let gemm = time(&mut || {
            super::matmul::matmul(
                super::matmul::MatMut::row_major(&mut out, points, WIDTH),
                super::matmul::MatRef::row_major(&a, points, WIDTH),
                super::matmul::MatRef::row_major(&w, WIDTH, WIDTH),
                false,
                threads,
            )
        });
        let mut workspace = FusedWorkspace::new(threads);
        let forward = time(&mut || {
            pair.forward(&mut workspace, &inputs.batch(), None).unwrap();
        });
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let forward_dropout = time(&mut || {
            pair.forward(&mut workspace, &inputs.batch(), Some(&mut rng))
                .unwrap();
        });
        let objective = objective(Mode::Ttt, &inputs);
        let step = time(&mut || {
            pair.loss_and_gradients(
                &mut workspace,
                &inputs.batch(),
                &objective,
                GradientScope::All,
                Some(&mut rng),
            )
            .unwrap();
        });
        let latents = time(&mut || {
            pair.loss_and_gradients(
                &mut workspace,
                &inputs.batch(),
                &objective,
                GradientScope::LatentsOnly,
                None,
            )
            .unwrap();
        });
        let layer_flops = 2.0 * points as f64 * (WIDTH * WIDTH) as f64;
        let macs = config.multiply_adds_per_point();
        println!(
            "threads {threads}: gemm {points}x{WIDTH}x{WIDTH} {:.1} ms ({:.1} GFLOP/s); forward {:.1} ms \
                 ({:.1} GFLOP/s), with dropout {:.1} ms; ttt loss+backward {:.1} ms ({:.1} GFLOP/s); latents only {:.1} ms",
            gemm * 1e3,
            layer_flops / gemm / 1e9,
            forward * 1e3,
            2.0 * macs as f64 * points as f64 / forward / 1e9,
            forward_dropout * 1e3,
            step * 1e3,
            6.0 * macs as f64 * points as f64 / step / 1e9,
            latents * 1e3
        );
    });
}

/// The occupancy path (`complete_and_break`: blocks of points through every layer) against the
/// whole-batch forward that training uses (one GEMM per layer over all points, every activation
/// kept), on the same 32,768 points at the shipped `cpu` preset, alternated round by round. CPU
/// seconds (user + system of the process) as well as wall time, because the machine is shared.
/// A measurement, run by hand: `cargo test --release --lib forward_blocks -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement, run by hand"]
fn forward_blocks_against_the_whole_batch_forward() {
    use std::time::Instant;
    let points = crate::model::decoder::OCCUPANCY_BATCH;
    let config = ShapeDecoderConfig::cpu();
    let pair = FusedDecoderPair::from_decoder(&burn_model(&config, 1)).unwrap();
    let inputs = inputs(&config, 1, points, 3);
    let latents = inputs.rows(&config).remove(0);
    let query: Vec<Vec3> = inputs
        .xyz
        .chunks_exact(3)
        .map(|p| Vec3::new(p[0], p[1], p[2]))
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    on_one_and_two_threads(|threads| {
        let mut workspace = FusedWorkspace::new(threads);
        let mut time = |f: &mut dyn FnMut(&mut FusedWorkspace)| {
            let (wall, cpu) = (Instant::now(), process_cpu_seconds());
            for _ in 0..4 {
                f(&mut workspace);
            }
            (
                wall.elapsed().as_secs_f64() / 4.0,
                (process_cpu_seconds() - cpu) / 4.0,
            )
        };
        let mut whole = |w: &mut FusedWorkspace| {
            pair.forward(w, &inputs.batch(), None).unwrap();
        };
        let mut blocks = |w: &mut FusedWorkspace| {
            pair.complete_and_break(w, &latents, &query).unwrap();
        };
        time(&mut whole);
        time(&mut blocks);
        let (mut whole_runs, mut block_runs) = (Vec::new(), Vec::new());
        for _ in 0..7 {
            whole_runs.push(time(&mut whole));
            block_runs.push(time(&mut blocks));
        }
        let wall = |runs: &[(f64, f64)]| median(runs.iter().map(|r| r.0).collect());
        let cpu = |runs: &[(f64, f64)]| median(runs.iter().map(|r| r.1).collect());
        println!(
            "threads {threads}, {points} points: whole-batch forward {:.1} ms wall / {:.1} ms cpu \
                 ({:.0} pts/s), blocks {:.1} ms wall / {:.1} ms cpu ({:.0} pts/s); blocks faster by \
                 {:.2}x wall, {:.2}x cpu",
            wall(&whole_runs) * 1e3,
            cpu(&whole_runs) * 1e3,
            points as f64 / wall(&whole_runs),
            wall(&block_runs) * 1e3,
            cpu(&block_runs) * 1e3,
            points as f64 / wall(&block_runs),
            wall(&whole_runs) / wall(&block_runs),
            cpu(&whole_runs) / cpu(&block_runs),
        );
    });
}

#[test]
fn a_partly_opened_encoding_is_its_first_layer_rows_scaled() {
    // Without weight norm, feeding octave k's features at weight w_k is the same network as
    // scaling the first layer's rows of octave k by w_k: the logits agree, and the gradient of
    // each such row is w_k times the scaled network's (zero for a closed octave).
    let mut complete = DecoderConfig::plain(6, 20, 3).with_fourier_octaves(3);
    complete.weight_norm = false;
    let config = ShapeDecoderConfig {
        complete,
        break_: Some(DecoderConfig::plain(4, 12, 3)),
    };
    let model = burn_model(&config, 5);
    let mut opened = FusedDecoderPair::from_decoder(&model).unwrap();
    let full = opened.clone();
    opened.set_fourier_progress(0.5);
    let weights = fourier_octave_weights(3, 0.5);
    assert_eq!(weights, vec![1.0, 0.5, 0.0]);
    let layer = opened.plans[0].hidden[0].clone();
    let mut scaled = full.clone();
    scaled.update_params(|params| {
        for row in 0..18 {
            let at = layer.weight + row * layer.outputs;
            for value in &mut params[at..at + layer.outputs] {
                *value *= weights[row / 6];
            }
        }
    });
    let inputs = inputs(&config, 2, 40, 3);
    let objective = objective(Mode::Train, &inputs);
    let run = |pair: &FusedDecoderPair| {
        let mut workspace = FusedWorkspace::new(1);
        let report = pair
            .loss_and_gradients(
                &mut workspace,
                &inputs.batch(),
                &objective,
                GradientScope::All,
                None,
            )
            .unwrap();
        let (c, b) = workspace.logits();
        let logits = [c, b].concat();
        (report.total, logits, workspace.gradients().params.clone())
    };
    let (loss, logits, grads) = run(&opened);
    let (scaled_loss, scaled_logits, scaled_grads) = run(&scaled);
    assert!((loss - scaled_loss).abs() <= 1e-5 * loss.abs().max(1.0));
    assert_close("logits", &logits, &scaled_logits, 1e-5);
    let mut expected = scaled_grads.clone();
    for row in 0..18 {
        let at = layer.weight + row * layer.outputs;
        for value in &mut expected[at..at + layer.outputs] {
            *value *= weights[row / 6];
        }
    }
    assert_close("gradients", &grads, &expected, 1e-4);
    // Opened all the way, the pair is the model again, bit for bit.
    let (_, full_logits, full_grads) = run(&full);
    opened.set_fourier_progress(1.0);
    let (_, reopened_logits, reopened_grads) = run(&opened);
    assert_eq!((full_logits, full_grads), (reopened_logits, reopened_grads));
    // A closed encoding differs from the open one.
    opened.set_fourier_progress(0.0);
    assert_ne!(run(&opened).1, run(&full).1);
}
