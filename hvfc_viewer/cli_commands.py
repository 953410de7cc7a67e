"""The `hvfc` command's subcommands, one function each: `run_command(args)` takes the parsed
arguments (cli.py's parser), prints what the subcommand reports and returns its exit code."""

from __future__ import annotations

import argparse
import json
import sys


def _dry_run_alone(args: argparse.Namespace) -> bool:
    """--dry-run without --robot: said (exit 2)."""
    if args.dry_run and args.robot is None:
        print(f"hvfc {args.command}: error: --dry-run needs --robot franka://HOST",
              file=sys.stderr)
        return True
    return False


def run_command(args: argparse.Namespace) -> int:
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


def experiment_command(args: argparse.Namespace) -> int:
    import pathlib

    from .study import contact, experiments, figures, map_report, report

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
            result = map_report.run_map(out, args.duration)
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


def sweep_command(args: argparse.Namespace) -> int:
    from .study.sweep_pool import start_pool

    with start_pool(args.engine, args.workers) as pool:  # first: its imports overlap ours
        from .study.sweep import run_sweep
        from .study.sweep_spec import load_spec

        spec = load_spec(args.spec)  # every case validated before any runs
        try:
            result = run_sweep(spec, args.out, engine=args.engine, address=args.address,
                               resume=args.resume, figures=not args.no_figures,
                               workers=args.workers, pool=pool)
        except KeyboardInterrupt:
            print(f"\nhvfc sweep: interrupted; the finished runs are in {args.out}/"
                  f"results.csv, --resume continues", file=sys.stderr)
            return 130
    print(f"hvfc sweep: {len(result.rows)} rows in {result.out / 'results.csv'} "
          f"({result.refused} refused by the rig at their start); summary "
          f"{result.out / 'summary.md'}", file=sys.stderr)
    if result.errors:
        print(f"hvfc sweep: {result.errors} runs raised (the error column says why)",
              file=sys.stderr)
        return 1
    return 0


def serve_command(args: argparse.Namespace) -> int:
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


def replay_command(args: argparse.Namespace) -> int:
    from .app.replay import replay

    warning = loopback_warning(args.host, can="watch the record")
    if warning:
        print(warning, file=sys.stderr, flush=True)
    replay(args.record, host=args.host, port=args.port)
    return 0


def export_command(args: argparse.Namespace) -> int:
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


def scenarios_command(_args: argparse.Namespace) -> int:
    from .sim.scenario import shipped_scenarios

    shipped = shipped_scenarios()
    width = max(len(name) for name in shipped)
    for name, (_path, description) in shipped.items():
        print(f"{name:<{width}}  {description}")
    return 0
