//! Decoder throughput: points per second of the four decoder workloads, on the burn path, on the
//! fused kernel ([`shapemend::model::fused`]) and, when a Python with torch is installed, on the
//! PyTorch CPU reference `shared/bench/torch_decoder_step.py`, measured in one run.
//!
//! The four modes are those of the reference script: `train` (forward with dropout, the training
//! loss, backward into every weight and both codes, Adam on both), `ttt` (the same with the
//! test-time-training loss), `infer` (dropout off, the latent-fit loss, gradients of the codes
//! only, Adam on the codes) and `forward` (logits and σ(c)·σ(b), no gradients). The measured
//! paths are interleaved: every round runs each mode on each path once, so load from other
//! processes on a shared machine falls on all of them alike; the figures are medians over the
//! rounds of per-round median step times.
//!
//! The script's network is f with a concatenating skip and g without one, every hidden layer as
//! wide as the last. For another layout the script is run with its network line rewritten to the
//! configuration's depth, skip layer and dropout (the skip stays a concatenation, so for a
//! `Replace` skip torch computes slightly more; `torch_macs_per_point` against `macs_per_point`
//! says how much). Both latent codes are concatenated to every point in the script, while the
//! crate's networks compute their latent part once per shape: that is part of what is compared.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::BenchError;
use super::peak::fma_peak;
use shapemend::model::decoder::{
    DecoderConfig, Latents, Part, ShapeDecoder, ShapeDecoderConfig, SkipStyle,
};
use shapemend::model::engine::{Engine, Rates};
use shapemend::model::fused::{FusedError, GradientScope, Kernel, Objective};
use shapemend::model::loss::{CODE_REGULARISER, FitLossWeights};
use shapemend::restore::fit::FitConfig;
use shapemend::restore::ttt::TttConfig;
use shapemend::train::TrainRecipe;

/// The network line of the reference script, rewritten for other layouts.
const TORCH_NETWORK_LINE: &str = "f, g = Net(zc, width, 8, 4), Net(zb, width, 5, None)";

/// One of the four workloads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BenchMode {
    /// Training step: weights and codes.
    Train,
    /// Test-time-training step: weights and codes of one shape.
    Ttt,
    /// Latent-fit step: codes only, dropout off.
    Infer,
    /// Forward evaluation without gradients.
    Forward,
}

impl BenchMode {
    /// All modes in report order.
    pub const ALL: [BenchMode; 4] = [Self::Train, Self::Ttt, Self::Infer, Self::Forward];

    /// The mode's name on the reference script's command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Ttt => "ttt",
            Self::Infer => "infer",
            Self::Forward => "forward",
        }
    }
}

/// Where the PyTorch reference runs: a Python with torch and the script.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TorchRunner {
    /// The Python interpreter.
    pub python: PathBuf,
    /// `torch_decoder_step.py`.
    pub script: PathBuf,
}

/// The reference script in the shared folder beside the repository.
pub fn default_torch_script() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/bench/torch_decoder_step.py"
    ))
}

impl TorchRunner {
    /// The first Python that imports torch among `$SHAPEMEND_TORCH_PYTHON`, the repository's
    /// `.venv-torch` and `.venv-bench`, and `python3` on the path; `None` when there is none or
    /// the script is missing (the benchmark then reports no torch figures).
    pub fn detect(script: &Path) -> Option<Self> {
        if !script.is_file() {
            return None;
        }
        let root = env!("CARGO_MANIFEST_DIR");
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(python) = std::env::var_os("SHAPEMEND_TORCH_PYTHON") {
            candidates.push(python.into());
        }
        candidates.push(PathBuf::from(format!("{root}/.venv-torch/bin/python")));
        candidates.push(PathBuf::from(format!("{root}/.venv-bench/bin/python")));
        candidates.push(PathBuf::from("python3"));
        candidates.into_iter().find_map(|python| {
            let ok = Command::new(&python)
                .args(["-c", "import torch"])
                .output()
                .is_ok_and(|out| out.status.success());
            ok.then(|| Self {
                python,
                script: script.to_path_buf(),
            })
        })
    }
}

/// One run of the PyTorch reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TorchStep {
    /// The script's `peer` (torch and its version).
    pub peer: String,
    /// Median seconds per step over the script's timed steps.
    pub median_s: f64,
    /// Points per second at that median.
    pub points_per_s: f64,
    /// Threads torch used.
    pub threads: usize,
}

/// The script's network line for `config`: same width, depths, skip layer and dropout.
fn torch_network_line(config: &ShapeDecoderConfig) -> Result<String, BenchError> {
    let break_ = config
        .break_
        .as_ref()
        .ok_or_else(|| BenchError::Torch("the reference has a break network".into()))?;
    if config.is_fourier_encoded() {
        return Err(BenchError::Torch(
            "the reference reads the raw point, not a Fourier encoding".into(),
        ));
    }
    if break_.width != config.complete.width {
        return Err(BenchError::Torch(
            "the reference uses one width for f and g".into(),
        ));
    }
    let skip = |c: &DecoderConfig| c.skip_layer.map_or("None".to_string(), |s| s.to_string());
    Ok(format!(
        "f, g = Net(zc, width, {}, {}, {}), Net(zb, width, {}, {}, {})",
        config.complete.hidden_layers,
        skip(&config.complete),
        config.complete.dropout,
        break_.hidden_layers,
        skip(break_),
        break_.dropout
    ))
}

/// Runs the reference script for `mode` at `config`'s sizes (its network line rewritten to the
/// configuration's layout) with `points` points, `steps` timed steps and `threads` threads.
pub fn torch_decoder_step(
    runner: &TorchRunner,
    mode: BenchMode,
    config: &ShapeDecoderConfig,
    points: usize,
    steps: usize,
    threads: usize,
) -> Result<TorchStep, BenchError> {
    let network_line = torch_network_line(config)?;
    let source = std::fs::read_to_string(&runner.script)
        .map_err(|e| BenchError::Torch(format!("{}: {e}", runner.script.display())))?;
    if !source.contains(TORCH_NETWORK_LINE) {
        return Err(BenchError::Torch(
            "the script's network line changed; cannot set the layout".into(),
        ));
    }
    let source = source.replace(TORCH_NETWORK_LINE, &network_line);
    let args = [
        mode.name().to_string(),
        config.complete.width.to_string(),
        config.complete.latent_dim.to_string(),
        config.break_latent_dim().to_string(),
        points.to_string(),
        steps.to_string(),
        threads.to_string(),
    ];
    let output = Command::new(&runner.python)
        .arg("-c")
        .arg(&source)
        .args(&args)
        .env("OMP_NUM_THREADS", threads.to_string())
        .output()
        .map_err(|e| BenchError::Torch(format!("{}: {e}", runner.python.display())))?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let tail: String = stderr.lines().rev().take(3).collect::<Vec<_>>().join(" | ");
        return Err(BenchError::Torch(format!("exit {}: {tail}", output.status)));
    }
    parse_torch_result(&stdout)
}

/// Reads the script's `RESULT key=value ...` line.
fn parse_torch_result(stdout: &str) -> Result<TorchStep, BenchError> {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("RESULT "))
        .ok_or_else(|| BenchError::Torch("no RESULT line in the output".into()))?;
    let value = |key: &str| {
        line.split_whitespace()
            .find_map(|field| field.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
            .ok_or_else(|| BenchError::Torch(format!("RESULT line without {key}")))
    };
    let number = |key: &str| -> Result<f64, BenchError> {
        value(key)?
            .parse::<f64>()
            .map_err(|e| BenchError::Torch(format!("{key}: {e}")))
    };
    Ok(TorchStep {
        peer: value("peer")?.to_string(),
        median_s: number("median_s")?,
        points_per_s: number("points_per_s")?,
        threads: number("threads")? as usize,
    })
}

/// Settings of a decoder benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderBenchOptions {
    /// Points per step (rounded down to a multiple of 4 for the training segments).
    pub points: usize,
    /// Timed steps per mode, path and round.
    pub steps: usize,
    /// Untimed steps before them (allocation, caches, thread start-up).
    pub warmup: usize,
    /// Interleaved rounds; figures are medians over them.
    pub rounds: usize,
    /// Threads of every path.
    pub threads: usize,
    /// Measure the burn path too.
    pub burn: bool,
    /// Run the PyTorch reference (`None`: no torch figures).
    pub torch: Option<TorchRunner>,
    /// Seed of the weights, points and dropout masks.
    pub seed: u64,
    /// Measure the machine's FMA peak ([`super::peak`]) on the same threads, for each mode's
    /// share of it.
    pub peak: bool,
}

impl Default for DecoderBenchOptions {
    /// 16384 points (one TTT step of the reference), 5 timed steps after 1 warm-up, 3 rounds, 2
    /// threads, burn on, torch if one is found, the FMA peak measured.
    fn default() -> Self {
        Self {
            points: 16_384,
            steps: 5,
            warmup: 1,
            rounds: 3,
            threads: 2,
            burn: true,
            torch: TorchRunner::detect(&default_torch_script()),
            seed: 0,
            peak: true,
        }
    }
}

/// Medians of one path's four modes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ModeFigures {
    /// Training step.
    pub train_points_per_s: f64,
    /// Test-time-training step.
    pub ttt_points_per_s: f64,
    /// Latent-fit step.
    pub infer_points_per_s: f64,
    /// Forward evaluation.
    pub forward_points_per_s: f64,
}

impl ModeFigures {
    fn set(&mut self, mode: BenchMode, value: f64) {
        match mode {
            BenchMode::Train => self.train_points_per_s = value,
            BenchMode::Ttt => self.ttt_points_per_s = value,
            BenchMode::Infer => self.infer_points_per_s = value,
            BenchMode::Forward => self.forward_points_per_s = value,
        }
    }

    fn get(&self, mode: BenchMode) -> f64 {
        match mode {
            BenchMode::Train => self.train_points_per_s,
            BenchMode::Ttt => self.ttt_points_per_s,
            BenchMode::Infer => self.infer_points_per_s,
            BenchMode::Forward => self.forward_points_per_s,
        }
    }

    fn ratio(&self, other: &ModeFigures) -> ModeFigures {
        let mut out = ModeFigures::default();
        for mode in BenchMode::ALL {
            out.set(mode, self.get(mode) / other.get(mode));
        }
        out
    }
}

/// The result of [`bench_decoder`]; the top-level `*_points_per_s` are the fused kernel's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecoderBench {
    /// Hidden width of f (and of g).
    pub width: usize,
    /// Hidden layers of f.
    pub depth: usize,
    /// Hidden layers of g.
    pub break_depth: usize,
    /// Width of g.
    pub break_width: usize,
    /// Latent size of f.
    pub zc: usize,
    /// Latent size of g.
    pub zb: usize,
    /// f's skip layer and style, e.g. `replace@3`.
    pub skip: String,
    /// Points per step.
    pub points: usize,
    /// Threads of every path.
    pub threads: usize,
    /// The measured engine of the top-level figures.
    pub backend: String,
    /// Fused kernel: training step.
    pub train_points_per_s: f64,
    /// Fused kernel: test-time-training step.
    pub ttt_points_per_s: f64,
    /// Fused kernel: latent-fit step.
    pub infer_points_per_s: f64,
    /// Fused kernel: forward evaluation.
    pub forward_points_per_s: f64,
    /// The burn path (flex backend), when measured.
    pub burn: Option<ModeFigures>,
    /// Fused over burn.
    pub speedup_vs_burn: Option<ModeFigures>,
    /// The PyTorch reference, when torch ran.
    pub torch: Option<ModeFigures>,
    /// Fused over torch: the targets are ≥ 1.0 for train and ttt, ≥ 1.2 for forward.
    pub ratio_vs_torch: Option<ModeFigures>,
    /// torch's name and version.
    pub torch_peer: Option<String>,
    /// Why torch figures are missing, when they are.
    pub torch_note: Option<String>,
    /// Fused kernel: points per CPU-second (all threads' CPU time, so spinning counts), which a
    /// busy shared machine disturbs less than wall time.
    pub fused_per_cpu_s: Option<ModeFigures>,
    /// The burn path: points per CPU-second.
    pub burn_per_cpu_s: Option<ModeFigures>,
    /// Multiply-adds per point of one forward pass of both networks as the crate computes them
    /// (latent part once per shape, so not counted).
    pub macs_per_point: usize,
    /// The same for the reference's layout (latents concatenated to every point, full-width
    /// layer before the skip).
    pub torch_macs_per_point: usize,
    /// Rounds, and timed steps per round.
    pub rounds: usize,
    /// Timed steps per mode, path and round.
    pub steps: usize,
    /// Per-round fused figures, in round order (for the spread).
    pub fused_rounds: Vec<ModeFigures>,
    /// Per-round torch figures.
    pub torch_rounds: Vec<ModeFigures>,
    /// The machine's fp32 FMA peak on the benchmark's threads, GFLOP/s (when measured).
    pub peak_gflops: Option<f64>,
    /// The instruction set the peak was measured with (`avx512f`, `avx2+fma`, `portable`).
    pub peak_isa: Option<String>,
    /// Fused kernel, training step: GFLOP/s of the dense work ([`flops_per_mac`]).
    pub train_gflops: f64,
    /// Fused kernel, test-time-training step: GFLOP/s.
    pub ttt_gflops: f64,
    /// Fused kernel, latent-fit step: GFLOP/s.
    pub infer_gflops: f64,
    /// Fused kernel, forward evaluation: GFLOP/s.
    pub forward_gflops: f64,
}

/// Floating-point operations per multiply-add of one forward pass that `mode` must do: the
/// forward pass itself (2: a multiply and an add), the gradients of the activations (2 more: the
/// latent fit stops there) and the gradients of the weights (2 more: training and test-time
/// training). Activations, losses and optimiser steps are not counted: the figures are a lower
/// bound of the work, as the peak is an upper bound of the machine.
pub fn flops_per_mac(mode: BenchMode) -> usize {
    match mode {
        BenchMode::Train | BenchMode::Ttt => 6,
        BenchMode::Infer => 4,
        BenchMode::Forward => 2,
    }
}

/// GFLOP/s of `mode` at `points_per_s` for a network of `macs` multiply-adds per point.
fn gflops(mode: BenchMode, points_per_s: f64, macs: usize) -> f64 {
    points_per_s * (macs * flops_per_mac(mode)) as f64 / 1e9
}

impl DecoderBench {
    /// The fused kernel's GFLOP/s in `mode`.
    pub fn mode_gflops(&self, mode: BenchMode) -> f64 {
        match mode {
            BenchMode::Train => self.train_gflops,
            BenchMode::Ttt => self.ttt_gflops,
            BenchMode::Infer => self.infer_gflops,
            BenchMode::Forward => self.forward_gflops,
        }
    }

    /// The fused kernel's share of the measured peak in `mode` (0.5: half the machine).
    pub fn share_of_peak(&self, mode: BenchMode) -> Option<f64> {
        self.peak_gflops
            .filter(|p| *p > 0.0)
            .map(|p| self.mode_gflops(mode) / p)
    }
}

/// Multiply-adds per point of one forward pass, as the crate computes it
/// ([`ShapeDecoderConfig::multiply_adds_per_point`]) and as the reference script does (every
/// layer on the whole input, per point).
fn macs_per_point(config: &ShapeDecoderConfig) -> (usize, usize) {
    let mut torch = 0;
    for network in std::iter::once(&config.complete).chain(config.break_.as_ref()) {
        let input = network.latent_dim + 3;
        let w = network.width;
        for index in 0..network.hidden_layers {
            let inputs = if index == 0 {
                input
            } else if network.skip_layer == Some(index) {
                w + input
            } else {
                w
            };
            torch += inputs * w;
        }
        torch += w;
    }
    (config.multiply_adds_per_point(), torch)
}

/// Synthetic data of the reference script: points uniform in [−0.5, 0.5]³, C a ball of radius
/// 0.4, B the half space x < 0.1.
struct Workload {
    points: usize,
    xyz: Vec<f32>,
    /// The same points as vectors, for the occupancy of the forward mode.
    points_xyz: Vec<glam::Vec3>,
    /// C, F, R, B labels per point.
    labels: [Vec<f32>; 4],
    zc: Vec<f32>,
    zb: Vec<f32>,
}

impl Workload {
    fn new(config: &ShapeDecoderConfig, points: usize, rng: &mut ChaCha8Rng) -> Self {
        let xyz: Vec<f32> = (0..points * 3).map(|_| rng.random::<f32>() - 0.5).collect();
        let mut labels: [Vec<f32>; 4] = Default::default();
        for p in xyz.chunks_exact(3) {
            let c = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] < 0.16;
            let b = p[0] < 0.1;
            for (labels, inside) in labels.iter_mut().zip([c, c && b, c && !b, b]) {
                labels.push(f32::from(u8::from(inside)));
            }
        }
        let mut code = |dim: usize| -> Vec<f32> {
            (0..dim)
                .map(|_| (rng.random::<f32>() - 0.5) * 0.02)
                .collect()
        };
        let zc = code(config.complete.latent_dim);
        let zb = code(config.break_latent_dim());
        Self {
            points,
            points_xyz: xyz
                .chunks_exact(3)
                .map(|p| glam::Vec3::new(p[0], p[1], p[2]))
                .collect(),
            xyz,
            labels,
            zc,
            zb,
        }
    }

    /// The training labels: segment k of the points carries target k's labels.
    fn segment_labels(&self) -> [Vec<f32>; 4] {
        let q = self.points / 4;
        [0, 1, 2, 3].map(|k| self.labels[k][k * q..(k + 1) * q].to_vec())
    }
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// CPU seconds (user + system, all threads) this process has used, from `/proc/self/stat`;
/// `None` where that file is missing. The kernel reports them in USER_HZ ticks, 100 a second on
/// every Linux ABI.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name may hold spaces; the fields after it are space-separated.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks = |index: usize| fields.get(index)?.parse::<f64>().ok();
    Some((ticks(11)? + ticks(12)?) / 100.0)
}

/// Median wall seconds of a step and CPU seconds per step (over all timed steps).
struct StepTimes {
    wall: f64,
    cpu: Option<f64>,
}

/// Times `steps` calls of `step` after `warmup` untimed ones.
fn time_steps(
    warmup: usize,
    steps: usize,
    mut step: impl FnMut() -> Result<(), BenchError>,
) -> Result<StepTimes, BenchError> {
    for _ in 0..warmup {
        step()?;
    }
    let mut times = Vec::with_capacity(steps);
    let cpu_start = process_cpu_seconds();
    for _ in 0..steps {
        let start = Instant::now();
        step()?;
        times.push(start.elapsed().as_secs_f64());
    }
    let cpu = match (cpu_start, process_cpu_seconds()) {
        (Some(start), Some(end)) if end > start => Some((end - start) / steps as f64),
        _ => None,
    };
    Ok(StepTimes {
        wall: median(&mut times),
        cpu,
    })
}

/// One mode's engine across its steps: the product's own step ([`Engine::step`]) on the kernel
/// being timed, with the product's learning rates for the mode.
struct EngineRun {
    engine: Engine,
    rng: ChaCha8Rng,
}

impl EngineRun {
    fn new(
        model: &ShapeDecoder,
        workload: &Workload,
        mode: BenchMode,
        kernel: Kernel,
        seed: u64,
    ) -> Result<Self, BenchError> {
        let scope = match mode {
            BenchMode::Train | BenchMode::Ttt => GradientScope::All,
            BenchMode::Infer | BenchMode::Forward => GradientScope::LatentsOnly,
        };
        let codes = [Latents {
            complete: workload.zc.clone(),
            break_: workload.zb.clone(),
        }];
        Ok(Self {
            engine: Engine::new(model, &codes, kernel, scope)?,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    fn step(
        &mut self,
        mode: BenchMode,
        workload: &Workload,
        segments: &[Vec<f32>; 4],
    ) -> Result<(), BenchError> {
        let (objective, rates) = match mode {
            BenchMode::Train => (
                Objective::Train {
                    segment: workload.points / 4,
                    complete: &segments[0],
                    fractured: &segments[1],
                    restoration: &segments[2],
                    break_: &segments[3],
                    code_weight: CODE_REGULARISER,
                },
                Rates {
                    network: TrainRecipe::SHIPPED.network_lr,
                    code: TrainRecipe::SHIPPED.code_lr,
                },
            ),
            BenchMode::Ttt => {
                let lr = TttConfig::default().peak_lr;
                (
                    Objective::Ttt {
                        fractured: &workload.labels[1],
                        pseudo_restoration: &workload.labels[2],
                        alpha: TttConfig::default().alpha,
                    },
                    Rates {
                        network: lr,
                        code: lr,
                    },
                )
            }
            BenchMode::Infer => (
                Objective::Fit {
                    fractured: &workload.labels[1],
                    weights: FitLossWeights::default(),
                },
                Rates {
                    network: 0.0,
                    code: FitConfig::default().learning_rate,
                },
            ),
            BenchMode::Forward => {
                let occupancy = self
                    .engine
                    .occupancy(0, &workload.points_xyz, Part::Fractured)?;
                std::hint::black_box(occupancy.iter().sum::<f32>() / occupancy.len() as f32);
                return Ok(());
            }
        };
        let report =
            self.engine
                .step(&[0], &workload.xyz, &objective, rates, Some(&mut self.rng))?;
        std::hint::black_box(report.total);
        Ok(())
    }
}

/// Measures points per second of the four modes for `config` at `options.points` points, on
/// the fused kernel, on the burn path (`options.burn`) and on the PyTorch reference
/// (`options.torch`), interleaved round by round.
pub fn bench_decoder(
    config: &ShapeDecoderConfig,
    options: &DecoderBenchOptions,
) -> Result<DecoderBench, BenchError> {
    config.validate()?;
    let break_ = config.break_.as_ref().ok_or(FusedError::NoBreakNetwork)?;
    let points = options.points / 4 * 4;
    if points == 0 || options.steps == 0 || options.rounds == 0 || options.threads == 0 {
        return Err(BenchError::InvalidOptions(
            "points ≥ 4, steps, rounds and threads ≥ 1 are needed".into(),
        ));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| BenchError::ThreadPool(e.to_string()))?;
    let peak = if options.peak {
        Some(fma_peak(
            options.threads,
            std::time::Duration::from_millis(300),
            3,
        )?)
    } else {
        None
    };
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let device = Device::flex();
    let model = config.init(&device, &mut rng)?;
    let workload = Workload::new(config, points, &mut rng);
    let segments = workload.segment_labels();

    let mut fused_rounds = Vec::with_capacity(options.rounds);
    let mut burn_rounds = Vec::with_capacity(options.rounds);
    let mut fused_cpu_rounds = Vec::with_capacity(options.rounds);
    let mut burn_cpu_rounds = Vec::with_capacity(options.rounds);
    let mut torch_rounds = Vec::with_capacity(options.rounds);
    let mut torch_peer = None;
    let mut torch_note = match &options.torch {
        None => Some("no Python with torch found".to_string()),
        Some(_) => None,
    };
    for round in 0..options.rounds {
        let mut fused = ModeFigures::default();
        let mut burn = ModeFigures::default();
        let mut fused_cpu = ModeFigures::default();
        let mut burn_cpu = ModeFigures::default();
        let mut torch = ModeFigures::default();
        let mut torch_ok = torch_note.is_none();
        for mode in BenchMode::ALL {
            let seed = options.seed ^ ((round as u64) << 8) ^ (mode as u64);
            let times = pool.install(|| {
                let mut run = EngineRun::new(&model, &workload, mode, Kernel::Fused, seed)?;
                time_steps(options.warmup, options.steps, || {
                    run.step(mode, &workload, &segments)
                })
            })?;
            fused.set(mode, points as f64 / times.wall);
            fused_cpu.set(mode, times.cpu.map_or(f64::NAN, |cpu| points as f64 / cpu));
            if options.burn {
                let times = pool.install(|| {
                    let mut run = EngineRun::new(&model, &workload, mode, Kernel::Burn, seed)?;
                    time_steps(options.warmup, options.steps, || {
                        run.step(mode, &workload, &segments)
                    })
                })?;
                burn.set(mode, points as f64 / times.wall);
                burn_cpu.set(mode, times.cpu.map_or(f64::NAN, |cpu| points as f64 / cpu));
            }
            if let (true, Some(runner)) = (torch_ok, &options.torch) {
                match torch_decoder_step(
                    runner,
                    mode,
                    config,
                    points,
                    options.steps,
                    options.threads,
                ) {
                    Ok(step) => {
                        torch.set(mode, step.points_per_s);
                        torch_peer = Some(step.peer);
                    }
                    Err(e) => {
                        torch_note = Some(e.to_string());
                        torch_ok = false;
                    }
                }
            }
        }
        fused_rounds.push(fused);
        fused_cpu_rounds.push(fused_cpu);
        if options.burn {
            burn_rounds.push(burn);
            burn_cpu_rounds.push(burn_cpu);
        }
        if torch_ok {
            torch_rounds.push(torch);
        }
    }
    let medians = |rounds: &[ModeFigures]| -> Option<ModeFigures> {
        if rounds.is_empty() {
            return None;
        }
        let mut out = ModeFigures::default();
        for mode in BenchMode::ALL {
            let mut values: Vec<f64> = rounds.iter().map(|r| r.get(mode)).collect();
            out.set(mode, median(&mut values));
        }
        Some(out)
    };
    let fused = medians(&fused_rounds).unwrap_or_default();
    let burn = medians(&burn_rounds);
    let fused_per_cpu_s = medians(&fused_cpu_rounds).filter(|f| f.train_points_per_s.is_finite());
    let burn_per_cpu_s = medians(&burn_cpu_rounds).filter(|f| f.train_points_per_s.is_finite());
    let torch = if torch_note.is_none() {
        medians(&torch_rounds)
    } else {
        torch_rounds.clear();
        None
    };
    let (macs, torch_macs) = macs_per_point(config);
    let skip = match config.complete.skip_layer {
        None => "none".to_string(),
        Some(layer) => match config.complete.skip_style {
            SkipStyle::Concat => format!("concat@{layer}"),
            SkipStyle::Replace => format!("replace@{layer}"),
        },
    };
    Ok(DecoderBench {
        width: config.complete.width,
        depth: config.complete.hidden_layers,
        break_depth: break_.hidden_layers,
        break_width: break_.width,
        zc: config.complete.latent_dim,
        zb: break_.latent_dim,
        skip,
        points,
        threads: options.threads,
        backend: "fused (gemm 0.19, f32, runtime CPU dispatch)".to_string(),
        train_points_per_s: fused.train_points_per_s,
        ttt_points_per_s: fused.ttt_points_per_s,
        infer_points_per_s: fused.infer_points_per_s,
        forward_points_per_s: fused.forward_points_per_s,
        speedup_vs_burn: burn.map(|b| fused.ratio(&b)),
        burn,
        ratio_vs_torch: torch.map(|t| fused.ratio(&t)),
        torch,
        torch_peer,
        torch_note,
        fused_per_cpu_s,
        burn_per_cpu_s,
        macs_per_point: macs,
        torch_macs_per_point: torch_macs,
        rounds: options.rounds,
        steps: options.steps,
        fused_rounds,
        torch_rounds,
        peak_gflops: peak.as_ref().map(|p| p.gflops),
        peak_isa: peak.map(|p| p.isa),
        train_gflops: gflops(BenchMode::Train, fused.train_points_per_s, macs),
        ttt_gflops: gflops(BenchMode::Ttt, fused.ttt_points_per_s, macs),
        infer_gflops: gflops(BenchMode::Infer, fused.infer_points_per_s, macs),
        forward_gflops: gflops(BenchMode::Forward, fused.forward_points_per_s, macs),
    })
}

/// Multiply-adds per point of `config` (crate, reference) for the kernel's profiling test.
/// Header of [`markdown_rows`]'s table.
pub const MARKDOWN_HEADER: &str = "| preset | mode | fused pts/s | fused GFLOP/s | share of peak | burn pts/s | torch pts/s | fused/burn | fused/torch |\n\
     |---|---|---:|---:|---:|---:|---:|---:|---:|\n";

/// One Markdown row per mode of `bench` (measured at preset `preset`), for [`MARKDOWN_HEADER`].
pub fn markdown_rows(bench: &DecoderBench, preset: &str) -> String {
    let fused = ModeFigures {
        train_points_per_s: bench.train_points_per_s,
        ttt_points_per_s: bench.ttt_points_per_s,
        infer_points_per_s: bench.infer_points_per_s,
        forward_points_per_s: bench.forward_points_per_s,
    };
    let cell = |figures: Option<&ModeFigures>, mode, digits: usize| {
        figures.map_or("–".to_string(), |f: &ModeFigures| {
            format!("{:.*}", digits, f.get(mode))
        })
    };
    let mut out = String::new();
    for mode in BenchMode::ALL {
        let share = bench
            .share_of_peak(mode)
            .map_or("–".to_string(), |s| format!("{:.0} %", 100.0 * s));
        out.push_str(&format!(
            "| {preset} | {} | {:.0} | {:.1} | {share} | {} | {} | {} | {} |\n",
            mode.name(),
            fused.get(mode),
            bench.mode_gflops(mode),
            cell(bench.burn.as_ref(), mode, 0),
            cell(bench.torch.as_ref(), mode, 0),
            cell(bench.speedup_vs_burn.as_ref(), mode, 2),
            cell(bench.ratio_vs_torch.as_ref(), mode, 2),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_benchmark_reports_every_mode() {
        let options = DecoderBenchOptions {
            points: 64,
            steps: 2,
            warmup: 0,
            rounds: 2,
            threads: 2,
            burn: true,
            torch: None,
            seed: 1,
            peak: true,
        };
        let result = bench_decoder(&ShapeDecoderConfig::tiny(), &options).unwrap();
        let json = serde_json::to_value(&result).unwrap();
        for key in [
            "width",
            "depth",
            "zc",
            "zb",
            "points",
            "train_points_per_s",
            "ttt_points_per_s",
            "forward_points_per_s",
            "infer_points_per_s",
            "backend",
            "threads",
            "peak_gflops",
            "train_gflops",
            "ttt_gflops",
            "infer_gflops",
            "forward_gflops",
        ] {
            assert!(json.get(key).is_some(), "{key} missing");
        }
        assert_eq!(result.width, 32);
        assert_eq!(result.depth, 4);
        assert_eq!((result.zc, result.zb), (8, 8));
        for mode in BenchMode::ALL {
            let value = ModeFigures {
                train_points_per_s: result.train_points_per_s,
                ttt_points_per_s: result.ttt_points_per_s,
                infer_points_per_s: result.infer_points_per_s,
                forward_points_per_s: result.forward_points_per_s,
            }
            .get(mode);
            assert!(value.is_finite() && value > 0.0, "{mode:?}: {value}");
            let burn = result.burn.unwrap().get(mode);
            assert!(burn.is_finite() && burn > 0.0);
        }
        assert!(result.torch.is_none() && result.torch_note.is_some());
        assert_eq!(result.fused_rounds.len(), 2);
        // The achieved rate is the points' rate times the counted work, and below the peak.
        let macs = result.macs_per_point as f64;
        let train = result.train_points_per_s * 6.0 * macs / 1e9;
        assert!((result.train_gflops - train).abs() <= 1e-9 * train.max(1.0));
        let forward = result.forward_points_per_s * 2.0 * macs / 1e9;
        assert!((result.forward_gflops - forward).abs() <= 1e-9 * forward.max(1.0));
        let peak = result.peak_gflops.unwrap();
        assert!(peak > 0.0 && result.peak_isa.is_some());
        for mode in BenchMode::ALL {
            let share = result.share_of_peak(mode).unwrap();
            assert!(share > 0.0 && share < 1.5, "{mode:?}: {share}");
        }
    }

    #[test]
    fn an_encoded_network_is_measured_without_torch_figures() {
        let options = DecoderBenchOptions {
            points: 64,
            steps: 1,
            warmup: 0,
            rounds: 1,
            threads: 1,
            burn: true,
            // Never started: the encoding is refused before the script is read.
            torch: Some(TorchRunner {
                python: PathBuf::from("/nonexistent/python"),
                script: PathBuf::from("/nonexistent/script.py"),
            }),
            seed: 1,
            peak: false,
        };
        let plain = ShapeDecoderConfig::tiny();
        let encoded = plain.clone().with_fourier_octaves(2);
        let result = bench_decoder(&encoded, &options).unwrap();
        assert!(result.train_points_per_s > 0.0 && result.burn.is_some());
        assert!(result.torch.is_none());
        let note = result.torch_note.unwrap();
        assert!(note.contains("Fourier"), "{note}");
        // The first layers' extra inputs are counted work.
        assert!(result.macs_per_point > plain.multiply_adds_per_point());
    }

    #[test]
    fn the_reference_output_and_layout_are_read() {
        let line = "noise\nRESULT peer=torch-2.5.0 mode=train width=256 zc=64 zb=32 points=16384 \
                    threads=2 median_s=0.5000 points_per_s=32768 last=2.1\n";
        let step = parse_torch_result(line).unwrap();
        assert_eq!(step.peer, "torch-2.5.0");
        assert_eq!(step.threads, 2);
        assert!((step.points_per_s - 32768.0).abs() < 1e-9);
        assert!(parse_torch_result("RESULT mode=train").is_err());
        assert_eq!(
            torch_network_line(&ShapeDecoderConfig::cpu_wide()).unwrap(),
            "f, g = Net(zc, width, 6, 3, 0.1), Net(zb, width, 4, None, 0.1)"
        );
        let paper = ShapeDecoderConfig::paper();
        assert_eq!(
            torch_network_line(&paper).unwrap(),
            "f, g = Net(zc, width, 8, 4, 0.2), Net(zb, width, 5, None, 0.2)"
        );
        // The reference has no Fourier encoding: no torch figures rather than wrong ones.
        assert!(torch_network_line(&paper.clone().with_fourier_octaves(4)).is_err());
        // The reference concatenates the latents to every point; the crate does not.
        let (ours, torch) = macs_per_point(&paper);
        assert!(torch > ours);
        let script = default_torch_script();
        if script.is_file() {
            let source = std::fs::read_to_string(script).unwrap();
            assert!(source.contains(TORCH_NETWORK_LINE));
        } else {
            println!("skipped the script check: {} is absent", script.display());
        }
    }

    /// The measurement behind the figures in the issue: not a check, so ignored by default.
    /// `SHAPEMEND_BENCH_PRESETS` (comma-separated preset names; `NAME:concat` switches f's skip
    /// to the reference's concatenation), `SHAPEMEND_BENCH_POINTS`, `_ROUNDS`, `_STEPS`,
    /// `_BURN` (0 to skip burn). Prints one JSON line per configuration.
    #[test]
    #[ignore = "a measurement of minutes, run by hand"]
    fn measure_decoder_presets() {
        let var = |name: &str, default: &str| {
            std::env::var(format!("SHAPEMEND_BENCH_{name}")).unwrap_or_else(|_| default.into())
        };
        let number = |name: &str, default: usize| var(name, &default.to_string()).parse().unwrap();
        let mut options = DecoderBenchOptions {
            points: number("POINTS", 16_384),
            rounds: number("ROUNDS", 3),
            steps: number("STEPS", 5),
            burn: var("BURN", "1") != "0",
            ..DecoderBenchOptions::default()
        };
        if var("TORCH", "1") == "0" {
            options.torch = None;
        }
        println!("torch runner: {:?}", options.torch);
        for name in var("PRESETS", "cpu").split(',') {
            let (preset, concat) = match name.strip_suffix(":concat") {
                Some(preset) => (preset, true),
                None => (name, false),
            };
            let mut config = ShapeDecoderConfig::preset(preset).expect("a preset name");
            if concat {
                config.complete.skip_style = SkipStyle::Concat;
            }
            let result = bench_decoder(&config, &options).unwrap();
            println!("BENCH {name} {}", serde_json::to_string(&result).unwrap());
        }
    }

    #[test]
    fn a_missing_interpreter_or_script_gives_no_runner() {
        assert!(TorchRunner::detect(Path::new("/nonexistent/torch_decoder_step.py")).is_none());
        let runner = TorchRunner {
            python: PathBuf::from("/nonexistent/python"),
            script: default_torch_script(),
        };
        if runner.script.is_file() {
            assert!(
                torch_decoder_step(
                    &runner,
                    BenchMode::Forward,
                    &ShapeDecoderConfig::tiny(),
                    16,
                    1,
                    1
                )
                .is_err()
            );
        }
    }
}
