"""Peer for benches/chamfer.rs: Chamfer distance with scipy's cKDTree on the same point sets.

usage: chamfer_scipy.py A_POINTS B_POINTS OUT_VALUE REPS
Builds a tree on each set, queries both ways, takes the mean squared distance each way and sums
(METHOD.md section 7). Prints SECONDS=<median> and writes the Chamfer value to OUT_VALUE.
"""
import statistics
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from raw import read_points


def chamfer(a, b):
    d_ab, _ = cKDTree(b).query(a, k=1)
    d_ba, _ = cKDTree(a).query(b, k=1)
    return np.mean(d_ab.astype(np.float64) ** 2) + np.mean(d_ba.astype(np.float64) ** 2)


def main():
    path_a, path_b, out_path, reps = sys.argv[1:5]
    # float64 like the Rust side's recomputed distances; the coordinates are the same f32 values.
    a = read_points(path_a).astype(np.float64)
    b = read_points(path_b).astype(np.float64)
    value = chamfer(a, b)  # warm-up, as the Rust side does
    times = []
    for _ in range(max(int(reps), 1)):
        start = time.perf_counter()
        value = chamfer(a, b)
        times.append(time.perf_counter() - start)
    with open(out_path, "w") as f:
        f.write(f"{float(value)!r}\n")
    print(f"SECONDS={statistics.median(times)}")


if __name__ == "__main__":
    main()
