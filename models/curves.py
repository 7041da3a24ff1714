#!/usr/bin/env python3
"""Learning curves of training runs, from their logs: CSV + PNG.

    python3 models/curves.py OUT_PREFIX NAME=LOG [NAME=LOG ...]
    python3 models/curves.py OUT_PREFIX --append NAME=LOG [...]   # keep OUT_PREFIX.csv's runs

Reads the lines `shapemend train` prints ("epoch N: loss L (T s)" and "epoch N: validation
... (C c, R r; T s)"), writes OUT_PREFIX.csv (run, epoch, step, seconds, loss, validation CD(C)
and CD(R) x1e-4) and OUT_PREFIX.png (validation CD(C) and CD(R) against minutes). Steps are
epochs x steps per epoch, given per run as NAME=LOG:STEPS_PER_EPOCH (default 32: 256 shapes,
8 per step). Needs matplotlib.
"""
import csv
import re
import sys

LOSS = re.compile(r"epoch (\d+): loss ([0-9.]+) \(([0-9.]+) s\)")
VALIDATION = re.compile(
    r"epoch (\d+): validation [^ ]+ ([0-9.]+) ×1e-4 \(C ([0-9.]+), R ([0-9.]+); ([0-9.]+) s\)"
)


def parse(path):
    rows = {}
    text = open(path, encoding="utf-8", errors="replace").read().replace("\r", "\n")
    for line in text.split("\n"):
        if m := VALIDATION.search(line):
            epoch = int(m.group(1))
            row = rows.setdefault(epoch, {})
            row.update(val_c=float(m.group(3)), val_r=float(m.group(4)), seconds=float(m.group(5)))
        elif m := LOSS.search(line):
            epoch = int(m.group(1))
            row = rows.setdefault(epoch, {})
            row.update(loss=float(m.group(2)))
            row.setdefault("seconds", float(m.group(3)))
    return rows


def read_csv(path):
    """The runs of an earlier OUT_PREFIX.csv, in the form parse() gives, in file order."""
    runs = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            name, epoch = r["run"], int(r["epoch"])
            rows, _ = runs.setdefault(name, ({}, int(r["step"]) // max(epoch, 1)))
            row = rows.setdefault(epoch, {})
            for key, column in [("seconds", "seconds"), ("loss", "loss"),
                                ("val_c", "val_cd_complete_e4"), ("val_r", "val_cd_restoration_e4")]:
                if r[column] != "":
                    row[key] = float(r[column])
    return [(name, rows, steps) for name, (rows, steps) in runs.items()]


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    prefix = sys.argv[1]
    specs = sys.argv[2:]
    runs = []
    if specs and specs[0] == "--append":
        specs = specs[1:]
        runs = read_csv(prefix + ".csv")
    for spec in specs:
        name, _, rest = spec.partition("=")
        path, _, steps = rest.partition(":")
        runs.append((name, parse(path), int(steps or 32)))
    with open(prefix + ".csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "epoch", "step", "seconds", "loss", "val_cd_complete_e4", "val_cd_restoration_e4"])
        for name, rows, steps in runs:
            for epoch in sorted(rows):
                r = rows[epoch]
                w.writerow([name, epoch, epoch * steps, r.get("seconds", ""), r.get("loss", ""),
                            r.get("val_c", ""), r.get("val_r", "")])
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(12, 7))
    colours = plt.get_cmap("tab20").colors  # more runs than the default cycle's 10 colours
    lines = ["-", "--", ":"]  # and more runs than its 20: the line style tells the rest apart
    for index, (name, rows, _) in enumerate(runs):
        points = [(r["seconds"] / 60, r["val_c"], r["val_r"]) for _, r in sorted(rows.items()) if "val_c" in r]
        if not points:
            continue
        minutes, c, rr = zip(*points)
        style = dict(marker="o", markersize=3, label=name, color=colours[index % len(colours)],
                     linestyle=lines[(index // len(colours)) % len(lines)])
        axes[0].plot(minutes, c, **style)
        axes[1].plot(minutes, rr, **style)
    for ax, title in zip(axes, ["validation CD(C) ×1e-4", "validation CD(R) ×1e-4 (joined)"]):
        ax.set_title(title)
        ax.set_xlabel("minutes (1 thread)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    # One legend under both plots: inside either it covered the curves.
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.2, 1, 1))
    fig.savefig(prefix + ".png", dpi=100)


if __name__ == "__main__":
    main()
