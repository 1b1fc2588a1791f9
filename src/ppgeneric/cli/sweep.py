"""``ppgeneric sweep SWEEP``: a robustness campaign on Dask, resumable."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..api import run_sweep
from ..campaigns.engine import tls_security
from ..campaigns.sweep import expand, load_sweep
from ..campaigns.sweep_runs import SweepRun
from ..scenario.locate import find_scenario


def _print_outcome(run: SweepRun) -> None:
    counts: dict[str, int] = {}
    for s in run.ran.values():
        counts[s] = counts.get(s, 0) + 1
    ran = ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "nothing"
    rate = ""
    if run.ran and run.elapsed_s > run.startup_s:
        rate = (f" ({60 * len(run.ran) / run.elapsed_s:.1f} cases/min; {60 * len(run.ran) / (run.elapsed_s - run.startup_s):.1f} "
                f"cases/min on {run.workers} worker(s) once the cluster was up after {run.startup_s:.1f} s)")
    print(f"ran {len(run.ran)} case(s) in {run.elapsed_s:.1f} s{rate}: {ran}; {run.skipped} skipped (already done)")
    if run.reruns:
        ids = ", ".join(f"{cid} ({run.ran[cid]})" for cid in sorted(run.reruns))
        print(f"{len(run.reruns)} case(s) run again after their worker died (each recorded once, 'reruns' in its record): {ids}")
    if run.table is not None:
        print(f"table: {run.out / 'results.csv'} ({len(run.table)} rows)   report: {run.out / 'report' / 'report.md'}")
    if run.interrupted:
        print("interrupted: rerun the same command to run the missing cases")


def kept_after_disk_full(args: argparse.Namespace) -> str:
    """What a sweep that hit a full disk kept: its finished case records (for :func:`ppgeneric.cli.main.disk_full_message`)."""
    import json

    from ..campaigns.sweep_runs import finished_ids

    out = Path(args.out) if args.out else Path("results") / "sweeps" / load_sweep(find_scenario(args.sweep)).name
    kept = len(finished_ids(out)) if (out / "cases").is_dir() else 0
    try:
        total = f" of {len(json.loads((out / 'sweep.json').read_text())['cases'])}"
    except (OSError, ValueError, KeyError):
        total = ""
    return (f"{kept}{total} case(s) kept, finished and intact, in {out / 'cases'}; running the same command again resumes: "
            "only the missing cases run")


def cmd_sweep(args: argparse.Namespace) -> int:
    import signal

    path = find_scenario(args.sweep)
    security = tls_security(args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key)  # bad combinations: a clean error
    if args.report_only:
        from ..report.sweep import build_table, write_report

        out = Path(args.out) if args.out else Path("results") / "sweeps" / load_sweep(path).name
        table = build_table(out)
        write_report(out, table)
        print(f"table: {out / 'results.csv'} ({len(table)} rows)   report: {out / 'report' / 'report.md'}")
        return 0
    if args.dry_run:
        exp = expand(load_sweep(path))
        print(exp.describe())
        return 0

    def _term(signum, frame):  # a kill (SIGTERM) stops like Ctrl-C: cancel, write the table, exit
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _term)
    try:
        run = run_sweep(path, args.out, scheduler=args.scheduler, workers=args.workers, max_cases=args.max_cases,
                       retry_failed=args.retry_failed, progress=not args.no_progress, security=security)
    finally:
        signal.signal(signal.SIGTERM, previous)
    _print_outcome(run)
    return 130 if run.interrupted else 0


def add_subparser(subparsers) -> None:
    s = subparsers.add_parser("sweep", help="run a robustness campaign (Monte Carlo sweep) on Dask, resumable")
    s.add_argument("sweep", help="sweep TOML (path, or a name in scenarios/)")
    s.add_argument("--out", help="output folder (default: results/sweeps/<sweep name>); finished cases there are skipped")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler address (tcp://10.0.0.5:8786, or tls://... with the --tls-* options); default: a local cluster")
    s.add_argument("--tls-ca-file", metavar="PEM", help="with --scheduler tls://...: the cluster's CA certificate")
    s.add_argument("--tls-cert", metavar="PEM", help="with --scheduler tls://...: this client's certificate")
    s.add_argument("--tls-key", metavar="PEM", help="with --scheduler tls://...: this client's private key")
    s.add_argument("--workers", type=int, help="local cluster size (default: one worker per CPU)")
    s.add_argument("--max-cases", type=int, help="run at most N of the missing cases, then stop")
    s.add_argument("--retry-failed", action="store_true", help="run again the cases recorded as failed")
    s.add_argument("--dry-run", action="store_true", help="print the case count and exit")
    s.add_argument("--report-only", action="store_true", help="rebuild results.csv and the report from the case files")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)
