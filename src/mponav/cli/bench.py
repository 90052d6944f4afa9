"""``mponav bench {broad,flight,car}``: every method on every trial of a real dataset.

The protocol, the parameter profiles and the JSON layout are in
:mod:`mponav.evaluation.bench`.  Tables go to stdout; the data folder used, notes and the
progress bar (tqdm, stderr) go to stderr.  ``--scheduler local`` (or a Dask scheduler
address) fans the (trial, method) runs out on Dask (``mponav[cluster]``); the default
``none`` runs them one after the other here, as before.
"""

from __future__ import annotations

import sys

from mponav.evaluation.bench import BENCH_DATASETS, DEFAULT_METHODS


def add_arguments(p) -> None:
    from mponav.cli.main import _add_params, _methods_list

    p.add_argument("dataset", choices=BENCH_DATASETS,
                   help="broad: the BROAD trials; flight: the ANSFL quadrotor session; "
                        "car: the comma2k19 segment")
    p.add_argument("--data", metavar="DIR", default=None,
                   help="data directory holding broad/, ansfl-quadrotor/, comma2k19/ "
                        "(default: $MPONAV_DATA, else ../shared/data next to the project)")
    p.add_argument("--methods", "-m", type=_methods_list, default=list(DEFAULT_METHODS),
                   metavar="M1[,M2,...]",
                   help=f"comma-separated method names (default {','.join(DEFAULT_METHODS)})")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="write the results per trial and method as JSON")
    p.add_argument("--trials", default=None, metavar="LIST",
                   help="BROAD trial numbers, e.g. 1,2,32 or 1-10,32 (default: all in the folder)")
    p.add_argument("--scheduler", default="none", metavar="{none,local,ADDRESS}",
                   help="where the runs go: none (default: one after the other in this "
                        "process), local (fans the trials out on a local Dask cluster, one "
                        "worker per core; needs mponav[cluster]) or the address of a Dask "
                        "scheduler (tcp://HOST:PORT); the figures are the same")
    # default auto (the documented defaults) as everywhere; --profile broad / multirotor / car
    # give the per-dataset sets, tuned on that data (the output says so: in-sample)
    _add_params(p)


def handler(args, ui) -> int:
    from mponav.cli.main import _select_params
    from mponav.evaluation.bench import bench_items, format_bench, parse_trials, run_bench
    from mponav.evaluation.report import write_json
    from mponav.io.datadir import data_dir

    trials = parse_trials(args.trials)
    base = data_dir(args.data)
    where = "given with --data" if args.data is not None else "the configured data directory"
    sel = _select_params(args, args.methods)  # methods and parameters checked first
    items = bench_items(args.dataset, args.data, trials)  # a clear error before any run
    ui.info(f"data: {base} ({where}); {len(items)} trial(s); methods: {', '.join(args.methods)}")
    ui.note(sel.summary())
    for n in sel.notes:
        ui.note(n)
    from mponav.evaluation.executor import make_executor

    with make_executor(args.scheduler, progress=not ui.quiet, stream=ui.err) as executor:
        if executor.note:
            ui.note(executor.note)
        if executor.client is not None:  # on Dask: the executor's own progress bar
            ui.info(f"running on {executor.describe()}")
            res = run_bench(args.dataset, data=args.data, methods=args.methods, trials=trials,
                            on_note=ui.note, selection=sel, executor=executor)
        else:
            bar = _Bar(ui, len(items) * len(args.methods))
            try:
                res = run_bench(args.dataset, data=args.data, methods=args.methods,
                                trials=trials, progress=bar.update,
                                on_note=lambda n: bar.write(f"note: {n}"), selection=sel,
                                executor=executor)
            finally:
                bar.close()
    ui.result(format_bench(res))
    if args.json is not None:
        ui.info(f"wrote {write_json(res, args.json)}")
    return 0


class _Bar:
    """A tqdm bar over the runs on stderr when it is a terminal; off a terminal (a CI log, a
    pipe) one plain line per finished run at most every ``LINE_EVERY_S`` seconds, so a long
    bench is never silent; nothing when quiet."""

    LINE_EVERY_S = 5.0

    def __init__(self, ui, total: int):
        import time

        self.ui = ui
        self.bar = None
        self.lines = not ui.quiet and not getattr(ui.err, "isatty", lambda: False)()
        self._clock = time.monotonic
        self._t0 = self._last = self._clock()
        if not ui.quiet and not self.lines:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="run", file=ui.err, leave=False, dynamic_ncols=True)

    def update(self, done: int, total: int, label: str) -> None:
        if self.bar is not None:
            self.bar.set_description(label, refresh=False)
            self.bar.update(done - self.bar.n)
        elif self.lines and done > 0:
            now = self._clock()
            if done == total or now - self._last >= self.LINE_EVERY_S:
                self._last = now
                print(f"bench: {done}/{total} runs ({label}, {now - self._t0:.0f} s)",
                      file=self.ui.err, flush=True)

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=self.ui.err)
        else:
            self.ui.info(text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


if __name__ == "__main__":  # pragma: no cover
    from mponav.cli.main import main

    sys.exit(main(["bench", *sys.argv[1:]]))
