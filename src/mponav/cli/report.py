"""``mponav report``: run everything the results rest on and write one self-contained report.

    mponav report [--out DIR] [--seeds N] [--data DIR] [--scheduler local|none|ADDRESS] [--quick]

Writes ``DIR/report.html`` (one file, figures embedded), ``DIR/report.md`` (figures in
``DIR/figures/``) and ``DIR/results.json`` (every per-seed and per-trial number, the paired
tests, the provenance).  What each section reproduces: :mod:`mponav.evaluation.report_build`.
"""

from __future__ import annotations

#: --seeds default: the spread over at least 30 varied trajectories per scenario
DEFAULT_SEEDS = 30
#: --quick: a reduced set for a smoke run (CI)
QUICK_SEEDS = 3


def _seeds(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of seeds, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--seeds must be >= 1, got {n}")
    return n


def add_arguments(p) -> None:
    p.add_argument("--out", "-o", default="mponav-report", metavar="DIR",
                   help="output folder (default ./mponav-report; existing report files in it are replaced)")
    p.add_argument("--seeds", type=_seeds, default=None, metavar="N",
                   help=f"seeds per simulated scenario (default {DEFAULT_SEEDS}; "
                        f"{QUICK_SEEDS} with --quick)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="data directory with the real datasets (default: $MPONAV_DATA, else "
                        "../shared/data next to the project); none found: the section says so")
    p.add_argument("--scheduler", default="local", metavar="local|none|ADDRESS",
                   help="local (default): a Dask LocalCluster, one worker per core "
                        "(pip install 'mponav[cluster]'; serial with a note without Dask); "
                        "none: serial in this process; tcp://HOST:8786: an existing cluster")
    p.add_argument("--workers", type=_seeds, default=None, metavar="N",
                   help="workers of the local cluster (default: one per core)")
    p.add_argument("--quick", action="store_true",
                   help="a reduced set (few seeds, short logs, two BROAD trials) in about two minutes")


def handler(args, ui) -> int:
    from pathlib import Path

    from mponav.errors import ConfigError
    from mponav.evaluation.executor import make_executor
    from mponav.evaluation.report_build import ReportSettings, build_report, write_report

    out = Path(args.out)
    if out.exists() and not out.is_dir():  # said now, not after minutes of running
        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)  # an unwritable place fails here too
    seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    settings = ReportSettings.quick_set(seeds) if args.quick else ReportSettings(seeds=seeds)
    argv = getattr(args, "_argv", None)
    executor = make_executor(args.scheduler, n_workers=args.workers, progress=not ui.quiet,
                             stream=ui.err)
    with executor:
        if executor.note:
            ui.note(executor.note)
        ui.info(f"report: {seeds} seed(s) per scenario{' (quick set)' if args.quick else ''}; "
                f"running on {executor.describe()}")
        results, series = build_report(settings, executor, data=args.data, argv=argv,
                                       log=ui.info)
    paths = write_report(results, series, args.out)
    for sc, blocks in results["spread"]["paired"].items():
        s = blocks.get("mpo-ekf")
        if s:
            ui.result(f"{sc}: MPO − EKF over {s['roll']['n']} seeds: " + "; ".join(
                f"{a} {s[a]['verdict']} (ratio {s[a]['ratio']:.2f}, p = {s[a]['p_wilcoxon']:.2g})"
                for a in ("roll", "pitch", "yaw")))
    ui.result(f"report written in {results['timing_s']['total']:.0f} s on {results['executor']}: "
              + ", ".join(str(p) for p in paths))
    return 0
