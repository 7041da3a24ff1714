//! The machine's fp32 fused multiply-add peak, measured in the same run as the decoder: a
//! register-only microkernel (no loads, no stores) on every benchmark thread at once, chosen at
//! run time for the widest vector unit the CPU has (AVX-512F, AVX2 + FMA, or portable code).
//!
//! The peak is what the decoder's achieved GFLOP/s are divided by: a share of peak says how much
//! of the machine a mode uses, which points per second alone cannot (a faster CPU moves them).

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::BenchError;

/// Independent accumulator registers per thread: enough to cover the FMA latency (4–5 cycles)
/// on two FMA ports, and few enough to stay in the 16 vector registers of AVX2.
const ACCUMULATORS: usize = 12;

/// Inner iterations between clock reads.
const CHUNK: u64 = 1 << 20;

/// The measured peak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FmaPeak {
    /// All threads together, GFLOP/s (a multiply-add counts as two floating-point operations).
    pub gflops: f64,
    /// Threads that ran the microkernel at once.
    pub threads: usize,
    /// The instruction set the microkernel used: `avx512f`, `avx2+fma` or `portable`.
    pub isa: String,
    /// fp32 lanes per instruction of that set.
    pub lanes: usize,
}

/// Runs the microkernel on `threads` threads at once for about `duration`, `repeats` times, and
/// keeps the fastest repeat (interference only ever lowers it).
pub fn fma_peak(threads: usize, duration: Duration, repeats: usize) -> Result<FmaPeak, BenchError> {
    if threads == 0 || repeats == 0 || duration.is_zero() {
        return Err(BenchError::InvalidOptions(
            "the FMA peak needs ≥ 1 thread, ≥ 1 repeat and a positive duration".into(),
        ));
    }
    let kernel = Kernel::detect();
    let mut best = 0.0f64;
    for _ in 0..repeats {
        let started = Instant::now();
        let flops: u64 = std::thread::scope(|scope| {
            let workers: Vec<_> = (0..threads)
                .map(|t| scope.spawn(move || kernel.run_for(duration, t as f32)))
                .collect();
            workers.into_iter().map(|w| w.join().unwrap_or(0)).sum()
        });
        let seconds = started.elapsed().as_secs_f64();
        best = best.max(flops as f64 / seconds / 1e9);
    }
    Ok(FmaPeak {
        gflops: best,
        threads,
        isa: kernel.name().to_string(),
        lanes: kernel.lanes(),
    })
}

/// The microkernel variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Kernel {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    fn name(self) -> &'static str {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => "avx512f",
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => "avx2+fma",
            Self::Portable => "portable",
        }
    }

    fn lanes(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => 16,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => 8,
            Self::Portable => 1,
        }
    }

    /// Runs chunks until `duration` has passed; returns the floating-point operations done.
    fn run_for(self, duration: Duration, seed: f32) -> u64 {
        let started = Instant::now();
        let mut chunks = 0u64;
        let mut sink = 0.0f32;
        while chunks == 0 || started.elapsed() < duration {
            sink += self.chunk(CHUNK, seed);
            chunks += 1;
        }
        std::hint::black_box(sink);
        chunks * CHUNK * (ACCUMULATORS * self.lanes() * 2) as u64
    }

    /// `iterations` rounds of one FMA into each accumulator; returns their sum so the work
    /// cannot be optimised away.
    fn chunk(self, iterations: u64, seed: f32) -> f32 {
        match self {
            // SAFETY: `detect` chose the variant only where the CPU has its features.
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => unsafe { x86::chunk_avx512(iterations, seed) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => unsafe { x86::chunk_avx2(iterations, seed) },
            Self::Portable => chunk_portable(iterations, seed),
        }
    }
}

/// Scalar multiply-adds into independent accumulators (what a CPU without vector FMA does).
fn chunk_portable(iterations: u64, seed: f32) -> f32 {
    let (a, b) = std::hint::black_box((0.999_99f32, 1e-7f32));
    let mut acc = [seed; ACCUMULATORS];
    for _ in 0..iterations {
        for value in &mut acc {
            *value = value.mul_add(a, b);
        }
    }
    acc.iter().sum()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::ACCUMULATORS;

    /// AVX2 + FMA: 12 ymm accumulators, `acc = acc · a + b` (contracting towards b / (1 − a),
    /// so the values stay normal and finite).
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn chunk_avx2(iterations: u64, seed: f32) -> f32 {
        let a = _mm256_set1_ps(std::hint::black_box(0.999_99));
        let b = _mm256_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm256_set1_ps(seed); ACCUMULATORS];
        for _ in 0..iterations {
            for value in &mut acc {
                *value = _mm256_fmadd_ps(*value, a, b);
            }
        }
        let mut total = _mm256_setzero_ps();
        for value in acc {
            total = _mm256_add_ps(total, value);
        }
        let mut lanes = [0.0f32; 8];
        // SAFETY: `lanes` holds the 8 floats the store writes.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), total) };
        lanes.iter().sum()
    }

    /// AVX-512F: 12 zmm accumulators, as [`chunk_avx2`].
    #[target_feature(enable = "avx512f")]
    pub(super) fn chunk_avx512(iterations: u64, seed: f32) -> f32 {
        let a = _mm512_set1_ps(std::hint::black_box(0.999_99));
        let b = _mm512_set1_ps(std::hint::black_box(1e-7));
        let mut acc = [_mm512_set1_ps(seed); ACCUMULATORS];
        for _ in 0..iterations {
            for value in &mut acc {
                *value = _mm512_fmadd_ps(*value, a, b);
            }
        }
        let mut total = _mm512_setzero_ps();
        for value in acc {
            total = _mm512_add_ps(total, value);
        }
        _mm512_reduce_add_ps(total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_this_cpu_has_computes_the_same_contraction() {
        // 100 rounds of acc·a + b from 1.0, summed over the accumulators (and lanes).
        let mut expected = 1.0f32;
        for _ in 0..100 {
            expected = expected.mul_add(0.999_99, 1e-7);
        }
        let kernel = Kernel::detect();
        let per_lane = kernel.chunk(100, 1.0) / (ACCUMULATORS * kernel.lanes()) as f32;
        assert!(
            (per_lane - expected).abs() < 1e-5,
            "{per_lane} vs {expected}"
        );
        let portable = chunk_portable(100, 1.0) / ACCUMULATORS as f32;
        assert!(
            (portable - expected).abs() < 1e-5,
            "{portable} vs {expected}"
        );
    }

    #[test]
    fn the_peak_is_positive_and_bad_settings_are_refused() {
        let peak = fma_peak(1, Duration::from_millis(20), 1).unwrap();
        assert!(peak.gflops > 0.0 && peak.gflops.is_finite(), "{peak:?}");
        assert_eq!(peak.threads, 1);
        assert!(["avx512f", "avx2+fma", "portable"].contains(&peak.isa.as_str()));
        assert!(fma_peak(0, Duration::from_millis(1), 1).is_err());
        assert!(fma_peak(1, Duration::ZERO, 1).is_err());
        assert!(fma_peak(1, Duration::from_millis(1), 0).is_err());
    }
}
