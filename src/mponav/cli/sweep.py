"""``mponav sweep LOG --horizons 2,4 --terms 5,10``: the paper's Table 4 on any log with a
reference attitude (the MPO for each horizon Tp and number of Kautz functions N, beside
the EKF)."""

from __future__ import annotations

import argparse

from mponav.errors import ConfigError

__all__ = ["add_arguments", "handler"]


def _floats(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 2,4, got {text!r}") from None
    if not out or any(not (x > 0 and x != float("inf")) for x in out):
        raise argparse.ArgumentTypeError(f"expected numbers > 0 like 2,4, got {text!r}")
    return out


def _ints(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 5,10, got {text!r}") from None
    if not out or any(x < 1 for x in out):
        raise argparse.ArgumentTypeError(f"expected integers >= 1 like 5,10, got {text!r}")
    return out


def add_arguments(p) -> None:
    from mponav.cli.main import _add_format, _add_mag_cal, _add_params, _nonneg_float

    p.add_argument("log", metavar="LOG", help="log file or folder with a reference attitude")
    p.add_argument("--horizons", type=_floats, default=[2.0, 4.0], metavar="TP1,TP2",
                   help="prediction horizons Tp in seconds (default 2,4 as in the paper)")
    p.add_argument("--terms", type=_ints, default=[5, 10], metavar="N1,N2",
                   help="Kautz functions per output channel (default 5,10 as in the paper)")
    p.add_argument("--method", default="mpo", choices=["mpo", "mpo-paper"],
                   help="which MPO (default mpo; mpo-paper: no start-up schedule)")
    p.add_argument("--baseline", default="ekf",
                   help="method run once beside the sweep (default ekf; 'none' for none)")
    p.add_argument("--skip", type=_nonneg_float, default=0.0, metavar="S",
                   help="leave the first S seconds out of the metrics (default 0)")
    p.add_argument("--json", metavar="FILE", default=None, help="write the sweep as JSON")
    p.add_argument("--scheduler", default="none", metavar="{none,local,ADDRESS}",
                   help="where the runs go: none (default: one after the other in this "
                        "process), local (fans the cells Tp x N out on a local Dask cluster, "
                        "one worker per core; needs mponav[cluster]) or the address of a Dask "
                        "scheduler (tcp://HOST:PORT); the errors are the same, the µs/sample "
                        "are each worker's")
    _add_format(p)
    _add_mag_cal(p)
    _add_params(p)  # for every run; the sweep's own horizon_s and n_terms win


def handler(args, ui) -> int:
    from mponav.cli.main import _describe_log, _load_mag_cal, _read_log, _select_params
    from mponav.evaluation.report import write_json
    from mponav.evaluation.sweep import run_sweep, sweep_table

    baseline = None if args.baseline.lower() == "none" else args.baseline
    names = [args.method] + ([baseline] if baseline and baseline != args.method else [])
    _select_params(args, names)  # names and parameters checked before reading
    log = _read_log(args.log, args.format, args.opt)
    if log.reference is None:
        raise ConfigError(f"{args.log}: the log has no reference attitude, so there is "
                          "nothing to sweep against")
    mag_cal = _load_mag_cal(args.mag_cal, log, ui)
    ui.info(_describe_log(log, args.log))
    sel = _select_params(args, names, ui, log)
    swept = [k for k in ("horizon_s", "n_terms") if k in sel.user.get(args.method, {})]
    if swept:
        ui.note(f"{', '.join(swept)} of {args.method} set by --horizons/--terms, not by the "
                "parameters given")
    runs = len(args.horizons) * len(args.terms) + (1 if baseline else 0)
    from mponav.evaluation.executor import make_executor

    with make_executor(args.scheduler, progress=not ui.quiet, stream=ui.err) as executor:
        if executor.note:
            ui.note(executor.note)
        bar = None
        if executor.client is not None:  # on Dask: the executor's own progress bar
            ui.info(f"running on {executor.describe()}")
        else:
            bar = ui.progress("sweep", runs)
        done = [0]

        def on_run(label):
            done[0] += 1
            if bar is not None:
                bar(done[0] / runs)
            if bar is None:
                ui.info(f"  done: {label} ({done[0]}/{runs})")

        try:
            report = run_sweep(log, args.horizons, args.terms, method=args.method,
                               baseline=baseline, mag_cal=mag_cal, skip_s=args.skip,
                               on_run=on_run, params=sel.params, executor=executor,
                               data_files=[args.log])
        finally:
            if bar is not None:
                bar.close()
    report["log"] = str(args.log)
    report["parameters"] = sel.as_dict()
    report["provenance"]["parameters"]["selection"] = sel.as_dict()
    for kind, first in report["warnings"].items():
        n = sum(r["warnings"] for r in report["rows"])
        ui.note(f"{kind} in {n} gain designs, e.g.: {first}")
    ui.result(sweep_table(report))
    if args.json:
        ui.info(f"wrote {write_json(report, args.json)}")
    return 0
