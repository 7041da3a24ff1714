//! `shapemend_options`: the settings of a restore, set key by key and copied into each job.
//!
//! A fresh handle holds the engine's defaults ([`RestoreOptions::default`], "the model's
//! presets" of docs/C_API.md: the interactive CPU settings, not the reference's much longer
//! iteration counts). Every value is checked when it is set, by the engine's own validator
//! ([`RestoreOptions::validate`]), so a job never starts with a setting the engine would refuse
//! halfway through.

use crate::geometry::UpAxis;
use crate::restore::join::SkinDepth;
use crate::restore::options::{
    MAX_GRID_RESOLUTION, MAX_INFER_STARTS, MAX_ITERATIONS, MAX_POINTS_PER_ITERATION,
    MAX_SAMPLE_COUNT, MAX_THREADS, MIN_GRID_RESOLUTION, RestoreOptions,
};

use super::guard::{check_out, guard, guard_void, write_out};
use super::status::{FfiError, shapemend_status};

/// Integer option: worker threads of the job (0 = all cores; at most 1024).
pub const SHAPEMEND_OPT_THREADS: u32 = 1;
/// Integer option: seed of the samples, initial codes and dropout masks (any value; negative
/// values are taken as their 64-bit two's complement).
pub const SHAPEMEND_OPT_SEED: u32 = 2;
/// Integer option: iterations of the latent fit (1 to 10 000 000).
pub const SHAPEMEND_OPT_INFER_ITERATIONS: u32 = 3;
/// Integer option: test-time training steps (0 disables test-time training; at most
/// 10 000 000).
pub const SHAPEMEND_OPT_TTT_ITERATIONS: u32 = 4;
/// Integer option: observed points per iteration (1 to 262 144).
pub const SHAPEMEND_OPT_POINTS_PER_ITERATION: u32 = 5;
/// Integer option: nodes per axis of the extraction grid (8 to 1025).
pub const SHAPEMEND_OPT_GRID_RESOLUTION: u32 = 6;
/// Integer option: the caller's up axis (0 = +X, 1 = +Y, 2 = +Z); results come back in the
/// caller's frame.
pub const SHAPEMEND_OPT_UP_AXIS: u32 = 7;
/// Integer option (extension): points sampled from a fractured mesh, a fifth uniformly in the
/// model domain and the rest near its surface (2 to 16 777 216; default 100 000).
pub const SHAPEMEND_OPT_SAMPLE_COUNT: u32 = 8;
/// Integer option (extension): 1 (default) joins the restoration to the fractured mesh (the
/// predicted completion minus F, without slivers over F's skin); 0 keeps the networks' o_R.
pub const SHAPEMEND_OPT_JOIN_FRACTURE: u32 = 9;
/// Integer option (extension): 0 (default) keeps the largest piece of the restoration only; 1
/// keeps every piece.
pub const SHAPEMEND_OPT_KEEP_ALL_PIECES: u32 = 10;
/// Integer option (extension): 1 (default) stops test-time training when its loss on held-back
/// samples stops falling and keeps the best state; 0 runs every step.
pub const SHAPEMEND_OPT_TTT_EARLY_STOP: u32 = 11;
/// Integer option (extension): starts of the latent fit (1 to 64): each runs a third of the
/// fit's iterations and the one with the lowest fit loss runs on; 0 (default) follows the model
/// file's recommendation for its class (1 without one).
pub const SHAPEMEND_OPT_INFER_STARTS: u32 = 12;
/// Integer option (extension): 1 (default) takes test-time training's pseudo-restoration labels
/// from the fitted joined restoration (mesh input with the join on); 0 from the fitted
/// completion minus F, as the reference does.
pub const SHAPEMEND_OPT_TTT_JOINED_LABELS: u32 = 13;
/// Float option: weight α of the pseudo-label term of test-time training (finite, >= 0).
pub const SHAPEMEND_OPT_TTT_ALPHA: u32 = 100;
/// Float option: offset of the restoration surface in caller units; negative shrinks it so a
/// printed part fits (finite).
pub const SHAPEMEND_OPT_CLEARANCE: u32 = 101;
/// Float option: initial learning rate of the latent fit (finite, > 0, at most 10).
pub const SHAPEMEND_OPT_INFER_LEARNING_RATE: u32 = 102;
/// Float option: peak learning rate of test-time training (finite, > 0, at most 10).
pub const SHAPEMEND_OPT_TTT_LEARNING_RATE: u32 = 103;
/// Float option (extension): depth of the join's cut of the completion's overshoot over F's
/// skin, in units of the fractured part's longest side; negative (default) follows the model
/// file's recommendation for its class, 0 cuts nothing beyond the sliver.
pub const SHAPEMEND_OPT_JOIN_SKIN_DEPTH: u32 = 104;

// The ranges are RestoreOptions::validate's (the one validator); the option docs above, and so
// the header, name their numbers.
const _: () = assert!(
    MAX_THREADS == 1024
        && MAX_ITERATIONS == 10_000_000
        && MAX_POINTS_PER_ITERATION == 1 << 18
        && MIN_GRID_RESOLUTION == 8
        && MAX_GRID_RESOLUTION == 1025
        && MAX_SAMPLE_COUNT == 1 << 24
        && MAX_INFER_STARTS == 64
);

/// An opaque set of restore settings.
#[allow(non_camel_case_types)]
#[derive(Debug, Clone, Default)]
pub struct shapemend_options {
    pub(crate) options: RestoreOptions,
}

/// `value` as a count (its range is checked by [`RestoreOptions::validate`]), or an error
/// naming the option.
fn count(name: &str, value: i64) -> Result<usize, FfiError> {
    usize::try_from(value)
        .map_err(|_| FfiError::invalid(format!("{name} must not be negative, not {value}")))
}

/// A 0/1 switch option.
fn switch(name: &str, value: i64) -> Result<bool, FfiError> {
    match value {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(FfiError::invalid(format!(
            "{name} must be 0 or 1, not {value}"
        ))),
    }
}

impl shapemend_options {
    /// Sets an integer option after checking key and range ([`RestoreOptions::validate`]);
    /// nothing changes on error.
    pub(crate) fn set_int(&mut self, key: u32, value: i64) -> Result<(), FfiError> {
        let mut next = self.options.clone();
        let o = &mut next;
        match key {
            SHAPEMEND_OPT_THREADS => o.threads = count("THREADS", value)?,
            // Every 64-bit pattern is a valid seed; C hosts often write -1 for "all ones".
            SHAPEMEND_OPT_SEED => o.seed = value as u64,
            SHAPEMEND_OPT_INFER_ITERATIONS => {
                o.infer_iterations = count("INFER_ITERATIONS", value)?
            }
            SHAPEMEND_OPT_TTT_ITERATIONS => o.ttt_iterations = count("TTT_ITERATIONS", value)?,
            SHAPEMEND_OPT_POINTS_PER_ITERATION => {
                o.points_per_iteration = count("POINTS_PER_ITERATION", value)?
            }
            SHAPEMEND_OPT_GRID_RESOLUTION => o.grid_resolution = count("GRID_RESOLUTION", value)?,
            SHAPEMEND_OPT_UP_AXIS => {
                o.up_axis = UpAxis::from_index(value).ok_or_else(|| {
                    FfiError::invalid(format!(
                        "UP_AXIS must be 0 (X), 1 (Y) or 2 (Z), not {value}"
                    ))
                })?
            }
            SHAPEMEND_OPT_SAMPLE_COUNT => o.sample_count = count("SAMPLE_COUNT", value)?,
            SHAPEMEND_OPT_JOIN_FRACTURE => o.join_fracture = switch("JOIN_FRACTURE", value)?,
            SHAPEMEND_OPT_KEEP_ALL_PIECES => o.keep_all_pieces = switch("KEEP_ALL_PIECES", value)?,
            SHAPEMEND_OPT_TTT_EARLY_STOP => o.ttt_early_stop = switch("TTT_EARLY_STOP", value)?,
            SHAPEMEND_OPT_INFER_STARTS => o.infer_starts = count("INFER_STARTS", value)?,
            SHAPEMEND_OPT_TTT_JOINED_LABELS => {
                o.ttt_joined_labels = switch("TTT_JOINED_LABELS", value)?
            }
            key if float_key(key) => {
                return Err(FfiError::invalid(format!(
                    "option {key} takes a float: use shapemend_options_set_float"
                )));
            }
            key => return Err(FfiError::invalid(format!("unknown option key {key}"))),
        }
        self.commit(next)
    }

    /// Keeps `next` if [`RestoreOptions::validate`] accepts it.
    fn commit(&mut self, next: RestoreOptions) -> Result<(), FfiError> {
        next.validate().map_err(|e| FfiError::invalid(e.0))?;
        self.options = next;
        Ok(())
    }

    /// Sets a float option after checking key and range ([`RestoreOptions::validate`]);
    /// nothing changes on error.
    pub(crate) fn set_float(&mut self, key: u32, value: f64) -> Result<(), FfiError> {
        if !value.is_finite() {
            return Err(FfiError::invalid(format!(
                "option {key} must be finite, not {value}"
            )));
        }
        let single = |name: &str| {
            let narrowed = value as f32;
            if narrowed.is_finite() {
                Ok(narrowed)
            } else {
                Err(FfiError::invalid(format!(
                    "{name} {value} does not fit a float"
                )))
            }
        };
        let mut next = self.options.clone();
        let o = &mut next;
        match key {
            SHAPEMEND_OPT_TTT_ALPHA => o.ttt_alpha = single("TTT_ALPHA")?,
            SHAPEMEND_OPT_CLEARANCE => o.clearance = single("CLEARANCE")?,
            SHAPEMEND_OPT_INFER_LEARNING_RATE => o.infer_learning_rate = value,
            SHAPEMEND_OPT_TTT_LEARNING_RATE => o.ttt_learning_rate = value,
            SHAPEMEND_OPT_JOIN_SKIN_DEPTH => {
                let depth = single("JOIN_SKIN_DEPTH")?;
                o.join.skin_depth = if depth < 0.0 {
                    SkinDepth::Model
                } else {
                    SkinDepth::from_depth(depth)
                }
            }
            key if int_key(key) => {
                return Err(FfiError::invalid(format!(
                    "option {key} takes an integer: use shapemend_options_set_int"
                )));
            }
            key => return Err(FfiError::invalid(format!("unknown option key {key}"))),
        }
        self.commit(next)
    }
}

fn int_key(key: u32) -> bool {
    (SHAPEMEND_OPT_THREADS..=SHAPEMEND_OPT_TTT_JOINED_LABELS).contains(&key)
}

fn float_key(key: u32) -> bool {
    (SHAPEMEND_OPT_TTT_ALPHA..=SHAPEMEND_OPT_JOIN_SKIN_DEPTH).contains(&key)
}

/// Creates options holding the defaults: the interactive CPU settings (docs/C_API.md §5).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_options_new(
    out: *mut *mut shapemend_options,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        let handle = Box::into_raw(Box::new(shapemend_options::default()));
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, handle) };
        Ok(())
    })
}

/// Sets an integer option (`SHAPEMEND_OPT_THREADS` .. `_TTT_JOINED_LABELS`); a float key, an
/// unknown key or a value out of range is `SHAPEMEND_ERR_INVALID_ARGUMENT`, nothing changed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_options_set_int(
    o: *mut shapemend_options,
    key: u32,
    value: i64,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let o = unsafe { o.as_mut() }.ok_or_else(|| FfiError::null("o"))?;
        o.set_int(key, value)
    })
}

/// Sets a float option (`SHAPEMEND_OPT_TTT_ALPHA` .. `_JOIN_SKIN_DEPTH`); an integer or
/// unknown key, NaN, ±∞ or a value out of range is `SHAPEMEND_ERR_INVALID_ARGUMENT`, nothing
/// changed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_options_set_float(
    o: *mut shapemend_options,
    key: u32,
    value: f64,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let o = unsafe { o.as_mut() }.ok_or_else(|| FfiError::null("o"))?;
        o.set_float(key, value)
    })
}

/// Frees an options handle; jobs made from it keep their own copy.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_options_free(o: *mut shapemend_options) {
    guard_void(|| {
        if !o.is_null() {
            // SAFETY: created by Box::into_raw in shapemend_options_new and not yet freed.
            drop(unsafe { Box::from_raw(o) });
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ffi::status::*;
    use crate::restore::options::MAX_LEARNING_RATE;
    use std::ptr::null_mut;

    fn new_options() -> *mut shapemend_options {
        let mut out = null_mut();
        assert_eq!(unsafe { shapemend_options_new(&mut out) }, SHAPEMEND_OK);
        assert!(!out.is_null());
        out
    }

    #[test]
    fn defaults_are_the_engine_defaults() {
        let o = new_options();
        assert_eq!(unsafe { &*o }.options, RestoreOptions::default());
        unsafe { shapemend_options_free(o) };
        assert_eq!(
            unsafe { shapemend_options_new(null_mut()) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        unsafe { shapemend_options_free(null_mut()) };
    }

    #[test]
    fn every_key_sets_its_field() {
        let o = new_options();
        let set_int = |key, value| unsafe { shapemend_options_set_int(o, key, value) };
        let set_float = |key, value| unsafe { shapemend_options_set_float(o, key, value) };
        for (key, value) in [
            (SHAPEMEND_OPT_THREADS, 3),
            (SHAPEMEND_OPT_SEED, -1),
            (SHAPEMEND_OPT_INFER_ITERATIONS, 40),
            (SHAPEMEND_OPT_TTT_ITERATIONS, 0),
            (SHAPEMEND_OPT_POINTS_PER_ITERATION, 256),
            (SHAPEMEND_OPT_GRID_RESOLUTION, 33),
            (SHAPEMEND_OPT_UP_AXIS, 2),
            (SHAPEMEND_OPT_SAMPLE_COUNT, 5000),
            (SHAPEMEND_OPT_JOIN_FRACTURE, 0),
            (SHAPEMEND_OPT_KEEP_ALL_PIECES, 1),
            (SHAPEMEND_OPT_TTT_EARLY_STOP, 0),
            (SHAPEMEND_OPT_INFER_STARTS, 2),
            (SHAPEMEND_OPT_TTT_JOINED_LABELS, 0),
        ] {
            assert_eq!(set_int(key, value), SHAPEMEND_OK, "key {key}");
        }
        for (key, value) in [
            (SHAPEMEND_OPT_TTT_ALPHA, 0.25),
            (SHAPEMEND_OPT_CLEARANCE, -0.5),
            (SHAPEMEND_OPT_INFER_LEARNING_RATE, 1e-2),
            (SHAPEMEND_OPT_TTT_LEARNING_RATE, 2e-3),
            (SHAPEMEND_OPT_JOIN_SKIN_DEPTH, 0.0625),
        ] {
            assert_eq!(set_float(key, value), SHAPEMEND_OK, "key {key}");
        }
        let want = RestoreOptions {
            threads: 3,
            seed: u64::MAX,
            infer_iterations: 40,
            ttt_iterations: 0,
            points_per_iteration: 256,
            grid_resolution: 33,
            up_axis: UpAxis::Z,
            sample_count: 5000,
            ttt_alpha: 0.25,
            clearance: -0.5,
            infer_learning_rate: 1e-2,
            ttt_learning_rate: 2e-3,
            kernel: crate::model::fused::Kernel::Auto,
            join_fracture: false,
            join: crate::restore::join::JoinConfig {
                skin_depth: SkinDepth::Depth(0.0625),
                ..Default::default()
            },
            keep_all_pieces: true,
            ttt_early_stop: false,
            ttt_joined_labels: false,
            infer_starts: 2,
            // Not an option: the model's frame, set when a job is made.
            frame_side: 1.0,
        };
        assert_eq!(unsafe { &*o }.options, want);
        // 0 switches the cut off, a negative depth leaves it to the model again.
        assert_eq!(set_float(SHAPEMEND_OPT_JOIN_SKIN_DEPTH, 0.0), SHAPEMEND_OK);
        assert_eq!(unsafe { &*o }.options.join.skin_depth, SkinDepth::Off);
        assert_eq!(set_float(SHAPEMEND_OPT_JOIN_SKIN_DEPTH, -1.0), SHAPEMEND_OK);
        assert_eq!(unsafe { &*o }.options.join.skin_depth, SkinDepth::Model);
        unsafe { shapemend_options_free(o) };
    }

    #[test]
    fn bad_keys_types_and_values_are_refused_without_change() {
        let o = new_options();
        let set_int = |key, value| unsafe { shapemend_options_set_int(o, key, value) };
        let set_float = |key, value| unsafe { shapemend_options_set_float(o, key, value) };
        for (key, value) in [
            (SHAPEMEND_OPT_THREADS, -1),
            (SHAPEMEND_OPT_THREADS, MAX_THREADS as i64 + 1),
            (SHAPEMEND_OPT_INFER_ITERATIONS, 0),
            (SHAPEMEND_OPT_INFER_ITERATIONS, MAX_ITERATIONS as i64 + 1),
            (SHAPEMEND_OPT_TTT_ITERATIONS, -5),
            (SHAPEMEND_OPT_POINTS_PER_ITERATION, 0),
            (SHAPEMEND_OPT_POINTS_PER_ITERATION, 1),
            (SHAPEMEND_OPT_GRID_RESOLUTION, 7),
            (
                SHAPEMEND_OPT_GRID_RESOLUTION,
                MAX_GRID_RESOLUTION as i64 + 1,
            ),
            (SHAPEMEND_OPT_UP_AXIS, 3),
            (SHAPEMEND_OPT_UP_AXIS, -1),
            (SHAPEMEND_OPT_SAMPLE_COUNT, 1),
            (SHAPEMEND_OPT_JOIN_FRACTURE, 2),
            (SHAPEMEND_OPT_KEEP_ALL_PIECES, -1),
            (SHAPEMEND_OPT_TTT_ALPHA, 1),
            (0, 1),
            (SHAPEMEND_OPT_TTT_EARLY_STOP, 3),
            (SHAPEMEND_OPT_INFER_STARTS, -1),
            (SHAPEMEND_OPT_INFER_STARTS, MAX_INFER_STARTS as i64 + 1),
            (SHAPEMEND_OPT_TTT_JOINED_LABELS, 2),
            (14, 1),
            (99, 1),
            (u32::MAX, 1),
        ] {
            assert_eq!(
                set_int(key, value),
                SHAPEMEND_ERR_INVALID_ARGUMENT,
                "key {key} value {value}"
            );
        }
        for (key, value) in [
            (SHAPEMEND_OPT_TTT_ALPHA, f64::NAN),
            (SHAPEMEND_OPT_TTT_ALPHA, -0.1),
            (SHAPEMEND_OPT_CLEARANCE, f64::INFINITY),
            (SHAPEMEND_OPT_CLEARANCE, 1e300),
            (SHAPEMEND_OPT_INFER_LEARNING_RATE, 0.0),
            (SHAPEMEND_OPT_TTT_LEARNING_RATE, MAX_LEARNING_RATE * 2.0),
            (SHAPEMEND_OPT_THREADS, 1.0),
            (SHAPEMEND_OPT_SEED, 1.0),
            (SHAPEMEND_OPT_JOIN_SKIN_DEPTH, f64::NAN),
            (SHAPEMEND_OPT_JOIN_SKIN_DEPTH, 1e300),
            (105, 1.0),
        ] {
            assert_eq!(
                set_float(key, value),
                SHAPEMEND_ERR_INVALID_ARGUMENT,
                "key {key} value {value}"
            );
        }
        assert_eq!(unsafe { &*o }.options, RestoreOptions::default());
        assert_eq!(
            unsafe { shapemend_options_set_int(null_mut(), SHAPEMEND_OPT_SEED, 1) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(
            unsafe { shapemend_options_set_float(null_mut(), SHAPEMEND_OPT_CLEARANCE, 1.0) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        unsafe { shapemend_options_free(o) };
    }
}
