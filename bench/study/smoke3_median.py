#!/usr/bin/env python3
"""Median and range over several `iterfx-bench smoke3 -o DIR` runs, as Markdown tables.

    python3 bench/study/smoke3_median.py DIR1 DIR2 DIR3 ...

The bench is deterministic: every run gives the same residuals and errors (checked here;
a mismatch is an error), so only the times differ. Each time is printed as the median of
the runs with their minimum and maximum, the figures docs/BENCHMARKS.md quotes.
"""
import csv
import statistics
import sys


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def same(runs, keys, fields):
    for rows in runs[1:]:
        for a, b in zip(runs[0], rows):
            for k in keys + fields:
                if a[k] != b[k]:
                    sys.exit(f"{k} differs between runs: {a[k]} / {b[k]} ({[a[x] for x in keys]})")


def spread(values, scale, fmt):
    v = sorted(float(x) * scale for x in values)
    return f"{fmt.format(statistics.median(v))} ({fmt.format(v[0])}–{fmt.format(v[-1])})"


def main(dirs):
    if len(dirs) < 2:
        sys.exit("usage: smoke3_median.py DIR DIR [DIR ...]")
    sweeps = [read(f"{d}/smoke3_sweeps.csv") for d in dirs]
    if len({len(r) for r in sweeps}) != 1:
        sys.exit("the runs have different sweep rows")
    same(sweeps, ["start", "solver", "iterations"], ["residual", "velocity_error"])
    print(f"Median (min–max) of {len(dirs)} runs.\n")
    print("| start | solver | sweeps / iterations | residual | velocity error | ms per projection |")
    print("|---|---|---:|---:|---:|---:|")
    for i, r in enumerate(sweeps[0]):
        ms = spread([s[i]["seconds"] for s in sweeps], 1e3, "{:.1f}")
        print(
            f"| {r['start']} | {r['solver']} | {r['iterations']} | {float(r['residual']):.2e} "
            f"| {100 * float(r['velocity_error']):.2f} % | {ms} |"
        )
    runs = [read(f"{d}/smoke3_runs.csv") for d in dirs]
    if len({len(r) for r in runs}) != 1:
        sys.exit("the runs have different full-run rows")
    same(runs, ["setting"], ["velocity_error", "particle_offset_rms", "residual_mean"])
    print()
    print(
        "| setting | bases (active, mean) | iterations / frame | residual | velocity error "
        "| particle offset RMS | s / frame | buoyancy s | transport s | particles s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for i, r in enumerate(runs[0]):
        col = lambda k: [s[i][k] for s in runs]  # noqa: E731
        med = lambda k: statistics.median(float(x) for x in col(k))  # noqa: E731
        print(
            f"| {r['setting']} | {r['bases']} ({float(r['active_mean']):.0f}) "
            f"| {float(r['iterations_mean']):.1f} | {float(r['residual_mean']):.1e} "
            f"| {100 * float(r['velocity_error']):.1f} % | {float(r['particle_offset_rms']):.2e} "
            f"| {spread(col('seconds_per_frame'), 1, '{:.3f}')} "
            f"| {spread(col('buoyancy_s'), 1, '{:.3f}')} "
            f"| {med('basis_advection_s'):.3f} | {med('particle_advection_s'):.3f} |"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
