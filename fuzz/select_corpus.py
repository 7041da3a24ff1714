#!/usr/bin/env python3
"""Keeps a small corpus for one fuzz target: the seeds plus the fuzzer's finds that add the most
coverage, at most 50 files and 200 KiB in all (what the repository keeps per target).

libFuzzer's merge records which coverage features every input reaches; the inputs are then
chosen greedily, each time the one adding the most features not yet covered.

    python3 fuzz/select_corpus.py TARGET WORK_DIR [WORK_DIR...]

TARGET is a fuzz target name (built with `cargo +nightly fuzz build`), WORK_DIRs hold what the
fuzzer kept (the first corpus directory given to `cargo fuzz run`). fuzz/corpus/TARGET/ is
rewritten: seed-* files stay, every other file is replaced by the selection.
"""

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile

FUZZ = os.path.dirname(os.path.abspath(__file__))
BINARY = os.path.join(FUZZ, "target", "x86_64-unknown-linux-gnu", "release")
MAX_FILES = 50
MAX_BYTES = 200 * 1024


def features_by_file(target, seeds, candidates):
    """Runs libFuzzer's merge over seeds and candidates and returns {path: set(features)}."""
    with tempfile.TemporaryDirectory() as scratch:
        control = os.path.join(scratch, "control")
        out = os.path.join(scratch, "out")
        inputs = os.path.join(scratch, "inputs")
        os.makedirs(out)
        os.makedirs(inputs)
        for path in seeds + candidates:
            # Seeds first: hard links keep the names traceable.
            os.link(path, os.path.join(inputs, "%06d" % len(os.listdir(inputs))))
        subprocess.run(
            [os.path.join(BINARY, target), "-merge=1", "-merge_control_file=" + control,
             "-timeout=10", "-rss_limit_mb=2048", out, inputs],
            check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=dict(os.environ, RAYON_NUM_THREADS="1"))
        with open(control) as f:
            lines = f.read().splitlines()
        count = int(lines[0])
        names = lines[2:2 + count]
        originals = seeds + candidates
        by_name = {os.path.join(inputs, "%06d" % i): originals[i] for i in range(len(originals))}
        result = {}
        for line in lines[2 + count:]:
            parts = line.split()
            if parts and parts[0] == "FT":
                result[by_name[names[int(parts[1])]]] = set(parts[2:])
        return result


def main():
    target, work_dirs = sys.argv[1], sys.argv[2:]
    corpus = os.path.join(FUZZ, "corpus", target)
    seeds = sorted(os.path.join(corpus, n) for n in os.listdir(corpus) if n.startswith("seed-"))
    candidates = sorted(
        os.path.join(d, n) for d in work_dirs + [corpus] for n in os.listdir(d)
        if not n.startswith("seed-") and os.path.getsize(os.path.join(d, n)) > 0)
    features = features_by_file(target, seeds, candidates)
    covered = set().union(*(features.get(s, set()) for s in seeds))
    chosen, size = [], sum(os.path.getsize(s) for s in seeds)
    pool = {p: f for p, f in features.items() if p not in seeds}
    while len(seeds) + len(chosen) < MAX_FILES and pool:
        best = max(pool, key=lambda p: (len(pool[p] - covered), -os.path.getsize(p)))
        gain = len(pool.pop(best) - covered)
        if gain == 0:
            break
        if size + os.path.getsize(best) > MAX_BYTES:
            continue
        chosen.append((best, open(best, "rb").read()))
        covered |= features[best]
        size += os.path.getsize(best)
    for name in os.listdir(corpus):
        if not name.startswith("seed-"):
            os.remove(os.path.join(corpus, name))
    for _, data in chosen:
        with open(os.path.join(corpus, hashlib.sha1(data).hexdigest()), "wb") as f:
            f.write(data)
    total = set().union(*features.values()) if features else set()
    print("%s: %d seeds + %d chosen, %d bytes, %d of %d features" % (
        target, len(seeds), len(chosen), size, len(covered), len(total)))


if __name__ == "__main__":
    main()
