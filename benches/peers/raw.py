"""Readers for the raw arrays the bench binaries write (see benches/common/mod.rs)."""
import numpy as np


def read_mesh(path):
    with open(path, "rb") as f:
        nv, nt = np.frombuffer(f.read(16), dtype="<u8")
        v = np.frombuffer(f.read(int(nv) * 12), dtype="<f4").reshape(-1, 3)
        t = np.frombuffer(f.read(int(nt) * 12), dtype="<u4").reshape(-1, 3)
    return v, t


def read_points(path):
    with open(path, "rb") as f:
        (n,) = np.frombuffer(f.read(8), dtype="<u8")
        return np.frombuffer(f.read(int(n) * 12), dtype="<f4").reshape(-1, 3)
