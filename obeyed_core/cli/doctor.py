"""`obeyed doctor`."""

from __future__ import annotations

import argparse

from obeyed_core.cli.registry import Commands


def cmd_doctor(args: argparse.Namespace) -> int:
    from obeyed_core.doctor import print_report, run_checks

    return print_report(run_checks(with_sim=not args.no_sim))


def register(commands: Commands) -> None:
    p = commands.add("doctor", cmd_doctor,
                     help="check the Vulkan device, the sim, the browser and the optional extras")
    p.add_argument("--no-sim", action="store_true", help="skip building a sim world")
