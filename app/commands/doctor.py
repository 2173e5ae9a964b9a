"""`seapose doctor`: check this Pi (or a --root tree) for what seapose needs; print each problem's fix."""

from __future__ import annotations

import argparse
import json
import logging
import os
import pwd
import sys
from pathlib import Path

from app.doctor.context import DoctorContext, GiB
from app.doctor.fixes import FixError, apply_edits, collect_edits
from app.doctor.result import Fix, fail
from app.doctor.runner import GROUPS, exit_code, render_text, run_checks, to_json

log = logging.getLogger(__name__)

HELP = "check the Pi's OS, boot files, UART, GPIO, camera, BNO055, disk, clock and calibration"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", type=Path, default=Path("/"),
                   metavar="DIR", help="check the system tree under DIR instead of / (a mounted SD card)")
    p.add_argument("--json", action="store_true", help="print one JSON object (for scripts)")
    p.add_argument("--fix", action="store_true",
                   help="apply the safe file edits (boot files), each file backed up first, then re-check")
    p.add_argument("--yes", "-y", action="store_true", help="with --fix: do not ask for confirmation")
    p.add_argument("--user", help="account that will run seapose (default: you, also under sudo)")
    p.add_argument("--config", type=Path, help="seapose config.toml (default: $SEAPOSE_CONFIG, config dir)")
    p.add_argument("--bno055-port", help="talk to the BNO055 on this port (default: imu.port on the live "
                                         "system)")
    p.add_argument("--min-free-gb", type=float, default=4.0,
                   help="warn below this much free disk for recordings, GiB (default 4, about an hour)")
    p.add_argument("--only", action="append", choices=list(GROUPS), help="run only this group (repeatable)")


def _invoking_user(env: dict[str, str]) -> tuple[str | None, dict[str, str]]:
    """Under ``sudo``: the user who ran it, and an environment whose HOME is theirs (for the config dir)."""
    sudo_user = env.get("SUDO_USER")
    if os.geteuid() != 0 or not sudo_user or sudo_user == "root":
        return None, env
    try:
        home = pwd.getpwnam(sudo_user).pw_dir
    except KeyError:
        return sudo_user, env
    return sudo_user, {**env, "HOME": home}


def _context(args: argparse.Namespace) -> tuple[DoctorContext, list]:
    """Context from the configuration; a bad configuration is itself a finding.

    Run with sudo (for --fix), the checks are still about the user who typed the command.
    """
    pre = []
    kw: dict = {"root": args.root, "warn_free_bytes": int(args.min_free_gb * GiB)}
    sudo_user, env = _invoking_user(dict(os.environ))
    if args.user or sudo_user:
        kw["user"] = args.user or sudo_user
    if args.bno055_port:
        kw["bno055_port"] = args.bno055_port
    from app.config import ConfigError, load_config

    try:
        cfg = load_config(args.config, env=env)
    except ConfigError as exc:
        pre.append(fail("config.file", f"configuration refused: {exc}", Fix(
            f"correct `{exc.key}` ({exc.problem}); `seapose config --show` lists every setting")))
        return DoctorContext(**kw), pre
    except OSError as exc:
        pre.append(fail("config.file", f"cannot read the configuration: {exc}",
                        Fix("check the --config path or $SEAPOSE_CONFIG")))
        return DoctorContext(**kw), pre
    kw.update(serial_port=cfg.imu.port, reset_pin=cfg.imu.reset_pin, config_dir=cfg.paths.config_dir,
              calibration_path=cfg.paths.calibration, tagmap_path=cfg.tags.map,
              recordings_dir=cfg.recording.dir)
    return DoctorContext(**kw), pre


def _confirm(n: int) -> bool:
    if not sys.stdin.isatty():
        log.error("--fix needs a confirmation: run it in a terminal or add --yes")
        return False
    sys.stdout.write(f"Apply these {n} edit(s)? Each file is backed up first. [y/N] ")
    sys.stdout.flush()
    return sys.stdin.readline().strip().lower() in ("y", "yes")


def run(args: argparse.Namespace) -> int:
    if not args.root.is_dir():
        log.error("--root %s is not a directory", args.root)
        return 2
    ctx, pre = _context(args)
    results = pre + run_checks(ctx, args.only)
    if not args.fix:
        if args.json:
            print(json.dumps(to_json(ctx, results), indent=2))
        else:
            sys.stdout.write(render_text(ctx, results))
        return exit_code(results)
    edits = collect_edits(results)
    if not edits:
        if args.json:
            print(json.dumps(to_json(ctx, results), indent=2))
        else:
            sys.stdout.write(render_text(ctx, results))
            print("Nothing that --fix can change; the fixes above are for you to do.")
        return exit_code(results)
    if not args.json:
        sys.stdout.write(render_text(ctx, results))
        print("\n--fix will make these edits:")
        for e in edits:
            print(f"  - {e.describe()}")
    if not args.yes and (args.json or not _confirm(len(edits))):
        if args.json:
            log.error("--fix --json needs --yes (no prompt in JSON mode)")
        print("Nothing changed.", file=sys.stderr)
        return 2
    try:
        applied = apply_edits(ctx, edits)
    except FixError as exc:
        log.error("%s", exc)
        return 2
    after_ctx, pre = _context(args)
    after = pre + run_checks(after_ctx, args.only)
    if args.json:
        print(json.dumps(to_json(after_ctx, after, applied), indent=2))
        return exit_code(after)
    for a in applied:
        print(f"edited {after_ctx.system_path(a.path)} (backup: {after_ctx.system_path(a.backup)})")
    if any(r.fix is not None and r.fix.reboot for r in results if r.problem):
        print("Reboot for the boot-file changes to take effect: sudo reboot")
    print("\nAfter the edits:\n")
    sys.stdout.write(render_text(after_ctx, after))
    return exit_code(after)
