"""Peer for benches/winding.rs: trimesh's ray-parity inside test.

Usage: winding_trimesh.py MESH.raw POINTS.raw COUNT REPS [MASK_OUT]

Times building `trimesh.Trimesh(vertices, faces)` plus `.contains(points[:COUNT])` (a fresh mesh
each run, so the ray intersector's acceleration structure is built every time, as shapemend's
BVH is) and prints `SECONDS=<median>`. With MASK_OUT, writes the inside mask of the last run as
one byte per point, for the bench to measure agreement.
"""
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from raw import read_mesh, read_points  # noqa: E402


def main():
    mesh_path, points_path, count, reps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    mask_out = sys.argv[5] if len(sys.argv) > 5 else None
    vertices, faces = read_mesh(mesh_path)
    points = read_points(points_path)[:count].astype(np.float64)
    vertices = vertices.astype(np.float64)
    faces = faces.astype(np.int64)

    def run():
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces)
        return mesh.contains(points)

    # Warm-up on a few points: first-call costs (lazy imports, rtree set-up code paths) only.
    trimesh.Trimesh(vertices=vertices, faces=faces).contains(points[:16])
    times = []
    inside = None
    for _ in range(max(reps, 1)):
        start = time.perf_counter()
        inside = run()
        times.append(time.perf_counter() - start)
    if mask_out:
        np.asarray(inside, dtype=np.uint8).tofile(mask_out)
    print(f"POINTS={len(points)}")
    print(f"RAY_ENGINE={type(trimesh.Trimesh(vertices=vertices, faces=faces).ray).__module__}")
    print(f"SECONDS={statistics.median(times)}")


if __name__ == "__main__":
    main()
