"""The test suite's CPU time by test ID, from the JSON lines ``ADRC_TEST_CPU=FILE`` writes.

    python scripts/test_cpu.py AFTER.jsonl [--before BEFORE.jsonl] [--top 25]

Prints the total, the longest tests and the cost by file; with ``--before``, the tests both
runs have (by ID) side by side: their CPU before and after and the ratio, and the IDs only one
run has. ``make test-cpu`` runs the suite with the log and this report.
"""

import argparse
import collections
import json
import sys


def read(path):
    """{test ID: CPU seconds}; a test run twice (a rerun) keeps its last time."""
    times = {}
    with open(path) as fh:
        for line in fh:
            if line.strip():
                row = json.loads(line)
                times[row["test"]] = row["cpu_s"]
    return times


def by_file(times):
    files = collections.Counter()
    for test, cpu_s in times.items():
        files[test.split("::")[0]] += cpu_s
    return files


def main(argv=None):
    ap = argparse.ArgumentParser(prog="scripts/test_cpu.py", description=__doc__.splitlines()[0])
    ap.add_argument("after", help="JSON lines of the run to report")
    ap.add_argument("--before", help="JSON lines of an earlier run to compare by test ID")
    ap.add_argument("--top", type=int, default=25, help="longest tests listed (default 25)")
    args = ap.parse_args(argv)
    after = read(args.after)
    print(f"{len(after)} tests, {sum(after.values()):.1f} CPU s")
    print(f"\nlongest {args.top}:")
    for test, cpu_s in sorted(after.items(), key=lambda kv: -kv[1])[:args.top]:
        print(f"  {cpu_s:7.1f}  {test}")
    print("\nby file:")
    for path, cpu_s in by_file(after).most_common(args.top):
        print(f"  {cpu_s:7.1f}  {path}")
    if args.before:
        before = read(args.before)
        common = sorted(set(before) & set(after))
        b, a = sum(before[t] for t in common), sum(after[t] for t in common)
        print(f"\n{len(common)} test IDs in both runs: before {b:.1f} CPU s, after {a:.1f} CPU s, "
              f"after / before = {a / b:.3f}" if b else "\nno test ID in both runs")
        print(f"only before: {len(set(before) - set(after))} tests, "
              f"{sum(before[t] for t in set(before) - set(after)):.1f} CPU s; only after: "
              f"{len(set(after) - set(before))} tests, "
              f"{sum(after[t] for t in set(after) - set(before)):.1f} CPU s")
        moved = sorted(common, key=lambda t: after[t] - before[t])
        print("\nlargest changes (after - before):")
        for test in moved if len(moved) <= 20 else moved[:10] + moved[-10:]:
            print(f"  {before[test]:7.1f} -> {after[test]:7.1f}  {test}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
