"""Peer for benches/marching_cubes.rs: scikit-image's measure.marching_cubes on the same field.

usage: mc_skimage.py FIELD OX,OY,OZ SPACING OUT_MESH REPS
FIELD holds u64 nx, ny, nz and then little-endian f32 values, x-fastest. Prints SECONDS=<median>
and writes the mesh (world coordinates, x y z) in the raw layout of benches/common/mod.rs.
"""
import statistics
import sys
import time

import numpy as np
from skimage import measure


def read_field(path):
    with open(path, "rb") as f:
        nx, ny, nz = (int(n) for n in np.frombuffer(f.read(24), dtype="<u8"))
        values = np.fromfile(f, dtype="<f4")
    # x-fastest storage is C order with shape (nz, ny, nx).
    return values.reshape(nz, ny, nx)


def write_mesh(path, vertices, faces):
    with open(path, "wb") as f:
        f.write(np.array([len(vertices), len(faces)], dtype="<u8").tobytes())
        f.write(np.ascontiguousarray(vertices, dtype="<f4").tobytes())
        f.write(np.ascontiguousarray(faces, dtype="<u4").tobytes())


def main():
    field_path, origin, spacing, out_path, reps = sys.argv[1:6]
    origin = np.array([float(c) for c in origin.split(",")])
    spacing, reps = float(spacing), int(reps)
    volume = read_field(field_path)
    run = lambda: measure.marching_cubes(volume, level=0.0, method="lewiner")
    result = run()  # warm-up, as the Rust side does
    times = []
    for _ in range(max(reps, 1)):
        start = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - start)
    vertices, faces = result[0], result[1]
    # Array axes are (z, y, x): reverse them into x, y, z, then place in the world.
    world = vertices[:, ::-1] * spacing + origin
    write_mesh(out_path, world, faces)
    print(f"SECONDS={statistics.median(times)}")


if __name__ == "__main__":
    main()
