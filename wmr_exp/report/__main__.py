"""``python -m wmr_exp.report`` and the ``wmr-exp-report`` script."""

from __future__ import annotations

import argparse
import signal
import sys
from datetime import datetime
from pathlib import Path


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="wmr_exp.report",
        description="Build a report (index.html, report.md, figures/, tables/) from run and sweep directories.")
    ap.add_argument("paths", nargs="+", metavar="PATH", help="run directories and/or sweep directories")
    ap.add_argument("--out", default=None,
                    help="report folder (default: reports/<name of the first PATH>); rebuilt in place if it is a report")
    ap.add_argument("--formats", default="png,pdf",
                    help="figure formats, comma-separated, from png,pdf,svg (png always; default: png,pdf)")
    ap.add_argument("--run-pages", default="auto", choices=("auto", "all", "representative"),
                    help="which runs get a page with Figs. 4-11 (auto: all up to 12 readable runs)")
    ap.add_argument("--jobs", type=int, default=None,
                    help="processes drawing the figures (default: the cores this process may use; 1: one process)")
    return ap.parse_args(argv)


class Stopped(KeyboardInterrupt):
    """SIGINT or SIGTERM during a build."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _stop(signum, frame):
    raise Stopped(signum)


def main(argv=None) -> int:
    args = parse(argv)
    from .build import build_report
    from .loading import ReportInputError

    out = Path(args.out) if args.out else Path("reports") / (Path(args.paths[0]).resolve().name or
                                                          datetime.now().strftime("report-%Y%m%d-%H%M%S"))
    # Ctrl-C and SIGTERM (timeout, a SLURM limit) stop the build in one line, with the shell's
    # status; build_report then leaves no half-built folder and the old report as it was
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        meta = build_report(args.paths, out, formats=tuple(f.strip() for f in args.formats.split(",") if f.strip()),
                            run_pages=args.run_pages, jobs=args.jobs)
    except ReportInputError as exc:
        print(f"wmr_exp.report: error: {exc}", file=sys.stderr)
        return 2
    except Stopped as exc:
        done = (f"after the report was built ({out / 'index.html'})" if getattr(exc, "report_built", False) else
                f"no report was built; {out} is as it was")
        print(f"wmr_exp.report: interrupted by {signal.Signals(exc.signum).name}: {done}", file=sys.stderr)
        return 128 + exc.signum
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    interrupted = f"{meta['interrupted']} interrupted, " if meta["interrupted"] else ""
    print(f"report: {meta['runs']} run{'' if meta['runs'] == 1 else 's'} ({meta['ok']} ok, {meta['diverged']} diverged, {meta['failed']} failed, "
          f"{interrupted}{meta['skipped']} skipped) in {meta['seconds']:.1f} s -> {out / 'index.html'}")
    if not meta["ok"]:  # a report of failures only: built (it lists them), but it compares nothing
        print("wmr_exp.report: error: no run ended ok, so the report compares none (see its runs table)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
