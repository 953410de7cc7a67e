"""The `hvfc` command: runs, the browser page, experiments, sweeps, replays and exports.

`hvfc run SCENARIO ...` (headless), `hvfc serve` (the web app), `hvfc scenarios` (the
shipped scenario names), `hvfc experiment CASE` (the paper's experiments: figures, metrics
and a report), `hvfc sweep SPEC ...` (many runs), `hvfc replay RECORD` (a recorded run in
the browser), `hvfc export RECORD --csv FILE | --rerun FILE.rrd | --mp4 FILE.mp4` (a record
for other tools).

A SCENARIO is a shipped scenario's name (`hvfc scenarios` lists them) or a TOML file.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("hvfc_viewer")
    except metadata.PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown (not installed)"


PORT_RANGE = (0, 65535)  # 0: any free port
WORKERS_MAX = 256  # parallel runs of a sweep


def _flag(check, integer: bool = False):
    """An argparse `type` for a numeric flag: the text as a number, then `check(key,
    value)` (the validation of the matching scenario key, sim/scenario.py, or a range
    here); a refusal exits 2 naming the flag (argparse adds "argument --flag: ")."""

    def parse(text: str):
        from .errors import ConfigError

        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if integer else 'a number'}, got {text!r}") from None
        try:
            return check("value", value)
        except ConfigError as exc:  # "value: must be ..." -> "must be ..."
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value: ")) from None

    parse.__name__ = "integer" if integer else "number"
    return parse


def _duration(key: str, value: float) -> float:
    from .sim.scenario import run_duration

    return run_duration(key, value)


def _range(lo: int, hi: int | None):
    from .rig.scene import number

    return lambda key, value: number(key, value, lo, hi, integer=True)


def _robot(url: str) -> str:
    """--robot: franka://HOST, with pylibfranka installed (else what to install)."""
    from .rig.backend import parse_robot_url
    from .rig.franka import INSTALL_HINT

    try:
        parse_robot_url(url)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    try:
        import pylibfranka  # noqa: F401
    except ImportError:
        raise argparse.ArgumentTypeError(f"a Franka needs pylibfranka: {INSTALL_HINT}") from None
    return url


def _dry_run_alone(args: argparse.Namespace) -> bool:
    """--dry-run without --robot: said (exit 2)."""
    if args.dry_run and args.robot is None:
        print(f"hvfc {args.command}: error: --dry-run needs --robot franka://HOST",
              file=sys.stderr)
        return True
    return False


def _run(args: argparse.Namespace) -> int:
    from .rig.device import DeviceError
    from .sim.runner import run
    from .sim.scenario import load_scenario

    if _dry_run_alone(args):
        return 2
    scenario = load_scenario(args.scenario)
    try:
        metrics = run(scenario, vision=args.vision, law=args.law, duration=args.duration,
                      out=args.out, readout=args.readout, robot=args.robot,
                      dry_run=args.dry_run)
    except (DeviceError, RuntimeError) as exc:  # no robot there, or stopped at once
        print(f"hvfc run: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(metrics))
    if metrics["robot_error"] is not None:
        print(f"hvfc run: safe stop: {metrics['robot_error']}; the record holds the run up "
              f"to it", file=sys.stderr)
        return 1
    if metrics["simulation_unstable"] is not None:
        print(f"hvfc run: the simulation went unstable ({metrics['simulation_unstable']}); "
              f"the plant froze there and the run is reported as diverged", file=sys.stderr)
        return 1
    return 0


EXPERIMENTS = ("case1", "case2", "contact", "case1-map", "all")


def _experiment(args: argparse.Namespace) -> int:
    import pathlib

    from .study import case1_map, contact, experiments, figures, report

    out = pathlib.Path(args.out or ("experiments" if args.case == "all"
                                    else f"experiments/{args.case}"))
    try:
        if args.case == "case1":
            result = experiments.run_case1(out, args.duration, args.vision)
            summary = {"metrics": str(out / "metrics.json"), "figure": str(result.figure),
                       **result.metrics}
        elif args.case == "case2":
            result = experiments.run_case2(out, args.duration, args.vision)
            summary = {"metrics": str(out / "metrics.json"), "figure": str(result.figure),
                       **result.metrics}
        elif args.case == "case1-map":
            result = case1_map.run_map(out, args.duration)
            summary = {"map": str(out / "map.md"), "figure": str(result.figure),
                       "readings_not_yet_available": result.missing}
        elif args.case == "contact":
            study = contact.run_contact_study(duration=args.duration or 15.0)
            out.mkdir(parents=True, exist_ok=True)
            (out / "contact.json").write_text(json.dumps(contact.dataclass_dict(study),
                                                         indent=2) + "\n")
            fig = figures.contact_figure(out / "contact.png", study)
            summary = {"study": str(out / "contact.json"), "figure": str(fig), **study.scene}
        else:
            result = report.run_all(out, vision=args.vision, duration=args.duration)
            print(report.bounds_markdown(result.bounds))
            summary = {"report": str(result.report),
                       "bounds": [dict(case=b.case, claim=b.claim, ours=b.ours, met=b.met)
                                  for b in result.bounds]}
    except ValueError as exc:
        print(f"hvfc: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0


def loopback_warning(host: str, can: str = "steer the robot (the page has no login)"
                     ) -> str | None:
    """A warning for a server that listens beyond this machine (None for loopback)."""
    import ipaddress

    if host == "localhost":
        return None
    try:
        if ipaddress.ip_address(host).is_loopback:
            return None
    except ValueError:  # a host name
        pass
    return (f"hvfc: warning: serving on {host}: anyone who can reach this address can "
            f"{can}; use 127.0.0.1 to keep it local")


def _sweep(args: argparse.Namespace) -> int:
    from .study.sweep import run_sweep
    from .study.sweep_spec import load_spec

    spec = load_spec(args.spec)  # every case validated before any runs
    try:
        result = run_sweep(spec, args.out, workers=args.workers, engine=args.engine,
                           address=args.address, resume=args.resume)
    except KeyboardInterrupt:
        print(f"\nhvfc sweep: interrupted; the finished runs are in {args.out}/results.csv, "
              f"--resume continues", file=sys.stderr)
        return 130
    print(f"hvfc sweep: {len(result.rows)} rows in {result.out / 'results.csv'} "
          f"({result.refused} refused by the rig at their start); summary "
          f"{result.out / 'summary.md'}", file=sys.stderr)
    if result.errors:
        print(f"hvfc sweep: {result.errors} runs raised (the error column says why)",
              file=sys.stderr)
        return 1
    return 0


def _serve(args: argparse.Namespace) -> int:
    from .app.page import serve
    from .rig.device import DeviceError

    if _dry_run_alone(args):
        return 2
    warning = loopback_warning(args.host)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    try:
        serve(scenario_path=args.scenario, host=args.host, port=args.port,
              records_root=args.records, robot=args.robot, dry_run=args.dry_run)
    except DeviceError as exc:  # no robot there
        print(f"hvfc serve: {exc}", file=sys.stderr)
        return 1
    return 0


def _replay(args: argparse.Namespace) -> int:
    from .app.replay import replay

    warning = loopback_warning(args.host, can="watch the record")
    if warning:
        print(warning, file=sys.stderr, flush=True)
    replay(args.record, host=args.host, port=args.port)
    return 0


def _export(args: argparse.Namespace) -> int:
    from .sim.record import load_record
    from .study import export, video

    if args.csv is None and args.rerun is None and args.mp4 is None:
        print("hvfc export: error: give --csv FILE, --rerun FILE.rrd, --mp4 FILE.mp4 or "
              "several", file=sys.stderr)
        return 2
    if args.rerun is not None:  # the extra's absence, a bad file name: said before any work
        export.import_rerun()
        export.check_rerun_target(args.rerun, args.frame_stride)
    if args.mp4 is not None:
        video.import_av()
        video.check_mp4_target(args.mp4, args.view, args.speed)
    record = load_record(args.record)
    summary: dict = {"record": str(record.folder), "partial": record.partial}
    if args.csv is not None:
        summary["csv"] = str(export.export_csv(record, args.csv))
    if args.rerun is not None:
        summary["rerun"] = export.export_rerun(record, args.rerun,
                                               frame_stride=args.frame_stride)
    if args.mp4 is not None:
        summary["mp4"] = video.export_mp4(record, args.mp4, view=args.view, speed=args.speed)
    print(json.dumps(summary))
    return 0


def _speed(key: str, value: float) -> float:
    from .rig.scene import number
    from .study.video import SPEED_RANGE

    return number(key, value, *SPEED_RANGE)


def _scenarios(_args: argparse.Namespace) -> int:
    from .sim.scenario import shipped_scenarios

    shipped = shipped_scenarios()
    width = max(len(name) for name in shipped)
    for name, (_path, description) in shipped.items():
        print(f"{name:<{width}}  {description}")
    return 0


def _law(name: str) -> str:
    """--law: a law that resolves (control/laws.py), else the reason."""
    from .control.api import LawError
    from .control.laws import resolve_law

    try:
        resolve_law(name)
    except LawError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return name


def _robot_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", type=_robot, default=None, metavar="franka://HOST",
                        help="run on a Franka through libfranka (the [franka] extra) instead "
                             "of the MuJoCo plant; docs/franka.md (default: the MuJoCo plant)")
    parser.add_argument("--dry-run", action="store_true",
                        help="with --robot: connect, read and show the robot, command nothing")


SHIPPED_SWEEPS = "{shipped sweeps}"  # in a help text: the shipped sweep specs' names


class HelpFormatter(argparse.HelpFormatter):
    """Each option's help with its default, "(default: X)", unless the help says it (a
    default of None must: what happens without the flag), "(default: off)" for a switch,
    "(required)" for a required option; SHIPPED_SWEEPS replaced by the names of the files
    in assets/sweeps/ (looked up only when the help is shown)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if SHIPPED_SWEEPS in text:
            from .study.sweep_spec import shipped_sweeps

            text = text.replace(SHIPPED_SWEEPS, ", ".join(shipped_sweeps()))
        if not action.option_strings or action.default is argparse.SUPPRESS \
                or "default" in text:
            return text
        if action.required:
            return f"{text} (required)"
        if action.default is False and action.nargs == 0:
            return f"{text} (default: off)"
        if action.default is not None:
            return f"{text} (default: %(default)s)"
        return text


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hvfc", description=__doc__.split("\n\n")[0],
                                 formatter_class=HelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=functools.partial(
        argparse.ArgumentParser, formatter_class=HelpFormatter))
    r = sub.add_parser("run", help="run a scenario headless, as fast as possible")
    r.add_argument("scenario", help="a shipped scenario's name (hvfc scenarios) or a TOML file")
    r.add_argument("--law", type=_law, default=None,
                   help="override the scenario's controller.law: hvfc, pvfc, extended, or "
                        "your own law as package.module:Class or path/to/file.py:Class "
                        "(default: the scenario's)")
    r.add_argument("--vision", choices=("render", "project"), default="render",
                   help="render: OpenCV on the rendered image; project: exact projection")
    r.add_argument("--readout", choices=("window", "full"), default="window",
                   help="rendered vision: render only the window around the last detection "
                        "(the full frame when the marker is not in it), or every full frame")
    r.add_argument("--duration", type=_flag(_duration), default=None,
                   help="[s] simulated, at most 3600 (default: the scenario's duration key)")
    r.add_argument("--out", default=None, help="folder for metrics.json, log.npz, log.csv "
                                               "(default: none, no record written)")
    _robot_flags(r)
    r.set_defaults(func=_run)
    e = sub.add_parser("experiment", help="the paper's experiments: figures, metrics, a report",
                       description="case1: the ellipse with friction, HVFC and PVFC (Fig. 4); "
                                   "case2: a hand drags link 5 away and back (Fig. 5); "
                                   "contact: why Case 1 loses contact while it wipes; "
                                   "case1-map: Case 1 over the camera's elevation, where the "
                                   "paper's claim holds; all: "
                                   "the four and OUT/report.md with the paper's bounds "
                                   "beside ours.")
    e.add_argument("case", choices=EXPERIMENTS, help="the experiment (see above)")
    e.add_argument("--out", default=None,
                   help="folder for the figures, metrics.json and each run's log "
                        "(default: experiments/CASE, or experiments for all)")
    e.add_argument("--duration", type=_flag(_duration), default=None,
                   help="[s] simulated per run (default: the scenario's; contact: 15)")
    e.add_argument("--vision", choices=("render", "project"), default="render",
                   help="render: OpenCV on the rendered image (the default); project: the "
                        "exact projection (contact always uses project)")
    e.set_defaults(func=_experiment)
    w = sub.add_parser("sweep", help="run a sweep spec: many cases, each law, on N workers")
    w.add_argument("spec", help="a sweep spec TOML file, or a shipped one's name: "
                                f"{SHIPPED_SWEEPS} (assets/sweeps/)")
    w.add_argument("--out", required=True,
                   help="folder for results.csv, summary.md and the figures")
    w.add_argument("--workers", type=_flag(_range(1, WORKERS_MAX), integer=True), default=2,
                   help=f"parallel runs: processes, or a local Ray's CPUs, 1 to {WORKERS_MAX} "
                        "(default 2; a Ray cluster at --address uses its own)")
    w.add_argument("--engine", choices=("process", "ray"), default="process",
                   help="process: a local process pool; ray: Ray tasks (the [cluster] extra)")
    w.add_argument("--address", default=None,
                   help="with --engine ray: an existing Ray cluster's address (default: a "
                        "local Ray started here)")
    w.add_argument("--resume", action="store_true",
                   help="skip the cases already in OUT/results.csv")
    w.set_defaults(func=_sweep)
    s = sub.add_parser("serve", help="start the browser teleoperation app")
    s.add_argument("--scenario", default=None,
                   help="a shipped scenario's name or a TOML file (default: default)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: loopback only; another prints a "
                        "warning: anyone who can reach it can steer the robot)")
    s.add_argument("--port", type=_flag(_range(*PORT_RANGE), integer=True), default=8080,
                   help="port to listen on, 0 to 65535 (0: any free port; a busy one moves to "
                        "the next)")
    s.add_argument("--records", default="records", metavar="DIR",
                   help="where the page's record button writes records (default: records)")
    _robot_flags(s)
    s.set_defaults(func=_serve)
    rp = sub.add_parser("replay", help="replay a record in the browser",
                        description="A record is a run's folder (hvfc run --out DIR, hvfc "
                                    "experiment, the page's record button): a time slider, "
                                    "play at 0.25x-4x, steps, the robot, the camera image "
                                    "rendered again, the plots.")
    rp.add_argument("record", help="a record's folder")
    rp.add_argument("--host", default="127.0.0.1",
                    help="address to listen on (default: loopback only)")
    rp.add_argument("--port", type=_flag(_range(*PORT_RANGE), integer=True), default=8080,
                    help="port to listen on, 0 to 65535 (0: any free port)")
    rp.set_defaults(func=_replay)
    x = sub.add_parser("export", help="a record as CSV, a Rerun recording (.rrd) or a video")
    x.add_argument("record", help="a record's folder")
    x.add_argument("--csv", default=None, metavar="FILE",
                   help="the 1 kHz log as CSV, each column's unit in its name (the numbers "
                        "of log.npz, 17 digits; default: none)")
    x.add_argument("--rerun", default=None, metavar="FILE.rrd",
                   help="a Rerun recording (the [rerun] extra: pip install "
                        "'hvfc_viewer[rerun]'; default: none)")
    x.add_argument("--frame-stride", type=_flag(_range(1, None), integer=True), default=2,
                   help="--rerun: an image every N camera frames (default 2)")
    x.add_argument("--mp4", default=None, metavar="FILE.mp4",
                   help="an H.264 video of the record (the [video] extra: pip install "
                        "'hvfc_viewer[video]'; default: none)")
    x.add_argument("--view", choices=("camera", "3d"), default="camera",
                   help="--mp4: the camera's image with its marks, or the rig from a fixed "
                        "3D viewpoint (default: camera)")
    x.add_argument("--speed", type=_flag(_speed), default=1.0,
                   help="--mp4: record seconds per video second, 0.05 to 20 (default 1)")
    x.set_defaults(func=_export)
    sc = sub.add_parser("scenarios", help="list the shipped scenarios")
    sc.set_defaults(func=_scenarios)
    return ap


def main(argv: list[str] | None = None) -> int:
    from .errors import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"hvfc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
