//! Replays the fuzzers' kept inputs through the fuzz targets' own code path, so a loader bug
//! the fuzzers once found stays fixed without anyone running a fuzzer.
//!
//! Inputs: every file in `fuzz/corpus/<target>/` (the seeds and what the fuzzers kept) and in
//! `fuzz/regressions/<target>/` (inputs that crashed, kept once fixed). Errors are fine; a
//! panic is a failure. A folder that is absent is skipped with a message.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

#[path = "../fuzz/src/lib.rs"]
mod harness;

const FUZZ_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz");

/// The files of `folder`, sorted, or `None` (with a message) when it is absent.
fn inputs(folder: &Path) -> Option<Vec<PathBuf>> {
    let Ok(entries) = std::fs::read_dir(folder) else {
        println!("skipping {}: no such folder", folder.display());
        return None;
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    Some(files)
}

/// Runs every input of every target under `kind` ("corpus" or "regressions"), naming each
/// one that panics.
fn replay(kind: &str) {
    let mut failures = Vec::new();
    let mut replayed = 0;
    for (name, target) in harness::TARGETS {
        let Some(files) = inputs(&Path::new(FUZZ_DIR).join(kind).join(name)) else {
            continue;
        };
        for file in files {
            let data = std::fs::read(&file).expect("a listed input is readable");
            if catch_unwind(AssertUnwindSafe(|| target.run(&data))).is_err() {
                failures.push(file.display().to_string());
            }
            replayed += 1;
        }
    }
    println!("replayed {replayed} {kind} inputs");
    assert!(failures.is_empty(), "inputs that panic: {failures:#?}");
}

#[test]
fn corpus_inputs_do_not_panic() {
    replay("corpus");
}

#[test]
fn fixed_crashes_stay_fixed() {
    replay("regressions");
}

/// The seeds are valid files: if a format change made them invalid, the fuzzers would stop at
/// the first check and this names the seeds to regenerate (`python3 fuzz/make_seeds.py`).
#[test]
fn seeds_are_accepted_by_their_loaders() {
    let mut rejected = Vec::new();
    for (name, target) in harness::TARGETS {
        let Some(files) = inputs(&Path::new(FUZZ_DIR).join("corpus").join(name)) else {
            continue;
        };
        let seeds: Vec<_> = files
            .into_iter()
            .filter(|f| {
                f.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("seed-"))
            })
            .collect();
        assert!(!seeds.is_empty(), "the {name} corpus has no seed-* file");
        for seed in seeds {
            let data = std::fs::read(&seed).expect("a listed seed is readable");
            if !target.accepts(&data) {
                rejected.push(seed.display().to_string());
            }
        }
    }
    assert!(
        rejected.is_empty(),
        "seeds their loader rejects: {rejected:#?}"
    );
}

/// Random programs for the call-sequence target, without coverage guidance: a few hundred in
/// every test run, and as many as fit in `SHAPEMEND_FUZZ_SECONDS` seconds when that is set
/// (`SHAPEMEND_FUZZ_SECONDS=600 cargo test --release --test fuzz_corpus random -- --nocapture`).
/// A program that breaks a promise of the C API panics and is printed as hex, to be kept in
/// `fuzz/regressions/api_sequence/` once fixed.
#[test]
fn random_api_sequences_keep_the_contract() {
    let seconds: Option<u64> = std::env::var("SHAPEMEND_FUZZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok());
    let start = std::time::Instant::now();
    let mut state = 0x5eed_u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as u8
    };
    let mut executions = 0u64;
    loop {
        let length = 8 + usize::from(next()) % 120;
        // Programs start by making handles often enough to reach the job states.
        let mut program: Vec<u8> = vec![0, 0, 4, 0, 0, 6, 0, 0, 8, 0, 0, 0];
        if next() % 4 == 0 {
            program.clear();
        }
        program.extend((0..length).map(|_| next()));
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            harness::TARGETS
                .iter()
                .find(|(name, _)| *name == "api_sequence")
                .expect("the target exists")
                .1
                .run(&program)
        }));
        executions += 1;
        if outcome.is_err() {
            let hex: String = program.iter().map(|b| format!("{b:02x}")).collect();
            panic!("program {hex} broke the contract (after {executions} executions)");
        }
        let done = match seconds {
            Some(limit) => start.elapsed().as_secs() >= limit,
            None => executions >= 300,
        };
        if done {
            break;
        }
    }
    println!(
        "{executions} random call sequences in {:.1} s, {} stages completed",
        start.elapsed().as_secs_f64(),
        harness::stages_completed()
    );
}
