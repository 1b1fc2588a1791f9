"""Summary tables and targets of the arms fault campaign, from a sweep's results.csv (issue 11).

    python scripts/arms_campaign_summary.py results/sweeps/arms_fault_campaign_quick [--dest docs/campaigns/arms/summary.md]

Writes summary.md (default: OUT/report/summary.md) with ppgeneric.report.arms and prints it.
"""

from __future__ import annotations

import argparse

from ppgeneric.report.arms import write_arms_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the sweep's output folder (with results.csv)")
    ap.add_argument("--dest", help="where to write summary.md (default: OUT/report/summary.md)")
    args = ap.parse_args()
    path = write_arms_summary(args.out, args.dest)
    print(path.read_text())
    print(f"written: {path}")


if __name__ == "__main__":
    main()
