#!/usr/bin/env python3
"""Compact tables of models/README.md from the eval.csv files `shapemend eval` writes.

    python3 models/tables.py docs/eval/shipped/dataset1.csv [--variant "skin 0.05"] [--classes mug,vase]

Prints, per data set of the file, CD x1e-4 at 30k points (mean / median over objects) of the
complete shape (C) and the restoration (R) for the DeepSDF-style baseline, DeepMend, ours w/o
and w/ TTT (a method a class has no model for shows "– (n)"), and how often
TTT lowered R (at 2000 points, as eval.md counts it, and at 30k, where a near tie is resolved);
with --variant, the same two rows of ours under that label suffix beside them, and
the join metrics of every ours method; where the file has the complete_beyond_domain column, which
objects the model frame holds and C over those. Failed or skipped rows are counted, never averaged.
"""
import argparse
import csv
import statistics
from collections import defaultdict

BASE, DEEPMEND, WITHOUT, WITH = "DeepSDF-style", "DeepMend", "ours w/o TTT", "ours w/ TTT"
BEYOND = 1e-3  # BEYOND_DOMAIN_THRESHOLD of src/bin/shapemend/eval/report.rs


def mean_median(values):
    if not values:
        return "–"
    return f"{statistics.mean(values):.2f} / {statistics.median(values):.2f}"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("csv")
    parser.add_argument("--variant", help="label suffix of a join variant, e.g. 'skin 0.05'")
    parser.add_argument("--classes", help="only these classes, comma-separated (e.g. the issue's five)")
    args = parser.parse_args()
    rows = list(csv.DictReader(open(args.csv)))
    if args.classes:
        wanted = args.classes.split(",")
        rows = [row for row in rows if row["class"] in wanted]
    methods = [BASE, DEEPMEND, WITHOUT, WITH]
    if args.variant:
        methods += [f"{WITHOUT}, {args.variant}", f"{WITH}, {args.variant}"]
    by = defaultdict(dict)  # (dataset, class, object) -> method -> row
    for row in rows:
        by[(row["dataset"], row["class"], row["object"])][row["method"]] = row
    datasets = sorted({key[0] for key in by})
    for dataset in datasets:
        classes = []
        for key in by:
            if key[0] == dataset and key[1] not in classes:
                classes.append(key[1])
        print(f"\n{dataset}: CD x1e-4 at 30k points, mean / median (failed restores in parentheses)\n")
        header = ["class", "objects"]
        header += [f"C {m}" for m in methods] + [f"R {m}" for m in methods]
        header += ["TTT better on R (2000 / 30k points)"]
        if args.variant:
            header += ["skin better on R w/ TTT"]
        print("| " + " | ".join(header) + " |")
        print("|---|" + "---:|" * (len(header) - 1))
        for cls in classes + ["all"]:
            keys = [k for k in by if k[0] == dataset and (cls == "all" or k[1] == cls)]
            cells = [cls, str(len(keys))]
            for part in ["cd_complete_dense_e4", "cd_restoration_dense_e4"]:
                for m in methods:
                    values, failed = [], 0
                    for k in keys:
                        row = by[k].get(m)
                        if row is None or row["status"] != "ok" or row[part] == "":
                            failed += 1
                        else:
                            values.append(float(row[part]))
                    cells.append(mean_median(values) + (f" ({failed})" if failed else ""))

            def better(a, b):
                wins = wins_dense = total = 0
                for k in keys:
                    ra, rb = by[k].get(a), by[k].get(b)
                    if ra and rb and ra["status"] == rb["status"] == "ok":
                        total += 1
                        wins += float(ra["cd_restoration_e4"]) < float(rb["cd_restoration_e4"])
                        wins_dense += (float(ra["cd_restoration_dense_e4"])
                                       < float(rb["cd_restoration_dense_e4"]))
                return f"{wins} / {wins_dense} of {total}"

            cells.append(better(WITH, WITHOUT))
            if args.variant:
                cells.append(better(f"{WITH}, {args.variant}", WITH))
            print("| " + " | ".join(cells) + " |")
        print(f"\n{dataset}: join metrics, mean over objects (overlap %, interface mean / p95 % of "
              "the longest side, artefacts %, one watertight piece)\n")
        print("| class | method | overlap % | interface mean % | interface p95 % | artefacts % | one watertight piece |")
        print("|---|---|---:|---:|---:|---:|---:|")
        for cls in classes + ["all"]:
            keys = [k for k in by if k[0] == dataset and (cls == "all" or k[1] == cls)]
            for m in methods[1:]:
                got = [by[k][m] for k in keys if m in by[k] and by[k][m]["overlap"] != ""]
                if not got:
                    continue
                pct = lambda f: f"{100 * statistics.mean(float(r[f]) for r in got):.2f}"
                one = sum(r["pieces"] == "1" and r["watertight"] == "true" for r in got)
                print(f"| {cls} | {m} | {pct('overlap')} | {pct('interface_mean')} | "
                      f"{pct('interface_p95')} | {pct('artefact_score')} | {one} of {len(got)} |")
        if "complete_beyond_domain" not in rows[0]:
            continue
        print(f"\n{dataset}: objects whose true C reaches past the model domain in F's frame "
              f"(more than {100 * BEYOND:.1f} % of its surface outside), and C x1e-4 at 30k points "
              "(mean / median) over the objects inside\n")
        print("| class | beyond | share of C beyond, mean % | " +
              " | ".join(f"C {m}, inside" for m in methods) + " |")
        print("|---|---:|---:|" + "---:|" * len(methods))
        for cls in classes + ["all"]:
            keys = [k for k in by if k[0] == dataset and (cls == "all" or k[1] == cls)]
            # Rows of runs before the column have it empty: such objects are left out here.
            share = {k: next((float(r["complete_beyond_domain"]) for r in by[k].values()
                              if r.get("complete_beyond_domain", "") != ""), None) for k in keys}
            share = {k: s for k, s in share.items() if s is not None}
            keys = list(share)
            beyond = [s for s in share.values() if s > BEYOND]
            cells = [cls, f"{len(beyond)} of {len(keys)}",
                     f"{100 * statistics.mean(beyond):.1f}" if beyond else "–"]
            for m in methods:
                values = [float(by[k][m]["cd_complete_dense_e4"]) for k in keys
                          if share[k] <= BEYOND and m in by[k] and by[k][m]["status"] == "ok"
                          and by[k][m]["cd_complete_dense_e4"] != ""]
                cells.append(mean_median(values))
            print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
