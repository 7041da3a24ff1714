#!/usr/bin/env python3
"""Builds the tables of the models shipped now from the evaluation runs that made their rows.

    python3 docs/eval/shipped/merge.py        (from the repository root)

Each class's model changed in a different stop, and `shapemend eval` is deterministic for a
build, so only the rows of a changed model were rerun; this script stacks those runs in order
(a later source replaces an earlier one's row of the same data set, class, object and method)
and writes dataset1.csv, dataset2.csv and real.csv here, with the union of the sources' columns
(a column a source did not have is left empty). `python3 models/tables.py
docs/eval/shipped/dataset1.csv` prints the tables of models/README.md; README.md here says which
run each row comes from.
"""
import csv
import os

HERE = os.path.dirname(os.path.abspath(__file__))
EVAL = os.path.dirname(HERE)

# (output, [(source csv relative to docs/eval, which rows: a predicate on the row)]), in order.
ALL = lambda row: True
OURS = lambda row: row["method"].startswith("ours")
SOURCES = {
    "dataset1.csv": [
        ("stop20/dataset1/shipped.csv", ALL),
        ("stop21/bottle-large-break-dataset1/eval.csv", OURS),
        ("stop21/cup/eval.csv", lambda row: row["dataset"] == "dataset1"),
        ("stop22/cup-large-break/eval.csv", lambda row: row["dataset"] == "dataset1" and OURS(row)),
        ("stop23/cup-2-threads-proc/eval.csv", lambda row: row["dataset"] == "dataset1" and OURS(row)),
        ("stop24/joined-labels-dataset1/eval.csv", OURS),
        ("stop28/dataset1/eval.csv", OURS),
    ],
    "dataset2.csv": [
        ("stop20/dataset2/shipped.csv", ALL),
        ("stop21/bottle-large-break-dataset2/eval.csv", OURS),
        ("stop21/cup/eval.csv", lambda row: row["dataset"] == "dataset2"),
        ("stop22/cup-large-break/eval.csv", lambda row: row["dataset"] == "dataset2" and OURS(row)),
        ("stop23/cup-2-threads-proc/eval.csv", lambda row: row["dataset"] == "dataset2" and OURS(row)),
        ("stop24/joined-labels-dataset2/eval.csv", OURS),
        ("stop28/dataset2/eval.csv", OURS),
    ],
    "real.csv": [
        ("stop21/real-shipped.csv", ALL),
        ("stop22/real-cups-large-break/eval.csv", OURS),
        ("stop23/cup-2-threads-real/eval.csv", OURS),
        ("stop24/joined-labels-real/eval.csv", OURS),
        ("stop28/real/eval.csv", OURS),
    ],
}
KEY = ("dataset", "class", "object", "method")


def merge(sources):
    columns, rows = [], {}
    for path, keep in sources:
        with open(os.path.join(EVAL, path), newline="") as file:
            reader = csv.DictReader(file)
            columns += [c for c in reader.fieldnames if c not in columns]
            for row in reader:
                if not keep(row):
                    continue
                # Methods that are not this stack's (a join variant of an experiment) stay out.
                if "," not in row["method"]:
                    rows[tuple(row[k] for k in KEY)] = row
    return columns, list(rows.values())


def main():
    for output, sources in SOURCES.items():
        columns, rows = merge(sources)
        with open(os.path.join(HERE, output), "w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=columns, restval="", lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
        print(f"{output}: {len(rows)} rows from {len(sources)} runs")


if __name__ == "__main__":
    main()
