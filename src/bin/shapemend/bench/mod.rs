//! Benchmarks: decoder throughput ([`decoder`]: the fused kernel, burn and PyTorch in one run,
//! against the machine's FMA peak from [`peak`])
//! and whole restores ([`restore`]: time per stage, Chamfer distance, peak memory).

pub mod decoder;
pub mod peak;
pub mod restore;

use thiserror::Error;

pub use decoder::{DecoderBenchOptions, bench_decoder};
pub use restore::{RestoreBenchRun, RestoreVariant, bench_restore};

use shapemend::geometry::metrics::MetricsError;
use shapemend::model::decoder::DecoderError;
use shapemend::model::engine::EngineError;
use shapemend::model::fused::FusedError;
use shapemend::restore::job::JobError;

/// What can stop a benchmark.
#[derive(Debug, Error)]
pub enum BenchError {
    /// An option is out of range.
    #[error("invalid benchmark options: {0}")]
    InvalidOptions(String),
    /// The model configuration is invalid.
    #[error(transparent)]
    Decoder(#[from] DecoderError),
    /// The fused kernel refused the request.
    #[error(transparent)]
    Fused(#[from] FusedError),
    /// The engine could not be built or stepped.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The thread pool could not be built.
    #[error("cannot build a thread pool: {0}")]
    ThreadPool(String),
    /// The PyTorch reference could not run or its output could not be read.
    #[error("PyTorch reference: {0}")]
    Torch(String),
    /// A benchmarked restore failed.
    #[error("restore: {0}")]
    Restore(#[from] JobError),
    /// The Chamfer distance of a restore could not be measured.
    #[error("Chamfer distance: {0}")]
    Metrics(#[from] MetricsError),
}

/// The machine a benchmark ran on, for its report: CPU model, logical CPUs, and the 1-minute
/// load average when it started (a shared machine's load moves every figure).
pub fn machine_description() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|l| l.split_whitespace().next().map(str::to_string))
        .map_or(String::new(), |l| format!(", load {l}"));
    format!("{cpu}, {cpus} logical CPUs{load}")
}
