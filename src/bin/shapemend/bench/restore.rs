//! Whole restores of one fractured mesh under several settings, as a user runs them: sampling,
//! latent fit, test-time training and extraction of the restoration, timed per stage, with the
//! Chamfer distance of the restoration to the ground truth and the peak resident memory.
//!
//! The variants run one after another in this process, so the burn path measured beside the
//! fused kernel sees the same machine and load. Peak memory is the kernel's high-water mark
//! (`VmHWM`), reset before each variant through `/proc/self/clear_refs`; it includes the loaded
//! model and everything else the process holds, which is what a host application pays.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::BenchError;
use shapemend::geometry::Mesh;
use shapemend::geometry::metrics::chamfer;
use shapemend::model::decoder::ShapeDecoder;
use shapemend::model::fused::Kernel;
use shapemend::restore::fit::Part;
use shapemend::restore::job::{Progress, RestoreJob, RestoreOptions};

/// Surface samples per mesh of the Chamfer distance (the paper's 2000; see METHOD.md §7).
const CHAMFER_SAMPLES: usize = 2000;

/// One setting to benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct RestoreVariant {
    /// What the row is called.
    pub label: String,
    /// The job's settings.
    pub options: RestoreOptions,
}

impl RestoreVariant {
    /// The interactive settings on `kernel`, with or without test-time training.
    pub fn fast(kernel: Kernel, ttt: bool) -> Self {
        let defaults = RestoreOptions::default();
        Self {
            label: format!(
                "fast, {}{}",
                kernel.name(),
                if ttt { "" } else { ", no TTT" }
            ),
            options: RestoreOptions {
                kernel,
                ttt_iterations: if ttt { defaults.ttt_iterations } else { 0 },
                ..defaults
            },
        }
    }

    /// The reference settings on the fused kernel: iteration counts, points, grid and the
    /// reference's test-time training rates (peak 5e-3).
    pub fn reference() -> Self {
        Self {
            label: "reference, fused".into(),
            options: RestoreOptions {
                kernel: Kernel::Fused,
                ..RestoreOptions::reference()
            },
        }
    }

    /// The reference iteration counts, points and grid with the interactive settings' TTT
    /// rate (the reference's 5e-3 was chosen for the 3.2M-parameter paper networks).
    pub fn reference_counts() -> Self {
        Self {
            label: "reference counts, fast TTT rate, fused".into(),
            options: RestoreOptions {
                kernel: Kernel::Fused,
                ttt_learning_rate: RestoreOptions::default().ttt_learning_rate,
                ..RestoreOptions::reference()
            },
        }
    }

    /// Names accepted by [`RestoreVariant::by_name`].
    pub const NAMES: [&'static str; 5] = [
        "fast",
        "fast-no-ttt",
        "fast-burn",
        "reference",
        "reference-counts",
    ];

    /// The variant called `name` (one of [`RestoreVariant::NAMES`]).
    pub fn by_name(name: &str) -> Result<Self, String> {
        match name {
            "fast" => Ok(Self::fast(Kernel::Fused, true)),
            "fast-no-ttt" => Ok(Self::fast(Kernel::Fused, false)),
            "fast-burn" => Ok(Self::fast(Kernel::Burn, true)),
            "reference" => Ok(Self::reference()),
            "reference-counts" => Ok(Self::reference_counts()),
            _ => Err(format!(
                "unknown restore variant {name:?}: use {}",
                Self::NAMES.join(", ")
            )),
        }
    }
}

/// The measurements of one variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestoreBenchRun {
    /// The variant's label.
    pub label: String,
    /// The kernel it asked for.
    pub kernel: String,
    /// Latent-fit iterations.
    pub infer_iterations: usize,
    /// Test-time training steps.
    pub ttt_iterations: usize,
    /// Points per fit iteration and TTT step.
    pub points_per_iteration: usize,
    /// Grid nodes per axis.
    pub grid_resolution: usize,
    /// Samples drawn from the fractured mesh.
    pub sample_count: usize,
    /// Seconds normalising and sampling the input.
    pub sampling_s: f64,
    /// Seconds of the latent fit.
    pub infer_s: f64,
    /// Seconds of test-time training.
    pub ttt_s: f64,
    /// Seconds extracting the restoration.
    pub extract_s: f64,
    /// Wall seconds of the whole restore, fractured mesh in, restoration mesh out.
    pub total_s: f64,
    /// Chamfer distance ×1e-4 of the restoration to the ground truth (2000 samples each).
    pub chamfer_restoration_e4: f64,
    /// Triangles of the restoration.
    pub restoration_triangles: usize,
    /// Peak resident memory of the process during this restore, bytes (Linux only).
    pub peak_rss_bytes: Option<u64>,
}

/// Restores `fractured` with `model` under each variant, measuring each against `truth` (the
/// ground-truth restoration, in the fractured mesh's frame). `announce` is told each label
/// before its run (for a progress line).
pub fn bench_restore(
    model: &ShapeDecoder,
    fractured: &Mesh,
    truth: &Mesh,
    variants: &[RestoreVariant],
    announce: &mut dyn FnMut(&str),
) -> Result<Vec<RestoreBenchRun>, BenchError> {
    variants
        .iter()
        .map(|variant| {
            announce(&variant.label);
            let rss_reset = reset_peak_rss();
            let started = Instant::now();
            let mut job = RestoreJob::new(model, variant.options.clone());
            let mut keep_going = |_: &Progress| true;
            job.set_fractured_mesh(fractured)?;
            job.run(&mut keep_going)?;
            let restoration = job.extract(Part::Restoration, &mut keep_going)?;
            let total = started.elapsed();
            let peak_rss_bytes = rss_reset.then(peak_rss).flatten();
            let report = chamfer(&restoration, truth, CHAMFER_SAMPLES, 0)?;
            let timings = job.timings();
            let options = &variant.options;
            Ok(RestoreBenchRun {
                label: variant.label.clone(),
                kernel: options.kernel.name().into(),
                infer_iterations: options.infer_iterations,
                ttt_iterations: options.ttt_iterations,
                points_per_iteration: options.points_per_iteration,
                grid_resolution: options.grid_resolution,
                sample_count: options.sample_count,
                sampling_s: seconds(timings.sampling),
                infer_s: seconds(timings.infer),
                ttt_s: seconds(timings.ttt),
                extract_s: seconds(timings.extract),
                total_s: seconds(total),
                chamfer_restoration_e4: report.chamfer * 1e4,
                restoration_triangles: restoration.triangles.len(),
                peak_rss_bytes,
            })
        })
        .collect()
}

/// The runs as a Markdown table.
pub fn markdown_table(runs: &[RestoreBenchRun]) -> String {
    let mut out = String::from(
        "| settings | fit iters | TTT steps | points | grid | sampling s | fit s | TTT s | extract s | total s | CD(R) ×1e-4 | peak RSS MiB |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for run in runs {
        let rss = run.peak_rss_bytes.map_or("–".into(), |b| {
            format!("{:.0}", b as f64 / (1 << 20) as f64)
        });
        out.push_str(&format!(
            "| {} | {} | {} | {} | {}³ | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {rss} |\n",
            run.label,
            run.infer_iterations,
            run.ttt_iterations,
            run.points_per_iteration,
            run.grid_resolution,
            run.sampling_s,
            run.infer_s,
            run.ttt_s,
            run.extract_s,
            run.total_s,
            run.chamfer_restoration_e4,
        ));
    }
    out
}

fn seconds(duration: Duration) -> f64 {
    duration.as_secs_f64()
}

/// Resets the process's peak-RSS mark (Linux ≥ 4.0); false where that is not possible.
fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The process's peak RSS since the last reset, from `/proc/self/status`.
fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_rss_follows_a_large_allocation() {
        if !reset_peak_rss() {
            eprintln!("skipped: /proc/self/clear_refs is not writable here");
            return;
        }
        let before = peak_rss().expect("VmHWM");
        let block = vec![1u8; 256 << 20];
        std::hint::black_box(&block);
        let after = peak_rss().expect("VmHWM");
        drop(block);
        assert!(
            after >= before + (200 << 20),
            "peak {before} → {after} after touching 256 MiB"
        );
    }

    #[test]
    fn variants_by_name() {
        for name in RestoreVariant::NAMES {
            assert!(RestoreVariant::by_name(name).is_ok(), "{name}");
        }
        assert!(RestoreVariant::by_name("slow").is_err());
        let counts = RestoreVariant::by_name("reference-counts").unwrap().options;
        assert_eq!(
            counts.infer_iterations,
            RestoreOptions::reference().infer_iterations
        );
        assert_eq!(
            counts.ttt_learning_rate,
            RestoreOptions::default().ttt_learning_rate
        );
    }

    #[test]
    fn the_table_has_a_row_per_run() {
        let run = RestoreBenchRun {
            label: "fast, fused".into(),
            kernel: "fused".into(),
            infer_iterations: 150,
            ttt_iterations: 60,
            points_per_iteration: 4096,
            grid_resolution: 129,
            sample_count: 100_000,
            sampling_s: 0.9,
            infer_s: 6.4,
            ttt_s: 4.2,
            extract_s: 0.9,
            total_s: 12.4,
            chamfer_restoration_e4: 74.4,
            restoration_triangles: 1000,
            peak_rss_bytes: Some(300 << 20),
        };
        let table = markdown_table(&[run.clone(), run]);
        assert_eq!(table.lines().count(), 4);
        assert!(table.contains(
            "| fast, fused | 150 | 60 | 4096 | 129³ | 0.9 | 6.4 | 4.2 | 0.9 | 12.4 | 74.4 | 300 |"
        ));
    }
}
