"""The `hvfc` command: runs, the browser page, experiments, sweeps, replays and exports.

`hvfc run SCENARIO ...` (headless), `hvfc serve` (the web app), `hvfc scenarios` (the
shipped scenario names), `hvfc experiment CASE` (the paper's experiments: figures, metrics
and a report), `hvfc sweep SPEC ...` (many runs), `hvfc replay RECORD` (a recorded run in
the browser), `hvfc export RECORD --csv FILE | --rerun FILE.rrd | --mp4 FILE.mp4` (a record
for other tools).

A SCENARIO is a shipped scenario's name (`hvfc scenarios` lists them) or a TOML file.

Here: the parser (its flags and their checks) and `main`; the subcommands themselves are in
cli_commands.py.
"""

from __future__ import annotations

import argparse
import functools
import sys

from .cli_commands import (
    experiment_command,
    export_command,
    loopback_warning,
    replay_command,
    run_command,
    scenarios_command,
    serve_command,
    sweep_command,
)

__all__ = ["HelpFormatter", "build_parser", "loopback_warning", "main"]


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


EXPERIMENTS = ("case1", "case2", "contact", "case1-map", "all")


def _speed(key: str, value: float) -> float:
    from .rig.scene import number
    from .study.video import SPEED_RANGE

    return number(key, value, *SPEED_RANGE)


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
    r.set_defaults(func=run_command)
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
    e.set_defaults(func=experiment_command)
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
    w.add_argument("--no-figures", action="store_true",
                   help="write results.csv and summary.md only, no figures")
    w.set_defaults(func=sweep_command)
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
    s.set_defaults(func=serve_command)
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
    rp.set_defaults(func=replay_command)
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
    x.set_defaults(func=export_command)
    sc = sub.add_parser("scenarios", help="list the shipped scenarios")
    sc.set_defaults(func=scenarios_command)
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
