"""The `hvfc` command's names: shipped scenarios by name, the list of them, the version;
its numeric flags validated like the scenario keys they match."""

import subprocess
import sys

import pytest

from hvfc_viewer.paths import SCENARIOS_DIR
from hvfc_viewer.sim.scenario import resolve_scenario, shipped_scenarios


def hvfc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hvfc_viewer.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_shipped_names_resolve_and_a_path_still_works(tmp_path):
    assert set(shipped_scenarios()) == {"default", "case1_ellipse", "case2_push", "free_space"}
    assert resolve_scenario("case2_push") == SCENARIOS_DIR / "case2_push.toml"
    f = tmp_path / "mine.toml"
    f.write_text("duration = 1.0\n")
    assert resolve_scenario(f) == f


def test_unknown_scenario_name_exits_2_listing_the_names(tmp_path):
    r = hvfc("run", "no_such_scenario", "--vision", "project", cwd=tmp_path)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert ("scenario 'no_such_scenario' is neither a file nor a shipped scenario; shipped: "
            "case1_ellipse, case2_push, default, free_space") in r.stderr
    r = hvfc("serve", "--scenario", "nope.toml", cwd=tmp_path)
    assert r.returncode == 2
    assert "shipped: case1_ellipse, case2_push, default, free_space" in r.stderr


def test_scenarios_lists_each_name_with_its_first_comment_line():
    r = hvfc("scenarios")
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line.split(None, 1)[1] for line in r.stdout.splitlines()}
    assert set(rows) == {"default", "case1_ellipse", "case2_push", "free_space"}
    assert rows["case1_ellipse"].startswith("The paper's Case 1: track an ellipse")
    first = (SCENARIOS_DIR / "default.toml").read_text().splitlines()[0].lstrip("# ")
    assert rows["default"] == first


def test_version_from_the_package_metadata():
    from importlib import metadata

    r = hvfc("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"hvfc {metadata.version('hvfc_viewer')}"


def test_the_server_binds_loopback_unless_told_and_warns_when_told():
    import socket
    import time

    from hvfc_viewer.cli import build_parser, loopback_warning

    assert build_parser().parse_args(["serve"]).host == "127.0.0.1"
    assert loopback_warning("127.0.0.1") is None and loopback_warning("::1") is None
    assert loopback_warning("localhost") is None
    for host in ("0.0.0.0", "192.168.1.20", "robot-lab.example"):
        assert "anyone who can reach this address can steer the robot" in loopback_warning(host)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "hvfc_viewer.cli", "serve", "--host",
                             "0.0.0.0", "--port", str(port)], stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()
        assert first.startswith("hvfc: warning: serving on 0.0.0.0: anyone who can reach")
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        time.sleep(0.1)


def test_serve_stops_cleanly_on_sigterm_and_leaves_no_temporary_folder(tmp_path):
    """`hvfc serve` ends on SIGTERM as on Ctrl-C: the page stopped, exit status 0, and the
    folder its page is served from (in the temporary folder) removed."""
    import os
    import signal
    import socket
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, TMPDIR=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-m", "hvfc_viewer.cli", "serve", "--port",
                             str(port)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            if line.startswith("hvfc_viewer: http"):
                break
            assert time.monotonic() < deadline, "no banner"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
            assert response.status == 200
        assert len(list(tmp_path.glob("hvfc_viewer-client-*"))) == 1
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert list(tmp_path.glob("hvfc_viewer-client-*")) == []


# Bad values of every numeric flag: (subcommand and its arguments, flag, values). Each is
# refused by argparse before any work: exit 2, a message naming the flag, no traceback.
BAD_FLAGS = [
    (["run", "default"], "--duration", ["0", "-1", "nan", "inf", "-inf", "1e9", "3600.5",
                                        "1e400", "ten", ""]),
    (["experiment", "case1"], "--duration", ["0", "-1", "nan", "inf", "1e9", "3601"]),
    (["experiment", "contact"], "--duration", ["0", "-5", "nan"]),  # (0 ran 15 s)
    (["sweep", "slopes", "--out", "o"], "--workers", ["0", "-1", "257", "100000", "1.5",
                                                      "nan", "two"]),
    (["serve"], "--port", ["-1", "65536", "70000", "8080.5", "nan", "1e9"]),
    (["replay", "rec"], "--port", ["-1", "65536", "nan"]),
    (["export", "rec", "--csv", "x.csv"], "--frame-stride", ["0", "-1", "1.5", "nan", "inf"]),
]


@pytest.mark.parametrize(("args", "flag", "value"),
                         [(a, f, v) for a, f, values in BAD_FLAGS for v in values],
                         ids=lambda x: x if isinstance(x, str) else None)
def test_a_bad_numeric_flag_exits_2_naming_the_flag(args, flag, value, capsys):
    from hvfc_viewer.cli import main

    with pytest.raises(SystemExit) as exc:
        main([*args, f"{flag}={value}"])
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert f"argument {flag}: " in err and "Traceback" not in err, err


def test_the_flags_admit_what_the_scenario_keys_admit():
    """--duration: (0, 3600] s like the scenario's duration key (one rule, in
    sim/scenario.py); the others their own ranges."""
    from hvfc_viewer.cli import build_parser
    from hvfc_viewer.errors import ConfigError
    from hvfc_viewer.sim.scenario import DURATION_MAX_S, scenario_from_dict

    p = build_parser()
    assert p.parse_args(["run", "default", "--duration", "3600"]).duration == DURATION_MAX_S
    assert p.parse_args(["run", "default", "--duration", "1e-3"]).duration == 1e-3
    assert scenario_from_dict({"duration": DURATION_MAX_S}).duration == DURATION_MAX_S
    with pytest.raises(ConfigError, match="duration: must be <= 3600.0"):
        scenario_from_dict({"duration": 3600.5})
    assert p.parse_args(["sweep", "s", "--out", "o", "--workers", "256"]).workers == 256
    assert p.parse_args(["serve", "--port", "0"]).port == 0
    assert p.parse_args(["replay", "r", "--port", "65535"]).port == 65535
    assert p.parse_args(["export", "r", "--frame-stride", "7"]).frame_stride == 7


def _subparsers(parser):
    """The subcommands' parsers of `parser`, by name."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def test_every_flag_has_a_help_that_shows_its_default():
    import argparse

    from hvfc_viewer.cli import HelpFormatter, build_parser

    parser = build_parser()
    subs = _subparsers(parser)
    assert {"run", "experiment", "sweep", "serve", "replay", "export", "scenarios"} <= set(subs)
    checked = 0
    for name, sub in subs.items():
        formatter = HelpFormatter(prog=f"hvfc {name}")
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"hvfc {name} {action.dest}: no help"
            if not action.option_strings:
                continue
            text = formatter._get_help_string(action)
            assert "default" in text or "(required)" in text, f"hvfc {name} {action.dest}: {text}"
            checked += 1
    assert checked >= 25


def test_sweep_help_lists_every_shipped_spec():
    from hvfc_viewer.study.sweep_spec import SWEEPS_DIR, shipped_sweeps

    r = hvfc("sweep", "--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())  # argparse wraps lines
    names = sorted(f.stem for f in SWEEPS_DIR.glob("*.toml"))
    assert names == list(shipped_sweeps()) and {"slopes", "grazing"} <= set(names)
    assert f"a shipped one's name: {', '.join(names)} (assets/sweeps/)" in text


def test_the_description_is_a_whole_sentence_and_defaults_are_shown():
    from hvfc_viewer.cli import build_parser

    description = build_parser().description
    assert description[0].isupper() and description.endswith(".")
    assert "\n" not in description
    r = hvfc("--help")
    assert r.returncode == 0 and description.split()[-1] in r.stdout
    r = hvfc("serve", "--help")
    text = " ".join(r.stdout.split())
    assert "port to listen on, 0 to 65535" in text and "(default: 8080)" in text
    r = hvfc("export", "--help")
    text = " ".join(r.stdout.split())
    assert "(default: camera)" in text and "0.05 to 20 (default 1)" in text
